"""Determinism: the two-box plan (actions, costs, every array of every segment, the contact wrenches λ
included) is the same to the last bit in fresh processes under other PYTHONHASHSEEDs as in this one, and
the least squares behind λ does not depend on where its input lies in memory. Across sweep worker counts
and backends: tests/test_sweep.py."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from plan_arrays import differences, plan_arrays
from sydebo.kinematics import frame_jacobian
from sydebo.spatial import least_squares

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = Path(__file__).resolve().parent / "plan_arrays.py"
HASH_SEEDS = ("0", "12345")


def test_two_box_plan_is_bit_identical_across_hash_seeds(two_box_plan, tmp_path):
    """The fixture's plan (this process, whatever its hash seed) against two fresh processes planning the
    same scene under PYTHONHASHSEED 0 and 12345, run side by side (about 25 s each on 2 cores)."""
    reference = plan_arrays(two_box_plan)
    assert any(np.abs(v).max() > 1.0 for k, v in reference.items() if k.endswith("/lam"))  # refined: carrying wrenches
    runs = {seed: subprocess.Popen([sys.executable, str(SCRIPT), str(tmp_path / f"{seed}.npz")], cwd=ROOT,
                                   env={**os.environ, "PYTHONHASHSEED": seed}, stderr=subprocess.PIPE, text=True)
            for seed in HASH_SEEDS}
    for seed, process in runs.items():
        _, stderr = process.communicate(timeout=300)
        assert process.returncode == 0, stderr
    for seed in HASH_SEEDS:
        with np.load(tmp_path / f"{seed}.npz") as loaded:
            assert differences(reference, dict(loaded)) == [], f"PYTHONHASHSEED={seed}"


def _placed(tensor: torch.Tensor, offset: int) -> torch.Tensor:
    """A copy of ``tensor`` starting ``offset`` elements into a fresh buffer."""
    buffer = torch.empty(offset + tensor.numel(), dtype=tensor.dtype)[offset:].view_as(tensor)
    return buffer.copy_(tensor)


def test_wrench_least_squares_does_not_depend_on_memory_placement(robot):
    """The carrying wrench λ = (Jᵀ)⁺ Δτ (sydebo.planner.assembly.wrenches) from the TCP Jacobians of 40
    random poses, with copies of the same inputs at 16 offsets: the same bits every time, and λ to 1e-10.
    (torch.linalg.lstsq gives 1e-15-1e-13 differences here on the CPU.) The wide case, the minimum-norm
    solution of J x = v, likewise, and against lstsq's."""
    generator = torch.Generator().manual_seed(5)
    q = (2 * torch.rand(40, 7, generator=generator, dtype=torch.float64) - 1) * robot.planning_limits.q_max * 0.9
    jacobian = frame_jacobian(robot, q, robot.tcp_frame)
    wrench = 10.0 * torch.randn(40, 6, 1, generator=generator, dtype=torch.float64)
    torque = jacobian.mT @ wrench
    velocity = torch.randn(40, 6, 1, generator=generator, dtype=torch.float64)
    tall, wide = least_squares(jacobian.mT, torque), least_squares(jacobian, velocity)
    for offset in range(16):
        assert torch.equal(least_squares(_placed(jacobian, offset).mT, _placed(torque, 15 - offset)), tall)
        assert torch.equal(least_squares(_placed(jacobian, offset), _placed(velocity, offset)), wide)
    assert (tall - wrench).abs().max().item() <= 1e-10
    assert (jacobian @ wide - velocity).abs().max().item() <= 1e-12
    assert (wide - torch.linalg.lstsq(jacobian, velocity).solution).abs().max().item() <= 1e-9
