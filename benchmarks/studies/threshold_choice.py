"""How well a decision threshold chosen on one set of drives carries to others.

    python -m benchmarks.studies.threshold_choice RUN/best.pt [RUN2/best.pt ...] \\
        --set val8=demo/labels.mcap:demo/flow.h5:'*_0289_sync,*_029[0-6]_sync' \\
        --set val32=demo/labels.mcap:demo/flow.h5:'*_0289_sync,*_029?_sync,*_03[01]?_sync,*_0320_sync' \\
        --set test=demo/labels.mcap:demo/flow.h5:'*_032[1-9]_sync,*_03[34]?_sync,*_035[0-2]_sync'

A set is ``NAME=LABELS:FLOW:GLOB[,GLOB...]``; naming a set twice adds drives of
another labels file to it. For every checkpoint and set, the moving IoU of the
vehicles (as `bevmod eval` scores them) at every threshold 0.01 .. 0.99, and
then, for each set as the one that chooses (the highest IoU there, the lowest
threshold on ties: what `bevmod train` does on its validation drives), the
threshold it picks and the moving IoU that gives on every set, beside each
set's own best (an upper bound no choice reaches) and the checkpoint's stored
threshold.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from benchmarks.common import ScoredFrames, machine
from bevmod_core.metrics import ScoreHistogram
from bevmod_model import load_checkpoint
from bevmod_train.metrics import BINS  # the thresholds bevmod train tries: 0.01 .. 0.99


def parse_set(text: str) -> tuple[str, Path, Path, list[str]]:
    name, _, rest = text.partition("=")
    parts = rest.split(":", 2)
    if not name or len(parts) != 3 or not parts[2]:
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=LABELS:FLOW:GLOB[,GLOB...]")
    labels, flow, globs = parts
    return name, Path(labels), Path(flow), globs.split(",")


def histograms(checkpoint: Path, sets: list[tuple[str, Path, Path, list[str]]]) -> dict[str, ScoreHistogram]:
    """The moving probabilities of the vehicles' cells and of the others, binned, per set."""
    found: dict[str, ScoreHistogram] = defaultdict(lambda: ScoreHistogram(BINS))
    for name, labels, flow, globs in sets:
        frames = ScoredFrames(argparse.Namespace(checkpoint=checkpoint, labels=labels, flow=flow, drives=globs))
        if not frames.samples:
            raise SystemExit(f"set {name}: no labelled frame with flow in {labels} matches {', '.join(globs)}")
        for frame in frames:
            found[name].add(frame.probability[0], frame.moving)
    return found


def report(checkpoint: Path, sets: list[tuple[str, Path, Path, list[str]]]) -> None:
    """One checkpoint's lines: its stored threshold, each set's choice, each set's own best."""
    names = list(dict.fromkeys(name for name, *_ in sets))
    stored = load_checkpoint(checkpoint).record.threshold
    by_set = histograms(checkpoint, sets)
    ious = {name: np.array([np.nan if v is None else v for v in by_set[name].ious()]) for name in names}

    def row(threshold: float) -> str:
        return "  ".join(f"{100 * ious[name][round(threshold * BINS)]:.1f}" for name in names)

    print(f"\n{checkpoint} (stored threshold {stored:.2f}): moving IoU in % on " + ", ".join(names))
    print(f"  stored {stored:.2f}: {row(stored)}")
    for chooser in names:
        threshold, _ = by_set[chooser].best_threshold()
        print(f"  {chooser} chooses {threshold:.2f}: {row(threshold)}")
    best = [f"{100 * np.nanmax(ious[name]):.1f} at {np.nanargmax(ious[name]) / BINS:.2f}" for name in names]
    print("  each set's own best: " + "  ".join(best))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoints", type=Path, nargs="+")
    parser.add_argument("--set", dest="sets", type=parse_set, action="append", required=True, metavar="NAME=L:F:G")
    args = parser.parse_args()
    print(machine())
    for checkpoint in args.checkpoints:
        report(checkpoint, args.sets)


if __name__ == "__main__":
    main()
