"""Batched IK: sydebo's inverse_kinematics against pytorch-kinematics' PseudoInverseIK, on the query's own batches.

    python benchmarks/bench_ik.py [--depth 3] [--rounds 3] [--threads 1] [--random-batches 16 256]
                                  [--fk-batches 1 64 1024 8192]

The batches: ``GeometricQuery`` (built-in configs) expands the clutter and conveyor search trees
breadth first for ``--depth`` levels (1: the approaches; 2: the grasps, no IK; 3: the carrying moves),
one ``expand`` per node as the search does, and every ``inverse_kinematics`` call it makes is recorded
(the robot with the query's joint margin, targets, seeds, options). A second set, "random", has one
batch per ``--random-batches`` size: reachable targets (FK of uniform q in the query's box) with
uniform random seeds, the query's IK options. Every batch is replayed into:

- sydebo: the same call with each step rule of ``kinematics.STEP_RULES`` ("sydebo descent": a projected
  step taken only when it lowers the error, adaptive damping; "sydebo projected": every projected step
  taken, damping 1e-9 + 0.1 |e|^2); the first is the reference of the "vs ref" and "same" columns.
- pytorch-kinematics 0.10.0 ``PseudoInverseIK`` on a float64 chain to the IK frame, the query's box
  (planning limits less the joint margin) as the chain's limits, the same tolerances and iteration
  cap, from the same starts per target (``tests/pk_oracle.py``), in the configurations of
  ``PK_CONFIGS``; of its converged starts the one closest to the seed is taken (sydebo's rule).

Success is judged alike for every solver: FK of the returned q (``sydebo.kinematics.frame_pose``,
equal to pytorch-kinematics' to 1e-15, tests/test_kinematics_oracle.py) within the position and
rotation tolerances, and q within the box. "same" counts the targets whose outcome equals the reference's;
|q-seed| (rad), position and rotation errors (medians) are over the targets every solver solved.
Times are per batch, solver set-up included, the median over ``--rounds`` rounds that run every
solver on every batch in turn; "vs ref" is the reference's total time over the solver's in the same
run (> 1: faster than the reference); ms/iter is the total time over the summed per-batch iteration counts.

A last table times the kernels underneath, per call at batch sizes ``--fk-batches`` (uniform q in the
URDF box): the IK frame's pose (``frame_pose`` / ``SerialChain.forward_kinematics``), its Jacobian
(``frame_jacobian`` / ``SerialChain.jacobian``) and both (two calls / ``jacobian(ret_eef_pose=True)``),
medians of 20 calls in each of ``--rounds`` interleaved rounds.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import sydebo.query.ik as ik_module  # noqa: E402
from sydebo import kinematics  # noqa: E402
from sydebo.query import GeometricQuery, default_query_config  # noqa: E402
from sydebo.robot import load_robot  # noqa: E402
from sydebo.scenes import load_scene  # noqa: E402
from sydebo.symbolic import problem_from_scene  # noqa: E402
from tests.pk_oracle import float64_chain, ik_starts, pk_inverse_kinematics, serial_chain  # noqa: E402

# PseudoInverseIK options beyond the common ones (tolerances, iteration cap, starts, limits).
PK_CONFIGS = {
    "pk defaults": {},
    "pk projected, stop at first": {"clamp_to_limits": True, "enforce_joint_limits": False,
                                    "early_stopping_any_converged": True},
}


@dataclasses.dataclass
class Call:
    """One IK batch: the IK robot's box, targets, seeds and the remaining ``inverse_kinematics`` options."""

    scene: str
    q_max: torch.Tensor  # [n], |q| <= q_max
    target: torch.Tensor  # [B, 4, 4]
    q_seed: torch.Tensor  # [B, n]
    options: dict

    @property
    def starts(self) -> torch.Tensor:
        return ik_starts(self.q_seed, self.q_max, self.options["n_seeds"], self.options["seed"])


