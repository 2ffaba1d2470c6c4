"""Plans the tests share: made with planner_quick.yaml, as the suite's fixtures need them."""

from pathlib import Path

QUICK_CONFIG = Path(__file__).resolve().parents[1] / "experiments" / "configs" / "planner_quick.yaml"


def quick_plan(scene, robot):
    """``scene`` planned with planner_quick.yaml (on the library's one torch thread), asserted solved."""
    from sydebo.planner import PlannerConfig, plan

    result = plan(scene, config=PlannerConfig.load(QUICK_CONFIG), robot=robot)
    assert result.solved, result.explain()
    return result
