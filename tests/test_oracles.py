"""The test oracles themselves: a broken Pinocchio/Crocoddyl pairing must never pass quietly."""

import numpy as np
import pytest

pinocchio = pytest.importorskip("pinocchio")
crocoddyl = pytest.importorskip("crocoddyl")


def test_crocoddyl_forward_dynamics_equal_pinocchio_aba(pin_model, random_states):
    data = pin_model.createData()
    state = crocoddyl.StateMultibody(pin_model)
    actuation = crocoddyl.ActuationModelFull(state)
    model = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, crocoddyl.CostModelSum(state))
    model_data = model.createData()
    q, qd, _, tau = (t.numpy() for t in random_states)
    worst = 0.0
    for k in range(len(q)):
        model.calc(model_data, np.concatenate([q[k], qd[k]]), tau[k])
        expected = pinocchio.aba(pin_model, data, q[k], qd[k], tau[k])
        worst = max(worst, float(np.abs(model_data.xout - expected).max()))
    assert worst <= 1e-9, f"crocoddyl and pinocchio disagree by {worst} rad/s^2: incompatible builds"


def test_oracle_versions_are_the_pinned_pair():
    assert pinocchio.__version__ == "4.0.0"
    assert crocoddyl.__version__ == "3.2.1"
