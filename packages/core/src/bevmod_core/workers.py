"""What every stage's worker processes share: how many to run, how a worker behaves, how to say how one died.

The stages (label, flow, synth) run their workers in a spawn
`ProcessPoolExecutor`, each with its own jobs and messages; the parts here are
those that do not depend on the job. A worker ignores Ctrl-C (the parent
handles it and ends the pool) and leaves by itself when the parent dies, so a
``kill -9`` of the parent leaves no orphan working on.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
from collections.abc import Callable

from bevmod_core.errors import ConfigError


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity), not all the machine has."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def check_workers(workers: int | None) -> int:
    """The number of worker processes: ``workers``, refused unless a whole number >= 1; None: `usable_cpus`."""
    if workers is None:
        return usable_cpus()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(
            f"workers must be a whole number >= 1, got {workers!r}", hint="None (0 on the command line): one per CPU"
        )
    return workers


def become_worker(before_exit: Callable[[], None] | None = None) -> None:
    """Call first in a pool's initializer: ignore Ctrl-C, and exit (after ``before_exit``) when the parent dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle; it ends the pool
    parent = multiprocessing.parent_process()
    if parent is not None:  # a parent killed with -9 cannot end the pool: leave with it instead
        threading.Thread(target=_exit_with, args=(parent.sentinel, before_exit), daemon=True).start()


def _exit_with(parent_sentinel: int, before_exit: Callable[[], None] | None) -> None:
    multiprocessing.connection.wait([parent_sentinel])
    try:
        if before_exit is not None:
            before_exit()
    finally:
        os._exit(1)


def describe_exit(exitcode: int | None) -> str:
    """How a worker process ended, from its exit code (`multiprocessing.Process.exitcode`), for an error line."""
    if exitcode is None:
        return "it vanished"
    if exitcode < 0:
        name = signal.Signals(-exitcode).name
        why = ": the out-of-memory killer, or kill -9" if exitcode == -signal.SIGKILL else ""
        return f"killed by {name}{why}"
    return f"exit code {exitcode}"
