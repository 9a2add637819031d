"""Computing the fields of segments, in this process or in worker processes.

Each worker decodes its frames in a thread a few frames ahead of the flow
call (PNG decoding and OpenCV release the GIL), each frame once even where
it ends one pair and starts the next, so the flow call is not kept waiting
for its frames when a core is free.
"""

from __future__ import annotations

import contextlib
import sys
from collections import deque
from collections.abc import Generator, Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from functools import partial

import numpy as np

from bevmod_core.errors import InputError
from bevmod_core.flowcache import to_float16
from bevmod_core.pool import Jobs, Worker, imap_jobs
from bevmod_core.progress import NullProgress, Progress
from bevmod_flow.backends import FlowConfig, prepare_frame
from bevmod_flow.plan import Segment, SourceOpener

LOOKAHEAD = 3  # frames decoded ahead of the flow call: a decode takes a fifth of a pair's flow at 1242x375
Result = tuple[Segment, list[np.ndarray], tuple[int, int]]  # the segment, its float16 fields, the image size (W, H)
Frame = tuple[tuple[str, int], np.ndarray, tuple[int, int]]  # (drive, frame), prepared image, image size (W, H)


class SegmentWorker:
    """Computes the fields of segments; one per process, holding its own frame source and backend."""

    def __init__(self, open_source: SourceOpener, config: FlowConfig):
        self._stack = contextlib.ExitStack()
        self.source = self._stack.enter_context(open_source())
        self.backend = config.make_backend()
        self.scale = config.scale

    def run(self, segments: Sequence[Segment]) -> Generator[Result, None, None]:
        """The fields of each segment, in order."""
        frames = self._decoded(_frames_needed(segments))
        with contextlib.closing(frames):
            last: Frame | None = None
            for segment in segments:
                start = (segment.drive, segment.frames[0] - 1)
                prev = last if last is not None and last[0] == start else next(frames)
                pairs = []
                for frame in segment.frames:
                    current = next(frames)
                    _check_size(segment.drive, frame, current[2], prev[2])
                    pairs.append((prev[1], current[1]))
                    prev = current
                last = prev
                yield segment, [to_float16(field) for field in self._flows(pairs)], prev[2]

    def _flows(self, pairs: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        """The fields of a segment's pairs: in batches where the backend runs them so (`RAFTFlow.flow_batch`)."""
        flow_batch = getattr(self.backend, "flow_batch", None)
        if flow_batch is not None:
            return list(flow_batch([p for p, _ in pairs], [n for _, n in pairs]))
        return [self.backend(p, n) for p, n in pairs]

    def _load(self, drive: str, frame: int) -> Frame:
        image = self.source.image(drive, frame)
        return (drive, frame), prepare_frame(self.backend, image, self.scale), (image.shape[1], image.shape[0])

    def _decoded(self, keys: Iterable[tuple[str, int]]) -> Generator[Frame, None, None]:
        """The frames of ``keys`` in order, decoded by one thread (the source is not shared) ``LOOKAHEAD`` ahead."""
        pending = iter(keys)
        decoder = ThreadPoolExecutor(1, thread_name_prefix="bevmod-decode")
        window: deque[Future[Frame]] = deque()
        try:
            for key in pending:
                window.append(decoder.submit(self._load, *key))
                if len(window) > LOOKAHEAD:
                    yield window.popleft().result()
            while window:
                yield window.popleft().result()
        finally:
            decoder.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        self._stack.close()


def _frames_needed(segments: Sequence[Segment]) -> list[tuple[str, int]]:
    """Every frame the segments read, in order, each once: a segment's predecessor frame is often the last one's end."""
    keys: list[tuple[str, int]] = []
    for segment in segments:
        for frame in (segment.frames[0] - 1, *segment.frames):
            if not keys or keys[-1] != (segment.drive, frame):
                keys.append((segment.drive, frame))
    return keys


def _check_size(drive: str, frame: int, size: tuple[int, int], prev_size: tuple[int, int]) -> None:
    if size != prev_size:
        raise InputError(
            f"drive {drive}: frame {frame} is {size[0]}x{size[1]} but frame {frame - 1} is {prev_size[0]}x{prev_size[1]}"
        )


_worker: SegmentWorker | None = None  # each worker process's own


def _start_worker(open_source: SourceOpener, config: FlowConfig) -> None:
    global _worker
    _worker = SegmentWorker(open_source, config)
    if "torch" in sys.modules:  # a learned backend: its convolutions too (the pool sets OpenCV's threads)
        sys.modules["torch"].set_num_threads(1)


def _run_segment(segment: Segment, progress: Progress) -> Result:
    assert _worker is not None, "the pool's worker start did not run"
    with contextlib.closing(_worker.run([segment])) as results:
        return next(results)


def compute(
    open_source: SourceOpener, config: FlowConfig, segments: list[Segment], workers: int
) -> Generator[Result, None, None]:
    """Fields of each segment, in the order they finish: in this process for one worker, else in worker processes
    (`bevmod_core.pool`), each with its own frame source and backend."""
    if not segments:
        return
    if workers == 1:  # one worker runs the segments in order, decoding a frame shared by two segments once
        worker = SegmentWorker(open_source, config)
        try:
            yield from worker.run(segments)
        finally:
            worker.close()
        return
    computing = Jobs(
        where=lambda segment: f"drive {segment.drive} frames {segment.frames[0]}-{segment.frames[-1]}",
        doing="computing the flow of",
        noun="segment",
        hint="the finished parts are kept: rerun to resume, with fewer --workers if memory is short",
    )
    start = Worker(start=partial(_start_worker, open_source, config))
    for _, result in imap_jobs(_run_segment, segments, workers, NullProgress(), computing, start):
        yield result
