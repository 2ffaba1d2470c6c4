"""Torch intra-op threads for sydebo's work: one thread against more, measured in one run.

    python benchmarks/bench_threads.py [--threads 1 2] [--batches 1 64 1024 8192] [--rounds 3]

Times, at each batch size B and each thread count, ``forward_dynamics`` and ``rk4_jacobians`` (per
state) and batched DDP on B joint-space reaches (IIWA7, N = 50, dt = 0.02, 10 iterations, per problem;
B <= 64). The rounds interleave the thread counts, so that the machine's load falls on all of them
alike; the table gives the median over rounds and each count's time as a ratio of one thread's (> 1:
slower than one thread). This is what `sydebo.threads` (one thread by default) rests on; run it on the
machine you plan on.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from sydebo import dynamics
from sydebo.robot import load_robot
from sydebo.threads import set_library_threads
from sydebo.to import DDPOptions, OCProblem, solve_ddp

KNOTS, DT = 50, 0.02
DDP_MAX_BATCH = 64


def timed(fn, min_seconds: float = 0.3) -> float:
    """Median wall time (s) of repeated calls after a warm-up, at least ``min_seconds`` in all."""
    fn()
    times, start = [], time.perf_counter()
    while len(times) < 3 or time.perf_counter() - start < min_seconds:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def workloads(robot, batch: int, generator: torch.Generator):
    """(name, callable, items per call) at one batch size."""
    lower, upper = robot.q_lower * 0.8, robot.q_upper * 0.8
    q = lower + (upper - lower) * torch.rand(batch, robot.nq, generator=generator, dtype=robot.dtype)
    qd = torch.randn(batch, robot.nq, generator=generator, dtype=robot.dtype)
    tau = torch.randn(batch, robot.nq, generator=generator, dtype=robot.dtype) * 5
    x = torch.cat((q, qd), 1)
    goal = torch.cat((q.flip(0), torch.zeros_like(qd)), 1)
    rest = torch.cat((q, torch.zeros_like(qd)), 1)
    problem = OCProblem(robot, rest, goal, KNOTS, DT)
    options = DDPOptions(max_iterations=10)
    return [("forward_dynamics", lambda: dynamics.forward_dynamics(robot, q, qd, tau), batch),
            ("rk4_jacobians", lambda: dynamics.rk4_jacobians(robot, x, tau, DT), batch),
            ("solve_ddp (10 iterations)", lambda: solve_ddp(problem, options), batch)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024, 8192])
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    robot = load_robot()
    generator = torch.Generator().manual_seed(0)
    print(f"# bench_threads: torch {torch.__version__}, {torch.get_num_threads()} threads by torch's default, "
          f"float64, {args.rounds} interleaved rounds")
    print("| workload | B | " + " | ".join(f"{n} thread(s) (us/item)" for n in args.threads) + " | "
          + " | ".join(f"{n} vs 1" for n in args.threads if n != 1) + " |")
    print("|---|---|" + "---|" * (2 * len(args.threads) - (1 in args.threads)))
    for batch in args.batches:
        jobs = workloads(robot, batch, generator)
        for name, fn, items in jobs:
            if name.startswith("solve_ddp") and batch > DDP_MAX_BATCH:
                continue  # a minute per call beyond this on 2 cores
            samples = {n: [] for n in args.threads}
            for _ in range(args.rounds):
                for n in args.threads:
                    torch.set_num_threads(n)
                    set_library_threads(n)  # solve_ddp runs on the library's count
                    samples[n].append(timed(fn) / items * 1e6)
            median = {n: statistics.median(v) for n, v in samples.items()}
            base = median.get(1)
            ratios = [f"{median[n] / base:.2f}" if base else "" for n in args.threads if n != 1]
            print(f"| {name} | {batch} | " + " | ".join(f"{median[n]:.2f}" for n in args.threads) + " | "
                  + " | ".join(ratios) + " |", flush=True)


if __name__ == "__main__":
    main()
