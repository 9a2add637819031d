"""Fixtures every package's tests share: where the real samples in ``../shared`` are.

The samples live beside the project, not in it (``BEVMOD_SHARED`` overrides the
place); tests that need them skip with the reason where they are absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

SHARED = Path(os.environ.get("BEVMOD_SHARED", Path(__file__).resolve().parent.parent / "shared"))


def _shared(relative: str) -> Path:
    path = SHARED / relative
    if not path.exists():
        pytest.skip(f"{path} is absent: the real sample lives in ../shared beside the project (or set BEVMOD_SHARED)")
    return path


@pytest.fixture(scope="session")
def kitti_sample() -> Path:
    """The real KITTI raw root holding 2011_09_26_drive_0001_sync (images 0-5 at 497x150)."""
    return _shared("kitti-sample")


@pytest.fixture(scope="session")
def flow_sample() -> Path:
    """The real Middlebury RubberWhale pair and its ground-truth flow."""
    return _shared("flow-sample/middlebury")
