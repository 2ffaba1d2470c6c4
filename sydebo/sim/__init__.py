"""Execution on an independent physics simulator (MuJoCo): the plant and plan tracking.

* `plant`: the MuJoCo model of the robot and the scene (`build_model`, `SimModel`, `SimConfig`), the
  controller's own model (`ControllerModel`) and MuJoCo helpers (`free_acceleration`).
* `tracking`: a plan executed at 1 kHz with inverse-dynamics PD (with and without the plan's
  feed-forward), its joint and fingertip errors per segment (`track`, `TrackingReport`, `track_run`).

The MuJoCo layer does not load the optimiser: nothing here imports `sydebo.to`. See docs/sim.md.
"""

from .plant import (BELT_MASS, FINGERTIPS, HAND, ControllerModel, SimConfig, SimError, SimModel, build_model,
                    free_acceleration)
from .tracking import Reference, TrackingReport, reference, track, track_run

__all__ = ["BELT_MASS", "ControllerModel", "FINGERTIPS", "HAND", "Reference", "SimConfig", "SimError", "SimModel",
           "TrackingReport", "build_model", "free_acceleration", "reference", "track", "track_run"]
