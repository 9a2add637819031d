"""Jobs for test_pool.py, in a module of their own: the pool's spawned workers import them by name."""

from __future__ import annotations

import os
import signal

from bevmod_core.errors import ConfigError


def square(item: int, progress: object) -> int:
    return item * item


def refuse_three(item: int, progress: object) -> int:
    if item == 3:
        raise ConfigError("three is not allowed", f"/in/item-{item}", hint="leave it out")
    return item


def bug_on_two(item: int, progress: object) -> int:
    if item == 2:
        raise ZeroDivisionError("a bug in the job")
    return item


def die_on_one(item: int, progress: object) -> int:
    if item == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    return item


_started: list[str] = []


def remember(marker: str) -> None:
    _started.append(marker)


def started(item: int, progress: object) -> list[str]:
    return list(_started)
