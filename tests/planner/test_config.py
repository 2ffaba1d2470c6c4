"""Planner settings (YAML mapping round trip, clear errors) and the optimiser mode per interaction and stage."""

import dataclasses

import pytest

from sydebo.errors import ConfigError
from sydebo.planner import PlannerConfig, plan, resolve_to_modes
from sydebo.to import ADMMOptions, DDPOptions


def test_config_from_yaml_mapping():
    config = PlannerConfig.from_dict({"dt": 0.05, "refine": False, "search": {"node_budget": 10},
                                      "ddp": {"max_iterations": 5}, "admm": {"eps_abs": 1e-5, "ddp": {"max_iterations": 2}}})
    assert config.search.node_budget == 10 and config.ddp.max_iterations == 5
    assert config.admm.eps_abs == 1e-5 and config.admm.ddp.max_iterations == 2
    assert PlannerConfig.from_dict(config.to_dict()) == config
    # a section given in part keeps the rest of the field's own default: the planner's ADMM cap (not
    # ADMMOptions' 200) and ADMM's one-step inner DDP and its tolerances (not DDPOptions' defaults)
    assert config.admm.max_iterations == PlannerConfig().admm.max_iterations == 1000
    assert config.admm.ddp.tol_fun == ADMMOptions().ddp.tol_fun != DDPOptions().tol_fun
    with pytest.raises(ConfigError, match=r"dtt: unknown key \['dtt'\]"):
        PlannerConfig.from_dict({"dtt": 0.05})
    with pytest.raises(ConfigError, match=r"ddp.iterations: unknown key"):
        PlannerConfig.from_dict({"ddp": {"iterations": 3}})
    with pytest.raises(ConfigError, match=r"dt: expected > 0, got -1.0"):
        PlannerConfig(dt=-1.0)
    with pytest.raises(ConfigError, match=r"admm.max_iterations: expected >= 1, got 0"):
        PlannerConfig.from_dict({"admm": {"max_iterations": 0}})


def test_plan_metadata_statistics_and_modes(refined, robot):
    modes = {f"stage{k}": resolve_to_modes(robot, k) for k in (1, 2)}
    assert all(m["free"] == "free" for m in modes.values())
    assert refined.metadata["to_modes"] == modes
    # stage 1 is arm-only DDP; stage 2 builds the push mode and optimises held boxes merged into the arm
    assert modes["stage2"]["push"] == "push" and modes["stage1"]["push"] == "free"
    assert refined.metadata["stand_in_modes"] == {k: sorted(q for q, t in m.items() if q != t) for k, m in modes.items()}
    hold_pieces = [p for s in refined.segments for p in s.info["pieces"] if p["mode"] == "hold"]
    assert hold_pieces and all(p["to_mode"] == modes["stage2"]["hold"] for p in hold_pieces)
    assert [s.held_object for s in refined.segments][2] == "box_1"
    stats = refined.stats
    assert stats["nodes_expanded"] >= len(refined.actions)
    assert stats["stage1_problems"] >= stats["stage1_ddp_calls"] >= stats["nodes_expanded"]
    assert stats["stage2_admm_calls"] == sum(len(s.info["pieces"]) for s in refined.segments)
    assert stats["to_calls"] == stats["stage1_ddp_calls"] + stats["stage2_admm_calls"]
    for phase in ("query", "stage1_ddp", "stage2_admm", "total"):
        assert refined.timings[phase] > 0
    assert refined.timings["total"] >= refined.timings["stage1_ddp"] + refined.timings["stage2_admm"]
    assert [e["kind"] for e in refined.search_events].count("expand") == stats["nodes_expanded"]
    assert refined.subtasks[0]["goals"] == ["(on box_0 table_1)"] and refined.subtasks[0]["actions"] == refined.actions
    assert "total cost" in refined.action_table() and refined.actions[3] in refined.action_table()


def test_edges_ranked_on_an_unconverged_stage_1_are_counted(two_box_scene, robot):
    """With stage-1 DDP stopped after one iteration its edges are still ranked (their J an estimate):
    the plan says how many, at least as many as its own actions whose stage-1 pieces ended at the cap."""
    from planned import QUICK_CONFIG

    config = PlannerConfig.load(QUICK_CONFIG)
    config = dataclasses.replace(config, ddp=dataclasses.replace(config.ddp, max_iterations=1), refine=False)
    result = plan(two_box_scene, config=config, robot=robot)
    assert result.solved, result.explain()
    capped = [s for s in result.segments if any(p["status"] == "max_iterations" for p in s.info["pieces"])]
    pieces = sum(p["status"] == "max_iterations" for s in capped for p in s.info["pieces"])
    stats = result.stats
    assert capped and stats["stage1_unconverged_edges"] >= len(capped)
    assert stats["stage1_unconverged_segments"] >= max(pieces, stats["stage1_unconverged_edges"])
    assert stats["stage1_unconverged_segments"] <= stats["stage1_problems"]
