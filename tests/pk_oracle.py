"""pytorch-kinematics as an independent kinematics oracle (tests and benchmarks): float64 chains, IK replay.

pytorch-kinematics 0.10.0 parses the project's URDF as it is, but its converter
(``pytorch_kinematics.urdf._convert_transform``) builds every joint origin from a float32 rpy tensor
into a float32 ``Transform3d``, and ``Chain.to(dtype=torch.float64)`` only casts those rounded
offsets: FK of the IIWA7 then differs from a float64 model by up to 2.7e-7 (Jacobian entries
2.0e-7). :func:`float64_chain` rebuilds each joint's origin and axis from the same parsed URDF with
pytorch-kinematics' own conversions (``quaternion_from_euler``, ``Transform3d``) in float64.
:func:`pk_inverse_kinematics` runs its IK from the starts sydebo's IK would use (:func:`ik_starts`).
"""

from __future__ import annotations

from pathlib import Path

import pytorch_kinematics as pk
import torch
from pytorch_kinematics.urdf_parser_py.urdf import URDF

DTYPE = torch.float64


def float64_chain(urdf_path: str | Path) -> pk.Chain:
    """The whole kinematic tree, every offset computed in float64."""
    text = Path(urdf_path).read_text()
    tree = pk.build_chain_from_urdf(text).to(dtype=DTYPE)
    urdf = URDF.from_xml_string(text)
    for joint in urdf.joints:
        frame = tree.find_frame(joint.child).joint
        if joint.origin is not None:
            rpy = torch.tensor(joint.origin.rpy, dtype=DTYPE)
            frame.offset = pk.Transform3d(rot=pk.quaternion_from_euler(rpy, "sxyz"), pos=joint.origin.xyz, dtype=DTYPE)
        if joint.axis is not None:
            axis = torch.tensor(joint.axis, dtype=DTYPE)
            frame.axis = axis / axis.norm()
    # Chain precomputes its stacked offsets at construction: rebuild it from the corrected frames.
    return pk.Chain(tree.find_frame(urdf.get_root()), dtype=DTYPE)


def serial_chain(tree: pk.Chain, end: str) -> pk.SerialChain:
    """The serial chain from the tree's root to link ``end`` (its joints only), float64."""
    return pk.SerialChain(tree, end, dtype=DTYPE)


def ik_starts(q_seed: torch.Tensor, q_max: torch.Tensor, n_seeds: int, seed: int) -> torch.Tensor:
    """The starts of ``sydebo.kinematics.inverse_kinematics`` for seeds [B, n] in the box |q| <= q_max,
    as [B, n_seeds, n]: the seed clamped into the box, then uniform draws from its generator."""
    batch, n = q_seed.shape
    generator = torch.Generator(device="cpu").manual_seed(seed)
    random = torch.rand(n_seeds, batch, n, generator=generator, dtype=q_seed.dtype).to(q_seed.device)
    starts = -q_max + random * (2 * q_max)
    starts[0] = torch.clamp(q_seed, -q_max, q_max)
    return starts.transpose(0, 1).contiguous()


def pk_inverse_kinematics(chain: pk.SerialChain, target: torch.Tensor, q_seed: torch.Tensor, starts: torch.Tensor,
                          q_max: torch.Tensor, position_tolerance: float, rotation_tolerance: float,
                          max_iterations: int, **options) -> tuple[torch.Tensor, int]:
    """pytorch-kinematics' ``PseudoInverseIK`` for targets [B, 4, 4] from ``starts`` [B, S, n] in the box
    |q| <= q_max (set as the chain's limits); ``options`` go to the solver. Returns (q [B, n], iterations):
    of the starts that converged the one closest to the seed (sydebo's rule), else the smallest error."""
    chain.low, chain.high = -q_max, q_max
    ik = pk.PseudoInverseIK(chain, pos_tolerance=position_tolerance, rot_tolerance=rotation_tolerance,
                            retry_configs=starts[0], max_iterations=max_iterations, **options)
    ik.initial_config = starts  # per-target starts; the constructor takes one set for all targets
    solution = ik.solve(pk.Transform3d(matrix=target))
    distance = (solution.solutions - q_seed[:, None]).norm(dim=-1)
    score = torch.where(solution.converged, distance, 1e6 + solution.err_pos * 1e3 + solution.err_rot)
    best = score.argmin(1)
    return solution.solutions[torch.arange(len(best)), best], solution.iterations
