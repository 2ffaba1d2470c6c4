"""Batched DDP (sydebo.to) against Crocoddyl's RK4 FDDP on the IIWA7 joint-space reach, one run, one machine.

    python benchmarks/bench_to.py [--device cpu] [--threads 1] [--reg-init 1.0] [--scaling-max-knots 26000]

The reach: N = 100 knots, dt = 0.01 s, RK4, the paper's weights, zero start and goal velocities.
Both solvers start from Crocoddyl's default guess (x0 at every knot, quasi-static torques) and stop
on the same tolerance: sydebo's tol_fun (1e-5 on J's expected decrease) is Crocoddyl's th_stop on
its dt-scaled cost, i.e. th_stop = tol_fun * dt. Crocoddyl runs with its own regulariser schedule;
sydebo with its default (reg0 = 1e-6; ``--reg-init 1`` for the paper code's).

(a) B = 1: wall time per solve, sydebo / Crocoddyl (target <= 3).
(b) B = 64 different goals: problems per second, sydebo batched / Crocoddyl one after another
    (target >= 1, aim 3).
(a) and (b) also time sydebo with the first-stage RK4 linearisation (``ArmModel(jacobians="first")``,
    derivatives at the knot only; the rollout and line search stay exact), an option, not the default.
(c) scaling: sydebo wall time for N in {100, 200, 400} x B in {1, 8, 64, 256}, up to
    ``--scaling-max-knots`` knots in one batch (B * N), with Crocoddyl's sequential time alongside.
(d) contact modes (``--contact-batches``, ``--only-contact`` skips a-c): hold, push and throw
    segments (N = 50, dt = 0.02, stage-1 DDP, perturbed starts), time per segment, iterations, the
    linearisation's share and its time per knot, for B = 1 and 8 (``--contact-batches 1 8``).
Every ratio is measured in this run: each time is the fastest of repeats that alternate between the
two solvers (the machine may be shared), Crocoddyl's problems are built outside the timing. Costs
are compared under the same J (sydebo's knot-sampled one).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sydebo.robot import load_robot  # noqa: E402
from sydebo.threads import set_library_threads  # noqa: E402
from sydebo.to import DDPOptions, OCProblem, solve_ddp  # noqa: E402
from sydebo.to.models import ArmModel  # noqa: E402
from tests.to.oracles import crocoddyl_fddp, crocoddyl_reach  # noqa: E402

START = np.array([0.0, 0.3, 0.0, -1.2, 0.0, 0.8, 0.0])
DT = 0.01


def goals(count: int, seed: int = 0) -> np.ndarray:
    """Joint-space goals: the start plus a uniform offset of up to 0.5 rad per joint, zero velocity."""
    offsets = np.random.default_rng(seed).uniform(-0.5, 0.5, size=(count, 7))
    return np.concatenate([START + offsets, np.zeros((count, 7))], 1)


def interleaved(fns, repeats: int) -> list[tuple[float, object]]:
    """(fastest wall time, last output) of each function, calls alternating between them.

    On a machine shared with other jobs the minimum estimates the unloaded time, and alternating
    exposes every solver to the same load.
    """
    outs = [fn() for fn in fns]  # warm-up
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            outs[i] = fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return list(zip(best, outs))


def ours(robot, x_goals, N, options, device, jacobians="exact"):
    """The reach problem and a solve closure; ``jacobians="first"`` swaps in the first-stage RK4
    linearisation (``ArmModel(jacobians="first")``: the same dynamics, a cheaper search direction)."""
    x0 = torch.tensor(np.r_[START, np.zeros(7)], dtype=torch.float64, device=device)
    problem = OCProblem(robot, x0, torch.tensor(x_goals, dtype=torch.float64, device=device), N, DT)
    if jacobians != "exact":
        problem.model = ArmModel(robot, "rk4", jacobians=jacobians)
    return problem, (lambda: solve_ddp(problem, options))


CROCODDYL_THREADS = 1  # set by --threads: Crocoddyl gets as many threads as torch


def crocoddyl_problems(robot, problem, x_goals, N):
    """One Crocoddyl shooting problem per goal, with ``problem``'s weights (built outside the timing).

    Crocoddyl parallelises calc/calcDiff over knots with OpenMP (``nthreads``, 2 by default on this
    2-core machine); it is given ``--threads`` threads like torch. With 2 threads on the shared VM it
    was about 2x slower than with one (98 against 43-58 ms per solve, interleaved).
    """
    Q, R, Qf = (W[0].diagonal().cpu().numpy() for W in (problem.cost.Q, problem.cost.R, problem.cost.Qf))
    x0 = np.r_[START, np.zeros(7)]
    shootings = [crocoddyl_reach(robot.urdf_path, x0, g, N, DT, Q, R, Qf) for g in x_goals]
    for shooting in shootings:
        shooting.nthreads = CROCODDYL_THREADS
    return shootings


def crocoddyl_sequential(shootings, tol_fun):
    """Solve the shooting problems with FDDP one after another: [(xs, us, iterations, solved)]."""
    return [crocoddyl_fddp(s, th_stop=tol_fun * DT) for s in shootings]


def crocoddyl_cost(problem, solutions) -> torch.Tensor:
    """J (sydebo's knot-sampled cost) of Crocoddyl's solutions, one per problem of ``problem``."""
    xs = torch.tensor(np.stack([s[0] for s in solutions]), dtype=problem.dtype, device=problem.device)
    us = torch.tensor(np.stack([s[1] for s in solutions]), dtype=problem.dtype, device=problem.device)
    return problem.cost_of(xs, us).cpu()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads, and Crocoddyl's nthreads")
    parser.add_argument("--reg-init", type=float, default=DDPOptions().reg_init,
                        help="sydebo's initial regulariser (default: DDPOptions'; the paper code's: 1)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scaling-max-knots", type=int, default=26000)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 8, 64, 256])
    parser.add_argument("--horizons", type=int, nargs="+", default=[100, 200, 400])
    parser.add_argument("--contact-batches", type=int, nargs="*", default=[1, 8])
    parser.add_argument("--only-contact", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    set_library_threads(args.threads)  # the solvers run on the library's count (sydebo.threads)
    global CROCODDYL_THREADS
    CROCODDYL_THREADS = args.threads
    robot = load_robot("iiwa7")
    if args.device != "cpu":
        robot = robot.to(device=args.device)
    options = DDPOptions(reg_init=args.reg_init)
    device_name = torch.cuda.get_device_name() if args.device.startswith("cuda") else f"CPU, {args.threads} torch thread(s)"
    print(f"# bench_to: {device_name}; Crocoddyl nthreads {CROCODDYL_THREADS}; torch {torch.__version__}; reg_init {args.reg_init}")
    if not args.only_contact:
        free_motion(robot, args, options)
    if args.contact_batches:
        contact_modes(robot, args.contact_batches, options)


def contact_segments(robot, mode: str, B: int):
    """A batch of B contact segments (N = 50, dt = 0.02) from start poses perturbed by a seeded generator."""
    from sydebo.to.contact import push_problem, throw_problem, hold_problem
    from sydebo.kinematics import frame_pose

    generator = torch.Generator().manual_seed(B)
    zeros = torch.zeros(B, 7, dtype=torch.float64)
    if mode == "hold":
        q0 = torch.tensor([0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0], dtype=torch.float64) + 0.1 * torch.rand(B, 7, generator=generator, dtype=torch.float64)
        q1 = q0 + torch.tensor([0.4, 0.2, 0.0, 0.2, 0.0, -0.2, 0.3], dtype=torch.float64)
        return hold_problem(robot, torch.cat((q0, zeros), -1), torch.cat((q1, zeros), -1), 50, 0.02, grasp_position=[0, 0, 0.02])
    if mode == "push":
        q0 = torch.tensor([0.0, 0.7, 0.0, -1.3, 0.0, -0.6, 0.0], dtype=torch.float64) + 0.05 * torch.rand(B, 7, generator=generator, dtype=torch.float64)
        pose = frame_pose(robot, q0, "wsg_tcp")
        direction = pose[:, :2, 0] / pose[:, :2, 0].norm(dim=-1, keepdim=True)
        box = pose[:, :2, 3] + 0.09 * direction
        return push_problem(robot, torch.cat((q0, zeros), -1), box, box + 0.1 * direction, 50, 0.02)
    q0 = torch.tensor([0.0, -0.3, 0.0, -1.6, 0.0, 1.0, 0.0], dtype=torch.float64) + 0.05 * torch.rand(B, 7, generator=generator, dtype=torch.float64)
    target = torch.tensor([1.5, 0.0, 0.0], dtype=torch.float64) + 0.2 * torch.rand(B, 3, generator=generator, dtype=torch.float64) * torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64)
    return throw_problem(robot, torch.cat((q0, zeros), -1), target, 50, 0.02)


def contact_modes(robot, batches, options):
    print("\n## (d) contact modes, N = 50, dt = 0.02, stage-1 DDP")
    print("| mode | B | total (s) | per segment (s) | iterations (median, max) | linearize share | linearize per knot (ms) | converged |")
    print("|---|---|---|---|---|---|---|---|")
    for mode in ("hold", "push", "throw"):
        for B in batches:
            problem = contact_segments(robot, mode, B)
            start = time.perf_counter()
            result = solve_ddp(problem, options)
            total = time.perf_counter() - start
            linearize = result.timings.get("linearize", 0.0)
            share = linearize / max(result.wall_time, 1e-12)
            # linearize runs once per iteration on the problems still running: sum_b iterations_b * N knots
            per_knot = 1e3 * linearize / max(int(result.iterations.sum()) * problem.N, 1)
            print(f"| {mode} | {B} | {total:.2f} | {total / B:.2f} | {int(result.iterations.median())}, "
                  f"{int(result.iterations.max())} | {share:.0%} | {per_knot:.2f} | {sum(s == 'converged' for s in result.status)}/{B} |")


def free_motion(robot, args, options):
    # (a) B = 1.
    goal = goals(1)
    problem, solve = ours(robot, goal, 100, options, args.device)
    _, solve_first = ours(robot, goal, 100, options, args.device, jacobians="first")
    shootings = crocoddyl_problems(robot, problem, goal, 100)
    (t_ours, result), (t_first, first), (t_croc, solutions) = interleaved(
        [solve, solve_first, lambda: crocoddyl_sequential(shootings, options.tol_fun)], args.repeats)
    J_croc, it_croc = crocoddyl_cost(problem, solutions), [s[2] for s in solutions]
    print("\n## (a) B = 1, N = 100")
    print("| solver | wall time (ms) | iterations | J | status |")
    print("|---|---|---|---|---|")
    print(f"| sydebo DDP | {1e3 * t_ours:.1f} | {result.iterations.item()} | {result.cost.item():.2f} | {result.status[0]} |")
    print(f"| sydebo DDP, first-stage Jacobians | {1e3 * t_first:.1f} | {first.iterations.item()} | {first.cost.item():.2f} | {first.status[0]} |")
    print(f"| Crocoddyl FDDP | {1e3 * t_croc:.1f} | {it_croc[0]} | {J_croc.item():.2f} | |")
    print(f"ratio sydebo / Crocoddyl wall time: {t_ours / t_croc:.2f} (target <= 3); first-stage Jacobians {t_first / t_croc:.2f}")
    phases = ", ".join(f"{k} {1e3 * v / max(result.iterations.item(), 1):.1f}" for k, v in result.timings.items())
    print(f"sydebo per-iteration phases (ms): {phases}")

    # (b) B = 64 different goals.
    goal = goals(64, seed=1)
    problem, solve = ours(robot, goal, 100, options, args.device)
    _, solve_first = ours(robot, goal, 100, options, args.device, jacobians="first")
    shootings = crocoddyl_problems(robot, problem, goal, 100)
    (t_ours, result), (t_first, first), (t_croc, solutions) = interleaved(
        [solve, solve_first, lambda: crocoddyl_sequential(shootings, options.tol_fun)], max(1, args.repeats - 1))
    J_croc, it_croc = crocoddyl_cost(problem, solutions), [s[2] for s in solutions]
    gap = (result.cost.cpu() - J_croc) / J_croc
    gap_first = (first.cost.cpu() - J_croc) / J_croc
    print("\n## (b) B = 64 different goals, N = 100")
    print("| solver | total (s) | problems/s | iterations (median, max) |")
    print("|---|---|---|---|")
    print(f"| sydebo DDP, batched | {t_ours:.2f} | {64 / t_ours:.1f} | {int(result.iterations.median())}, {int(result.iterations.max())} |")
    print(f"| sydebo DDP, batched, first-stage Jacobians | {t_first:.2f} | {64 / t_first:.1f} | "
          f"{int(first.iterations.median())}, {int(first.iterations.max())} |")
    print(f"| Crocoddyl FDDP, sequential | {t_croc:.2f} | {64 / t_croc:.1f} | {int(np.median(it_croc))}, {max(it_croc)} |")
    print(f"throughput ratio sydebo / Crocoddyl: {t_croc / t_ours:.2f} (target >= 1, aim 3); first-stage Jacobians {t_croc / t_first:.2f}")
    print(f"converged: {sum(s == 'converged' for s in result.status)}/64 (first-stage: {sum(s == 'converged' for s in first.status)}/64); "
          f"(J_sydebo - J_Crocoddyl) / J_Crocoddyl: median {gap.median():.2e}, max {gap.max():.2e} "
          f"(first-stage: median {gap_first.median():.2e}, max {gap_first.max():.2e})")
    phases = ", ".join(f"{k} {1e3 * v / max(int(result.iterations.max()), 1):.0f}" for k, v in result.timings.items())
    print(f"sydebo per-iteration phases (ms): {phases}")

    # (c) scaling.
    print(f"\n## (c) scaling (sydebo batched vs Crocoddyl sequential; batches over {args.scaling_max_knots} knots skipped)")
    print("| N | B | sydebo (s) | per problem (ms) | iterations max | Crocoddyl sequential (s) | throughput ratio |")
    print("|---|---|---|---|---|---|---|")
    for N in args.horizons:
        for B in args.batches:
            if B * N > args.scaling_max_knots:
                print(f"| {N} | {B} | skipped | | | | |")
                continue
            goal = goals(B, seed=2)
            problem, solve = ours(robot, goal, N, options, args.device)
            shootings = crocoddyl_problems(robot, problem, goal[: min(B, 16)], N)  # linear in B: time 16, scale
            (t_ours, result), (t_croc, _) = interleaved(
                [solve, lambda: crocoddyl_sequential(shootings, options.tol_fun)], 1 if B * N > 2000 else args.repeats)
            t_croc *= B / len(shootings)
            print(f"| {N} | {B} | {t_ours:.3f} | {1e3 * t_ours / B:.1f} | {int(result.iterations.max())} | "
                  f"{t_croc:.3f} | {t_croc / t_ours:.2f} |")


if __name__ == "__main__":
    main()
