"""What every stage's worker processes share: how many to run, how a worker behaves, how to say how one died,
and how a user error raised in one reaches the user.

The stages run their workers in `bevmod_core.pool`; training and evaluation
read samples in torch DataLoader workers. A worker ignores Ctrl-C (the parent
handles it and ends the pool) and leaves by itself when the parent dies, so a
``kill -9`` of the parent leaves no orphan working on.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import re
import signal
import threading
from collections.abc import Callable

from bevmod_core.errors import BevmodError, ConfigError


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


_LOADER_WORKER = re.compile(r"Caught \w+ in DataLoader worker process \d+\.\nOriginal Traceback")


def user_error_from_worker(error: BevmodError) -> BevmodError:
    """A user error raised in a torch DataLoader worker, as the worker raised it: one line.

    A process-pool worker's error reaches the parent pickled, whole (`BevmodError.__reduce__`). torch's
    DataLoader instead raises in the parent a new error of the worker's type whose text is the worker's whole
    traceback ("Caught InputError in DataLoader worker process 0. Original Traceback ..."); its last line is
    the worker's error. Any other error is returned as it is.
    """
    text = error.message
    if error.path is not None or not _LOADER_WORKER.match(text):
        return error
    kind = type(error)
    last = text.rstrip("\n").rsplit("\n", 1)[-1]
    prefix = f"{kind.__module__}.{kind.__qualname__}: "
    return kind(last.removeprefix(prefix)) if last.startswith(prefix) else error
