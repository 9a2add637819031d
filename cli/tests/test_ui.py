"""The progress bars: a finished bar leaves the display, and off a terminal nothing redraws them."""

from __future__ import annotations

import threading

from bevmod_cli.ui import RichProgress


def test_finished_bars_leave_the_display_and_nothing_redraws_off_a_terminal():
    threads = threading.active_count()
    with RichProgress() as progress:  # pytest captures stderr: not a terminal
        assert threading.active_count() == threads  # no refresh thread
        for number in range(500):  # a chain's bar per drive
            progress.start(f"drive {number}", f"drive {number}", 8)
            progress.advance(f"drive {number}", 8)
        progress.start("epoch 1", "epoch 1/2", 3)
        progress.advance("epoch 1")
        progress.status("epoch 1", "loss 0.5")
        assert [(t.description, t.completed, t.fields["status"]) for t in progress._bars.tasks] == [
            ("epoch 1/2", 1, "loss 0.5")
        ]
        progress.advance("epoch 1", 2)
        progress.status("epoch 1", "loss 0.4")  # the loop's status after its last step: the bar is gone, no error
        assert progress._bars.tasks == []
