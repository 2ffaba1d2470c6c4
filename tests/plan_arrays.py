"""A plan as flat arrays, to check that two runs computed it bit for bit alike (tests/test_determinism.py,
tests/test_sweep.py).

`plan_arrays` keys: ``actions``, ``total_cost``, ``search_cost``, ``stats`` (the search and optimiser
counters, as JSON) and per segment ``i``: ``i/t``, ``i/q``, ``i/qd``, ``i/tau``, ``i/lam``, ``i/gripper``,
``i/cost``, ``i/object_poses/<box>``, ``i/residuals/<piece>/<block>`` and ``i/info`` (the pieces' records, as
JSON: statuses, costs, defects, ADMM iterations). Nothing time-dependent is in it.

    python tests/plan_arrays.py OUT.npz

plans the two-box scene (`generate_clutter_scene(2, seed=0, group_size=2)`, planner_quick.yaml, torch on
one thread, as the ``two_box_plan`` fixture) and writes its arrays to ``OUT.npz``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

QUICK_CONFIG = Path(__file__).resolve().parents[1] / "experiments" / "configs" / "planner_quick.yaml"


def plan_arrays(plan) -> dict[str, np.ndarray]:
    """Every number of ``plan`` (a `sydebo.planner.Plan`) that does not depend on the clock (module docstring)."""
    arrays = {"actions": np.array(plan.actions), "total_cost": np.array(plan.total_cost),
              "search_cost": np.array(plan.search_cost), "stats": np.array(json.dumps(plan.stats, sort_keys=True))}
    for i, segment in enumerate(plan.segments):
        for field in ("t", "q", "qd", "tau", "lam", "gripper"):
            if getattr(segment, field) is not None:
                arrays[f"{i}/{field}"] = getattr(segment, field)
        arrays[f"{i}/cost"] = np.array(segment.cost)
        arrays.update({f"{i}/object_poses/{name}": pose for name, pose in segment.object_poses.items()})
        arrays.update({f"{i}/residuals/{name}": history for name, history in segment.residuals.items()})
        arrays[f"{i}/info"] = np.array(json.dumps(segment.info, sort_keys=True, default=str))
    return arrays


def differences(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> list[str]:
    """What differs between two `plan_arrays`: keys in one only, and arrays not equal to the last bit
    (``np.array_equal``; NaN equal to NaN), each with its largest difference where numeric."""
    found = [f"{key}: only in the {side}" for side, x, y in (("first", a, b), ("second", b, a)) for key in x if key not in y]
    for key in a.keys() & b.keys():
        x, y = np.asarray(a[key]), np.asarray(b[key])
        if x.shape != y.shape:
            found.append(f"{key}: shapes {x.shape} and {y.shape}")
        elif not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            gap = f", largest difference {np.nanmax(np.abs(x - y)):.3g}" if x.dtype.kind == "f" else ""
            found.append(f"{key}: {int(np.sum(x != y))} of {x.size} entries differ{gap}")
    return sorted(found)


def main(out: str) -> None:
    from sydebo.planner import PlannerConfig, plan
    from sydebo.scenes import generate_clutter_scene

    result = plan(generate_clutter_scene(2, seed=0, group_size=2), config=PlannerConfig.load(QUICK_CONFIG))
    np.savez(out, **plan_arrays(result))


if __name__ == "__main__":
    main(sys.argv[1])
