"""Execution on an independent physics simulator (MuJoCo): the plant, stepwise simulation, plan
tracking, disturbances and the outcome of an execution.

* `plant`: the MuJoCo model of the robot and the scene in a disturbed world (`build_model`, `SimModel`,
  `SimConfig`), the controller's own model (`ControllerModel`) and MuJoCo helpers (`free_acceleration`).
* `disturbance`: how the true world differs from the planner's scene (`Disturbance`) and what an
  executor observes of it (`BoxObserver`); the ranges seeded episodes draw from (`SampleRanges`).
* `simulation`: the plant driven step by step -- command, step, observe (`Simulation`, `SimState`).
* `tracking`: a plan executed at 1 kHz with inverse-dynamics PD (with and without the plan's
  feed-forward), its joint and fingertip errors per segment and its outcome (`track`, `TrackingReport`,
  `track_run`).
* `outcome`: the task's goals, the boxes and the robot's contacts judged on the simulated world
  (`Outcome`, `evaluate_outcome`).
* `belief`, `replan`, `executor`: reactive execution -- observe the boxes, believe where they are and
  how fast the belt runs, and replan the remainder when the next grasp or push would miss
  (`execute`, `ExecutionConfig`, `ExecutionReport`), in seeded episodes (`episode_disturbance`,
  `episode_row`); `deform` bends a grasp to meet a box that is not where the plan expects it;
  `situation` follows the symbolic state along the plan and searches the task again from what is seen
  when a box leaves its surface (`SymbolicSituation`).

The MuJoCo layer does not load the optimiser, the planner or the search: `execute` (which replans with
them) is imported on first use. See docs/sim.md.
"""

import importlib

from .disturbance import BoxObserver, Disturbance, SampleRanges
from .errors import SimError
from .outcome import Outcome, check_goals, evaluate_outcome, goal_holds, observed_place
from .plant import (BELT_MASS, FINGERTIPS, HAND, ControllerModel, SimConfig, SimModel, build_model,
                    free_acceleration)
from .simulation import Contact, GraspAttempt, SimState, Simulation, StepResult
from .tracking import Reference, TrackingReport, reference, track, track_run

_REACTIVE = {"execute": "executor", "ExecutionConfig": "executor", "ExecutionReport": "executor",
             "episode_disturbance": "executor", "episode_row": "executor", "Replanner": "replan",
             "SymbolicSituation": "situation", "PlaceChange": "situation", "Resequenced": "situation"}


def __getattr__(name: str):
    if name in _REACTIVE:
        return getattr(importlib.import_module(f"{__name__}.{_REACTIVE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["BELT_MASS", "BoxObserver", "Contact", "ControllerModel", "Disturbance", "ExecutionConfig", "ExecutionReport",
           "FINGERTIPS", "GraspAttempt", "HAND", "Outcome", "PlaceChange", "Reference", "Replanner", "Resequenced",
           "SampleRanges", "SimConfig",
           "SimError", "SimModel", "SimState", "Simulation", "StepResult", "SymbolicSituation", "TrackingReport", "build_model",
           "check_goals", "episode_disturbance", "episode_row", "evaluate_outcome", "execute", "free_acceleration",
           "goal_holds", "observed_place", "reference", "track", "track_run"]