def record_calls(robot, scenes: tuple[str, ...], depth: int) -> list[Call]:
    """The IK calls of ``depth`` levels of breadth-first expansion of each scene's search tree."""
    calls: list[Call] = []
    solve = ik_module.inverse_kinematics

    def recording(ik_robot, target, q_seed=None, step_rule="descent", **options):  # each solver sets its own rule
        calls.append(Call(scene, ik_robot.planning_limits.q_max.clone(), target.clone(), q_seed.clone(), options))
        return solve(ik_robot, target, q_seed=q_seed, step_rule=step_rule, **options)

    ik_module.inverse_kinematics = recording  # the query's IK module binds the name at import
    try:
        for scene in scenes:
            loaded = load_scene(scene)
            task, query = problem_from_scene(loaded).load(), GeometricQuery(loaded, robot)
            frontier = [(task.initial_state, query.initial_state())]
            for _ in range(depth):
                children = []
                for state, (world, robot_state) in frontier:
                    successors = sorted(task.get_successor_states(state), key=lambda pair: pair[0].name)
                    requests = query.expand(world, robot_state, [op.name for op, _ in successors])
                    children += [(s, (r.world, r.robot)) for (_, s), r in zip(successors, requests) if r.feasible]
                frontier = children
    finally:
        ik_module.inverse_kinematics = solve
    return calls


def random_calls(robot, sizes: list[int], scene: str) -> list[Call]:
    """One batch per size: reachable targets in the box of ``scene``'s query config, random seeds."""
    ik = default_query_config(load_scene(scene).scenario).ik
    q_max = robot.planning_limits.q_max - ik.joint_margin
    options = dict(frame=robot.tcp_frame, n_seeds=ik.n_seeds, position_tolerance=ik.position_tolerance,
                   rotation_tolerance=ik.rotation_tolerance, max_iterations=ik.max_iterations, seed=ik.seed)
    calls = []
    for size in sizes:
        generator = torch.Generator().manual_seed(size)
        q_true, q_seed = ((2 * torch.rand(2, size, robot.nq, generator=generator, dtype=robot.dtype) - 1) * q_max)
        calls.append(Call(f"random {size}", q_max, kinematics.frame_pose(robot, q_true, robot.tcp_frame), q_seed, options))
    return calls


def solve_sydebo(robot, call: Call, step_rule: str) -> tuple[torch.Tensor, int]:
    limits = dataclasses.replace(robot.planning_limits, q_max=call.q_max)
    ik_robot = dataclasses.replace(robot, planning_limits=limits)
    result = kinematics.inverse_kinematics(ik_robot, call.target, q_seed=call.q_seed, step_rule=step_rule,
                                           **call.options)
    return result.q, result.iterations


def solve_pk(chain, call: Call, starts: torch.Tensor, options: dict) -> tuple[torch.Tensor, int]:
    o = call.options
    return pk_inverse_kinematics(chain, call.target, call.q_seed, starts, call.q_max, o["position_tolerance"],
                                 o["rotation_tolerance"], o["max_iterations"], **options)


