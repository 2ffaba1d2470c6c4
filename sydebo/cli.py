"""Command line: ``python -m sydebo demo``.

The demo runs the main job on the embedded default scene. Until the planner lands it is a batched
closed-loop rollout of the IIWA7 (computed-torque control to random joint goals, RK4 with the torch
dynamics), written to a run folder.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from . import __version__
from .dynamics import rk4_step, rnea
from .kinematics import frame_pose
from .robot import load_robot

DEFAULT_RUNS = Path("runs")


def _run_folder(out: str | None, prefix: str) -> Path:
    if out is not None:
        folder = Path(out)
    else:
        folder = DEFAULT_RUNS / f"{prefix}-{dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def demo_rollout(batch: int, horizon: float, step: float, seed: int) -> dict[str, np.ndarray]:
    """Computed-torque control of a batch of IIWA7s from rest at q = 0 to random joint goals."""
    robot = load_robot()
    generator = torch.Generator().manual_seed(seed)
    limits = robot.planning_limits
    goals = (2 * torch.rand(batch, robot.nq, generator=generator, dtype=robot.dtype) - 1) * 0.8 * limits.q_max
    x = torch.zeros(batch, robot.nx, dtype=robot.dtype)
    kp, kd = 25.0, 10.0  # critically damped joint-space error dynamics (natural frequency 5 rad/s)
    steps = int(round(horizon / step))
    states, torques = [x], []
    for _ in range(steps):
        q, qd = x[:, : robot.nq], x[:, robot.nq :]
        tau = rnea(robot, q, qd, kp * (goals - q) - kd * qd)
        tau = torch.clamp(tau, -limits.tau_max, limits.tau_max)
        x = rk4_step(robot, x, tau, step)
        states.append(x)
        torques.append(tau)
    states = torch.stack(states, 1)
    tcp = frame_pose(robot, states[..., : robot.nq], "wsg_tcp")[..., :3, 3]
    return {
        "t": np.arange(steps + 1) * step,
        "q_goal": goals.numpy(),
        "x": states.numpy(),
        "tau": torch.stack(torques, 1).numpy(),
        "tcp_position": tcp.numpy(),
    }


def cmd_demo(args: argparse.Namespace) -> int:
    folder = _run_folder(args.out, "demo")
    start = time.perf_counter()
    result = demo_rollout(args.batch, args.horizon, args.dt, args.seed)
    elapsed = time.perf_counter() - start
    np.savez_compressed(folder / "rollout.npz", **result)
    final_error = np.abs(result["x"][:, -1, :7] - result["q_goal"]).max(axis=1)
    lines = ["rollout,final_joint_error_rad,peak_torque_nm,tcp_travel_m"]
    for b in range(args.batch):
        travel = np.linalg.norm(np.diff(result["tcp_position"][b], axis=0), axis=1).sum()
        lines.append(f"{b},{final_error[b]:.6g},{np.abs(result['tau'][b]).max():.6g},{travel:.6g}")
    (folder / "summary.csv").write_text("\n".join(lines) + "\n")
    meta = {
        "command": "demo",
        "sydebo": __version__,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "config": {"batch": args.batch, "horizon_s": args.horizon, "dt_s": args.dt, "seed": args.seed},
        "wall_time_s": elapsed,
        "max_final_joint_error_rad": float(final_error.max()),
    }
    (folder / "run.json").write_text(json.dumps(meta, indent=2) + "\n")
    print(f"demo: {args.batch} IIWA7 rollouts of {args.horizon:g} s (RK4, dt {args.dt:g} s) in {elapsed:.2f} s; "
          f"worst final joint error {final_error.max():.2e} rad")
    print(f"output written to {folder.resolve()}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sydebo", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the main job on the embedded default scene")
    demo.add_argument("--out", help="run folder (default: runs/demo-TIMESTAMP)")
    demo.add_argument("--batch", type=int, default=64, help="number of rollouts simulated together")
    demo.add_argument("--horizon", type=float, default=3.0, help="seconds simulated")
    demo.add_argument("--dt", type=float, default=0.01, help="RK4 step in seconds")
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(handler=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "batch", 1) < 1 or getattr(args, "horizon", 1.0) <= 0 or getattr(args, "dt", 1.0) <= 0:
        parser.error("--batch must be >= 1 and --horizon, --dt positive")
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
