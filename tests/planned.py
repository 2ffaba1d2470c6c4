"""Plans the tests share: made with planner_quick.yaml, as the suite's fixtures need them."""

from pathlib import Path

import torch

QUICK_CONFIG = Path(__file__).resolve().parents[1] / "experiments" / "configs" / "planner_quick.yaml"


def quick_plan(scene, robot):
    """``scene`` planned with planner_quick.yaml on one torch thread (the planner's tensors are small),
    asserted solved."""
    from sydebo.planner import PlannerConfig, plan

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        result = plan(scene, config=PlannerConfig.load(QUICK_CONFIG), robot=robot)
    finally:
        torch.set_num_threads(threads)
    assert result.solved, result.explain()
    return result