def errors(robot, call: Call, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(success [B], position error [B], rotation error [B]) of q for the call's targets."""
    position, rotation = kinematics.pose_error(kinematics.frame_pose(robot, q, call.options["frame"]), call.target)
    inside = (q.abs() <= call.q_max + 1e-12).all(-1)
    ok = (position <= call.options["position_tolerance"]) & (rotation <= call.options["rotation_tolerance"]) & inside
    return ok, position, rotation


def median_time(fn, repeats: int = 20) -> float:
    """Median wall time (s) of ``repeats`` calls after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def kernel_table(robot, chain, frame: str, batches: list[int], rounds: int) -> None:
    """Per-call times of pose, Jacobian and both, sydebo against pytorch-kinematics (ratio > 1: sydebo faster)."""
    kernels = {
        "pose": (lambda q: kinematics.frame_pose(robot, q, frame), lambda q: chain.forward_kinematics(q).get_matrix()),
        "jacobian": (lambda q: kinematics.frame_jacobian(robot, q, frame), chain.jacobian),
        "pose + jacobian": (lambda q: (kinematics.frame_pose(robot, q, frame),
                                       kinematics.frame_jacobian(robot, q, frame)),
                            lambda q: chain.jacobian(q, ret_eef_pose=True)),
    }
    header = f"{'B':>6} | " + " | ".join(f"{name + ' us':>18} {'pk us':>9} {'ratio':>6}" for name in kernels)
    print(f"\nkernels, {frame}, per call, medians of {rounds} interleaved rounds\n{header}\n{'-' * len(header)}")
    generator = torch.Generator().manual_seed(0)
    for batch in batches:
        u = torch.rand(batch, robot.nq, generator=generator, dtype=robot.dtype)
        q = robot.q_lower + u * (robot.q_upper - robot.q_lower)
        rounds_of = {name: ([], []) for name in kernels}
        for _ in range(rounds):
            for name, (ours, theirs) in kernels.items():
                rounds_of[name][0].append(median_time(lambda: ours(q)))
                rounds_of[name][1].append(median_time(lambda: theirs(q)))
        cells = []
        for ours, theirs in rounds_of.values():
            a, b = statistics.median(ours), statistics.median(theirs)
            cells.append(f"{a * 1e6:>18.0f} {b * 1e6:>9.0f} {b / a:>6.2f}")
        print(f"{batch:>6} | " + " | ".join(cells))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--depth", type=int, default=3, help="search-tree levels expanded to collect the batches")
    parser.add_argument("--scenes", nargs="+", default=["clutter", "conveyor"])
    parser.add_argument("--random-batches", type=int, nargs="*", default=[16, 256], help="sizes of the random batches")
    parser.add_argument("--fk-batches", type=int, nargs="*", default=[1, 64, 1024, 8192], help="kernel batch sizes")
    parser.add_argument("--rounds", type=int, default=3, help="rounds over all batches, every solver in turn")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    robot = load_robot("iiwa7")
    calls = record_calls(robot, tuple(args.scenes), args.depth)
    calls += random_calls(robot, args.random_batches, args.scenes[0])
    (frame,) = {call.options["frame"] for call in calls}  # the query's IK frame
    chain = serial_chain(float64_chain(robot.urdf_path), frame)
    starts = [call.starts for call in calls]
    solvers = {f"sydebo {rule}": lambda k, rule=rule: solve_sydebo(robot, calls[k], rule) for rule in kinematics.STEP_RULES}
    reference = next(iter(solvers))
    for name, options in PK_CONFIGS.items():
        solvers[name] = lambda k, options=options: solve_pk(chain, calls[k], starts[k], options)

    times = {name: [[] for _ in calls] for name in solvers}
    outcomes = {name: [None] * len(calls) for name in solvers}
    for _ in range(args.rounds):
        for k in range(len(calls)):
            for name, solve in solvers.items():
                t0 = time.perf_counter()
                outcomes[name][k] = solve(k)
                times[name][k].append(time.perf_counter() - t0)

    query = [k for k, call in enumerate(calls) if call.scene in args.scenes]
    groups = {scene: [k for k in query if calls[k].scene == scene] for scene in args.scenes}
    groups["query all"] = query
    groups.update({call.scene: [k] for k, call in enumerate(calls) if k not in query})
    recorded = [len(calls[k].target) for k in query]
    print(f"pytorch-kinematics {importlib.metadata.version('pytorch-kinematics')}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} thread(s), cpu, float64, frame {frame}; {len(recorded)} query IK batches from "
          f"{args.depth} level(s) of {', '.join(args.scenes)} ({sum(recorded)} targets, "
          f"{min(recorded)}-{max(recorded)} per batch); random batches of {args.random_batches}; medians of {args.rounds} rounds\n")
    header = (f"{'batches':<10} {'solver':<28} | {'solved':>9} {'same':>5} | {'total s':>7} {'vs ref':>9} "
              f"{'ms/batch':>8} {'ms/target':>9} | {'iter mean':>9} {'max':>4} {'ms/iter':>7} | "
              f"{'|q-seed|':>8} {'pos mm':>6} {'rot mrad':>8}")
    print(header)
    print("-" * len(header))
    for group, members in groups.items():
        judged = {name: [torch.cat(t) for t in zip(*(errors(robot, calls[k], outcomes[name][k][0]) for k in members))]
                  for name in solvers}
        common = torch.stack([ok for ok, _, _ in judged.values()]).all(0)
        seed = torch.cat([calls[k].q_seed for k in members])
        reference_total = sum(statistics.median(times[reference][k]) for k in members)
        for name in solvers:
            ok, position, rotation = judged[name]
            q = torch.cat([outcomes[name][k][0] for k in members])
            per_batch = [statistics.median(times[name][k]) for k in members]
            iterations = [outcomes[name][k][1] for k in members]
            total = sum(per_batch)
            same = int((ok == judged[reference][0]).sum())
            print(f"{group:<10} {name:<28} | {f'{int(ok.sum())}/{len(ok)}':>9} {same:>5} | "
                  f"{total:>7.2f} {reference_total / total:>9.2f} {1e3 * statistics.median(per_batch):>8.1f} "
                  f"{1e3 * total / len(ok):>9.2f} | {statistics.mean(iterations):>9.1f} {max(iterations):>4} "
                  f"{1e3 * total / sum(iterations):>7.2f} | {(q - seed)[common].norm(dim=-1).mean():>8.3f} "
                  f"{1e3 * position[common].median():>6.2f} {1e3 * rotation[common].median():>8.2f}")
    kernel_table(robot, chain, frame, args.fk_batches, args.rounds)


if __name__ == "__main__":
    main()
