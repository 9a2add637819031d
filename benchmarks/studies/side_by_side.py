"""Training runs side by side on a CPU: one run on every core against one run per core on one thread each.

    python -m benchmarks.studies.side_by_side                      # variants depth and front, 3 rounds of 20 steps
    python -m benchmarks.studies.side_by_side --variants flow --rounds 1 --steps 10

What `bevmod demo` and `bevmod reproduce` choose between on a CPU
(`ChainConfig.train_jobs`): train their runs one after the other, each with
torch's threads on all usable cores, or side by side, one run per core. Each
variant's tiny training step (`bench_speed.tiny_training_step`: the preset's
batch of random inputs, forward, loss, backward, Ranger step, fp32 or bf16 as
`--precision auto` takes it here) is timed (a) in one process on all cores and
(b) in one process per core with one thread each, stepping at once (they start
together at a barrier). The figure is samples per second over all processes;
(a) and (b) are taken in turns, medians over the rounds. Small convolutions
keep two threads far from twice one thread's speed, which is what (b) gains.
(c) is one run on one thread with the other cores idle: what a run left over
would train at if it kept one core (the chain gives it every core, (a)).
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import time
from typing import Any

import torch

from benchmarks.bench_speed import tiny_training_step

# bench_model.py and bench_speed.py sit beside this script, so `python -m benchmarks.studies.side_by_side` finds them.
from benchmarks.common import machine
from bevmod_core.workers import usable_cpus
from bevmod_model.runtime import cpu_has_bf16


def _steps(variant: str, threads: int, steps: int, barrier: Any, results: Any) -> None:
    torch.set_num_threads(threads)
    step, batch_size = tiny_training_step(variant, torch.bfloat16 if cpu_has_bf16() else None)
    for _ in range(2):  # warm-up: allocation, oneDNN's choice of kernels
        step()
    barrier.wait()
    started = time.perf_counter()
    for _ in range(steps):
        step()
    results.put(steps * batch_size / (time.perf_counter() - started))


def samples_per_s(variant: str, processes: int, threads: int, steps: int) -> float:
    """Samples per second over ``processes`` processes of ``threads`` threads each, all stepping at once."""
    context = multiprocessing.get_context("spawn")
    barrier, results = context.Barrier(processes), context.Queue()
    started = [context.Process(target=_steps, args=(variant, threads, steps, barrier, results))
               for _ in range(processes)]  # fmt: skip
    for process in started:
        process.start()
    rates = [results.get() for _ in started]
    for process in started:
        process.join()
    return sum(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="*", default=["depth", "front"])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=20)
    args = parser.parse_args()
    cpus = usable_cpus()
    print(machine())
    print(f"precision: {'bf16 + channels_last' if cpu_has_bf16() else 'fp32'} (what --precision auto takes here)")
    print("| variant | (a) one run, all cores | (b) one run per core, one thread each | b / a | (c) one run, one "
          "thread, the other cores idle | a / c |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for variant in args.variants:
        one, side_by_side, alone = [], [], []
        for _ in range(args.rounds):
            one.append(samples_per_s(variant, 1, cpus, args.steps))
            side_by_side.append(samples_per_s(variant, cpus, 1, args.steps))
            alone.append(samples_per_s(variant, 1, 1, args.steps))
        a, b, c = statistics.median(one), statistics.median(side_by_side), statistics.median(alone)
        print(f"| {variant} | {a:.1f} samples/s ({cpus} threads) | {b:.1f} samples/s ({cpus} x 1 thread) | "
              f"{b / a:.2f}x | {c:.1f} samples/s | {a / c:.2f}x |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
