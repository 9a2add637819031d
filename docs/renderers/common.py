"""What every renderer shares: the closing line that says which version, day and machine made a table's figures."""

from __future__ import annotations


def stamp(version: str, date: str, machine: str, command: str | None = None) -> str:
    """``_bevmod 0.2.0, 2026-12-24, 2 cores of an AMD EPYC (AVX2): `bevmod reproduce`._``; date is cut to the day."""
    line = f"bevmod {version}, {date[:10]}, {machine}"
    if command:
        line += f": `{command}`"
    return f"_{line}._"
