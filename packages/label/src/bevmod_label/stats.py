"""Class statistics like the paper's Table 1: labelled object-frames per class, moving and static."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from typing import Any


class ClassCounts:
    """Counts of labelled (class, moving) object-frames; adds up across drives."""

    def __init__(self, counts: Counter[tuple[str, bool]] | None = None):
        self.counts: Counter[tuple[str, bool]] = counts or Counter()

    def add(self, object_class: str, moving: bool) -> None:
        self.counts[(object_class, bool(moving))] += 1

    def __add__(self, other: ClassCounts) -> ClassCounts:
        return ClassCounts(self.counts + other.counts)

    def table(self, classes: Sequence[str]) -> dict[str, dict[str, int]]:
        """``{class: {"static": n, "moving": n, "total": n}}`` for every class asked for, zeros included."""
        out = {}
        for c in classes:
            static, moving = self.counts[(c, False)], self.counts[(c, True)]
            out[c] = {"static": static, "moving": moving, "total": static + moving}
        return out

    @classmethod
    def from_table(cls, table: dict[str, dict[str, int]]) -> ClassCounts:
        counts: Counter[tuple[str, bool]] = Counter()
        for c, row in table.items():
            counts[(c, False)] = row["static"]
            counts[(c, True)] = row["moving"]
        return cls(counts)


def format_table(table: dict[str, dict[str, int]]) -> str:
    """Plain-text table: one column per class, rows Static / Moving / Total (as in the paper)."""
    classes = list(table)
    width = max([len(c) for c in classes] + [7])
    lines = ["Type/Class".ljust(10) + "".join(c.rjust(width + 2) for c in classes)]
    for row in ("static", "moving", "total"):
        lines.append(row.capitalize().ljust(10) + "".join(str(table[c][row]).rjust(width + 2) for c in classes))
    return "\n".join(lines)


def statistics_record(
    counts: ClassCounts, classes: Iterable[str], frames: int, frames_with_image: int
) -> dict[str, Any]:
    table = counts.table(list(classes))
    return {
        "per_class": table,
        "frames": frames,
        "frames_with_image": frames_with_image,
        "labelled_objects": sum(row["total"] for row in table.values()),
        "moving_objects": sum(row["moving"] for row in table.values()),
    }
