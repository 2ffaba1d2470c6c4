"""Query configuration (sydebo.query.config): the built-in files, and bad files rejected naming the key."""

from __future__ import annotations

import pytest
import yaml

from sydebo.query import QueryConfig, QueryConfigError, load_query_config
from sydebo.query.config import QUERY_DIR


def test_builtin_configs_load():
    clutter, conveyor = load_query_config("clutter"), load_query_config("conveyor")
    assert clutter.timing.dt == 0.01 and conveyor.timing.dt == 0.005
    assert clutter.push is None and clutter.throw is None and conveyor.table is None
    assert conveyor.throw.durations == (2.0, 0.25, 0.5)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["lift"].pop("height"), "lift.height: missing (required)"),
    (lambda d: d["lift"].update(hight=0.2), "lift.hight: unknown key ['hight']"),
    (lambda d: d["top_grasp"].update(approach=-0.1), "top_grasp.approach: expected > 0, got -0.1"),
    (lambda d: d["top_grasp"].update(durations=[2.5]), "top_grasp.durations: must list 2 durations, got [2.5]"),
    (lambda d: d["timing"].update(dt="fast"), "timing.dt: expected a finite number"),
    (lambda d: d["table"].update(slot_reach_top=[0.8, 0.4]), "table.slot_reach_top: expected [low, high] with 0 <= low < high, got [0.8, 0.4]"),
    (lambda d: d["ik"].update(n_seeds=2.5), "ik.n_seeds: expected an integer"),
    (lambda d: d["ik"].update(step_rule="newton"), "ik.step_rule: expected one of ['descent', 'projected'], got 'newton'"),
    (lambda d: d["timing"].update(velocity_margin=0.9), "timing.velocity_margin: expected >= 1, got 0.9"),
    (lambda d: d["clearance"].update(gripper_min=[0.0, 0.0]), "clearance.gripper_min/gripper_max: must be 3 values each"),
    (lambda d: d["transit"].update(rise=0.0), "transit.rise: expected > 0, got 0.0"),
])
def test_bad_config_is_rejected_with_the_key(edit, message):
    data = yaml.safe_load((QUERY_DIR / "clutter.yaml").read_text())
    edit(data)
    with pytest.raises(QueryConfigError) as error:
        QueryConfig.from_dict(data)
    assert message in str(error.value)


def test_unknown_config_name_lists_the_known_ones():
    with pytest.raises(QueryConfigError, match="clutter"):
        load_query_config("nonesuch")
