"""Checks shared by the planner tests (tests/test_planner.py, tests/test_planner_push.py)."""

import numpy as np

# Tolerance (N m) of `push_torque_residuals`' identity: the midpoint quadrature error at dt 0.05, measured
# 0.03-0.04 N m on the conveyor strokes and 0.12 N m on free transits (larger accelerations); the box's share
# J_pᵀ f is 0.6-2.8 N m.
PUSH_TORQUE_TOLERANCE = 0.1


def push_torque_residuals(segment, intervals, base: np.ndarray, pin_model, pin_data) -> tuple[np.ndarray, np.ndarray]:
    """Per interval k of ``intervals`` of a pushing segment: max |RNEA_arm(q, q̇, q̈) + J_pᵀ f − τ| and the same
    without the contact force (Pinocchio's RNEA and TCP Jacobian in the base frame; ``base``: the base pose in
    the world). Evaluated at the interval's midpoint (q, q̇ the knots' mean, q̈ = Δq̇ / dt) with f the
    interval's recorded force (world axes), so the identity holds up to that quadrature's error."""
    import pinocchio

    rotation = base[:3, :3]
    tcp = pin_model.getFrameId("wsg_tcp")
    with_force, without = [], []
    for k in intervals:
        q = 0.5 * (segment.q[k] + segment.q[k + 1])
        qd = 0.5 * (segment.qd[k] + segment.qd[k + 1])
        qdd = (segment.qd[k + 1] - segment.qd[k]) / segment.dt[k]
        inverse_dynamics = pinocchio.rnea(pin_model, pin_data, q, qd, qdd)
        pinocchio.computeJointJacobians(pin_model, pin_data, q)
        pinocchio.updateFramePlacements(pin_model, pin_data)
        jacobian = pinocchio.getFrameJacobian(pin_model, pin_data, tcp, pinocchio.LOCAL_WORLD_ALIGNED)[:3]
        pushing = jacobian.T @ (rotation.T @ segment.lam[k, :3])
        with_force.append(np.abs(inverse_dynamics + pushing - segment.tau[k]).max())
        without.append(np.abs(inverse_dynamics - segment.tau[k]).max())
    return np.array(with_force), np.array(without)
