"""Throughput of sydebo's batched signed distances against coal, measured in one run on one machine.

    python benchmarks/bench_collision.py [--knots 1 64 1024 8192] [--rounds 3] [--threads 1] [--device cpu]

The workload is the clutter scene with every pair: the robot's 63 spheres on moving bodies (URDF spheres
and the gripper's box covers) against its 15 obstacles (4 tables, 11 boxes), 945 pairs. For each knot
count K it times one ``signed_distances`` call on q [K, 7] with the Jacobian (and without it), per pair
and knot. The reference is coal's ``distance`` for one sphere-box pair, called in a Python loop over the
same 945 pairs at a few random configurations, with the shapes and placements built beforehand (so it
times coal's call alone, not forward kinematics). Ratios > 1 mean sydebo has the higher throughput. On a
shared machine the load changes from second to second, so each round times coal and then sydebo, and
the table gives medians over the rounds (ratios of medians).
"""

from __future__ import annotations

import argparse
import statistics
import time

import coal
import numpy as np
import torch

from bench_dynamics import best_time  # this folder: the shared timing rule
from sydebo.collision import base_pose, load_collision_model, scene_obstacles, signed_distances
from sydebo.robot import load_robot
from sydebo.scenes import load_scene


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--knots", type=int, nargs="+", default=[1, 64, 1024, 8192], help="B * N per call")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (coal, then sydebo)")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--coal-configurations", type=int, default=8, help="configurations in the coal loop")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    scene = load_scene("clutter")
    robot = load_robot(device=args.device)
    model = load_collision_model(robot, base_pose(scene, device=args.device))
    obstacles = scene_obstacles(scene, device=args.device)
    pairs = model.pairs(obstacles)
    count = len(pairs.part)
    generator = torch.Generator().manual_seed(0)

    def random_q(k: int) -> torch.Tensor:
        unit = torch.rand(k, robot.nq, generator=generator, dtype=torch.float64)
        return (robot.q_lower.cpu() + unit * (robot.q_upper - robot.q_lower).cpu()).to(args.device)

    # coal: the same pairs, shapes and placements prepared, one distance call per pair
    request = coal.DistanceRequest()
    request.enable_signed_distance = True
    boxes = [(coal.Box(*obstacles.size[o].tolist()),
              coal.Transform3s(obstacles.rotation[o].cpu().numpy(), obstacles.centre[o].cpu().numpy()))
             for o in range(len(obstacles.names))]
    spheres = [coal.Sphere(float(r)) for r in model.sphere_radius]
    sphere_index, obstacle_index = pairs.sphere.tolist(), pairs.obstacle.tolist()
    calls = []
    for centres in model.sphere_centres(random_q(args.coal_configurations)).cpu().numpy():
        placements = [coal.Transform3s(np.eye(3), c) for c in centres]
        calls += [(spheres[s], placements[s], *boxes[o]) for s, o in zip(sphere_index, obstacle_index)]

    def time_coal() -> float:
        t0 = time.perf_counter()
        for sphere, placement, box, box_placement in calls:
            coal.distance(sphere, placement, box, box_placement, request, coal.DistanceResult())
        return (time.perf_counter() - t0) / len(calls)

    sync = torch.cuda.synchronize if args.device.startswith("cuda") else (lambda: None)
    inputs = {k: random_q(k) for k in args.knots}

    def time_sydebo(k: int) -> tuple[float, float]:
        q = inputs[k]
        repeats = 20 if k <= 64 else 3

        def timed(jacobian: bool) -> float:
            return best_time(lambda: (signed_distances(model, obstacles, pairs, q, jacobian=jacobian), sync()),
                             repeats) / (k * count)

        return timed(True), timed(False)

    coal_rounds, ours_rounds = [], {k: [] for k in args.knots}
    for _ in range(args.rounds):
        coal_rounds.append(time_coal())
        for k in args.knots:
            ours_rounds[k].append(time_sydebo(k))
    coal_pair = statistics.median(coal_rounds)

    print(f"coal {coal.__version__}: distance per sphere-box pair {coal_pair * 1e6:.2f} us "
          f"[{min(coal_rounds) * 1e6:.2f}-{max(coal_rounds) * 1e6:.2f}] ({len(calls)} calls per round)")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {args.device}, float64, "
          f"clutter scene: {count} pairs ({count // len(obstacles.names)} spheres x {len(obstacles.names)} obstacles), "
          f"medians of {args.rounds} interleaved rounds\n")
    header = (f"{'knots':>6} | {'d + Jacobian ns/pair':>20} {'range':>11} {'vs coal':>8} | "
              f"{'d only ns/pair':>14} {'vs coal':>8} | {'call ms':>9}")
    print(header)
    print("-" * len(header))
    for k in args.knots:
        both, alone = (statistics.median(r[j] for r in ours_rounds[k]) for j in range(2))
        low, high = min(r[0] for r in ours_rounds[k]), max(r[0] for r in ours_rounds[k])
        print(f"{k:>6} | {both * 1e9:>20.0f} {f'{low * 1e9:.0f}-{high * 1e9:.0f}':>11} {coal_pair / both:>8.2f} | "
              f"{alone * 1e9:>14.0f} {coal_pair / alone:>8.2f} | {both * k * count * 1e3:>9.2f}")


if __name__ == "__main__":
    main()
