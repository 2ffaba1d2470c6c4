"""sydebo: symbolic-decision-embedded bilevel optimisation for long-horizon manipulation.

The front door (each name is imported on first use, so ``import sydebo`` is fast and loads no torch)::

    import sydebo
    scene = sydebo.load_scene("clutter")                       # data/scenes/clutter.yaml
    config = sydebo.PlannerConfig.load("experiments/configs/planner_quick.yaml")
    plan = sydebo.plan(scene, config=config)                   # a sydebo.Plan: actions, trajectories, costs
    report = sydebo.track(plan)                                # executed on MuJoCo: tracking errors
    run = sydebo.load_run("runs/demo-...")                     # a recorded run folder

The package reads as its pipeline, each layer importing only the ones before it (docs/architecture.md):
the model (`errors`, `config`, `spatial`, `robot`, `dynamics`, `kinematics`, `ballistics`, `trajectory`)
-> `scenes`, `symbolic`, `playback` -> `collision` -> `to` (trajectory optimisation, with its contact modes
in `to.contact`) -> `query` (geometric query) -> `search` (multi-stage search) -> `planner` -> `sim`
(MuJoCo), `records`, `viz` -> `sweep`, `figures`, `cli`. Settings are dataclasses loaded by
`sydebo.config`; errors derive from `sydebo.errors.SydeboError`.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# public name -> the module that defines it
_FRONT_DOOR = {
    "load_robot": "sydebo.robot",
    "load_scene": "sydebo.scenes",
    "plan": "sydebo.planner",
    "Plan": "sydebo.planner",
    "PlannerConfig": "sydebo.planner",
    "track": "sydebo.sim",
    "load_run": "sydebo.records",
}

__all__ = ["__version__", *_FRONT_DOOR]


def __getattr__(name: str) -> Any:
    if name in _FRONT_DOOR:
        value = getattr(importlib.import_module(_FRONT_DOOR[name]), name)
        globals()[name] = value  # later look-ups skip this hook
        return value
    raise AttributeError(f"module 'sydebo' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_FRONT_DOOR))
