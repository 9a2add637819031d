"""How long the README's commands take, one line per kind of CPU measured (docs/results/timings.json).

The file holds, per command, the runs that timed it: the version and date, the machine, the wall-clock minutes
and what the run printed or counted. Each is a measurement of a fresh run with nothing else running.
"""

from __future__ import annotations

from typing import Any

from common import stamp


def _lines(entry: dict[str, Any]) -> str:
    lines = ["| CPU | minutes | what it measured |", "|---|---|---|"]
    for run in entry["runs"]:
        made = stamp(run["version"], run["date"], run["machine"])
        lines.append(f"| {run['cpu']} | {run['minutes']:.1f} | {run['what']} {made} |")
    return "\n".join(lines)


def demo(data: dict[str, Any]) -> str:
    """The demo's minutes by CPU, and the comparison the last run printed."""
    entry = data["demo"]
    return f"How long `{entry['command']}` takes:\n\n" + _lines(entry)


def tests(data: dict[str, Any]) -> str:
    """The test command's minutes by CPU."""
    entry = data["tests"]
    return f"How long `{entry['command']}` takes:\n\n" + _lines(entry)
