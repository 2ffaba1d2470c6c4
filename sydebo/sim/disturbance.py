"""Disturbances: how the simulated world differs from the scene the planner was given.

A `Disturbance` is the true world against the planner's model of it. The plant (`sydebo.sim.plant`)
applies the physical fields; the observation fields are for an executor that watches the boxes
(`BoxObserver`):

==========================  ===========  ==============================================================
field                       default      meaning
==========================  ===========  ==============================================================
``belt_speed_scale``        1.0          the belt runs at this multiple of the scene's velocity (>= 0)
``belt_delay``              0.0          s: the belt stands still until this time, then runs (>= 0)
``box_offsets``             {}           box name -> (dx, dy, dyaw) in m, m, rad: where the box really
                                         starts against its scene pose (clipped, see `plant`)
``box_mass_scale``          1.0          every box's mass (and inertia) times this (> 0); the
                                         controller still assumes the catalogue masses
``joint_damping``           "zero"       the plant's joint damping: ``"zero"`` or ``"urdf"`` (0.5 N m s/rad);
                                         the controller compensates only what `SimConfig.joint_damping` says
``observation_noise``       0.0          m: standard deviation of the noise on observed box positions
``observation_delay``       0.0          s: observed box poses are this old
==========================  ===========  ==============================================================

`Disturbance.from_dict` and `Disturbance.load` read it from a mapping or a YAML file with the package's
settings loader (`sydebo.config`: unknown keys and out-of-range values are a `ConfigError` naming the
file, line, key and what was expected); `Disturbance.sample` draws one of a given magnitude;
`Disturbance.check_scene` refuses box names the scene lacks. `SampleRanges` holds the ranges drawn from.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from pathlib import Path
from typing import Any, Literal, Mapping

import numpy as np

from ..config import build, load, setting, to_mapping, validate
from ..errors import ConfigError
from .errors import SimError

@dataclasses.dataclass(frozen=True)
class SampleRanges:
    """The ranges `Disturbance.sample` draws from at magnitude 1 (each scaled linearly by the magnitude):
    ``belt_speed_spread``: belt speed scale uniform in 1 +- this; ``belt_delay`` (s): uniform in [0, this];
    ``box_shift`` (m): every box shifted by a distance uniform in [0, this] in a uniform direction;
    ``box_yaw`` (rad): and turned by a yaw uniform in +- this. YAML-loadable (`sydebo.config.load`)."""

    belt_speed_spread: float = setting("non_negative", default=0.2)
    belt_delay: float = setting("non_negative", default=0.5)
    box_shift: float = setting("non_negative", default=0.02)
    box_yaw: float = setting("non_negative", default=math.radians(5.0))

    def __post_init__(self):
        validate(self)


@dataclasses.dataclass(frozen=True)
class Disturbance:
    """The true world against the planner's scene (see the module docstring for every field). Loaded like
    every settings class (`sydebo.config.load`, or `from_dict` / `load` here): unknown keys and values out
    of range are refused with the file, line, key and what was expected."""

    belt_speed_scale: float = setting("non_negative", default=1.0)
    belt_delay: float = setting("non_negative", default=0.0)
    box_offsets: Mapping[str, tuple[float, float, float]] = dataclasses.field(default_factory=dict)
    box_mass_scale: float = setting("positive", default=1.0)
    joint_damping: Literal["zero", "urdf"] = "zero"
    observation_noise: float = setting("non_negative", default=0.0)
    observation_delay: float = setting("non_negative", default=0.0)

    def __post_init__(self):
        validate(self)

    # -- reading and writing -------------------------------------------------------------------
    @classmethod
    def from_dict(cls, mapping: Mapping[str, Any] | None, source: str | None = None) -> "Disturbance":
        """A disturbance from a mapping of field names to values (None or empty: none)."""
        return build(cls, mapping, source)

    @classmethod
    def load(cls, path: str | Path) -> "Disturbance":
        """A disturbance from a YAML file of its fields (an empty file: none)."""
        return load(cls, Path(path))

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain YAML/JSON values (`from_dict` reads it back equal)."""
        return to_mapping(self)

    # -- against a scene -----------------------------------------------------------------------
    def check_scene(self, scene) -> None:
        """Refuse offsets of boxes the scene (a `sydebo.scenes.Scene`) lacks."""
        names = [box.name for box in scene.boxes]
        unknown = sorted(set(self.box_offsets) - set(names))
        if unknown:
            raise ConfigError(f"names {', '.join(unknown)}, which scene {scene.name!r} lacks (its boxes: "
                              f"{', '.join(names)})", key="box_offsets")

    @classmethod
    def sample(cls, magnitude: float, rng: np.random.Generator, scene,
               ranges: SampleRanges = SampleRanges()) -> "Disturbance":
        """One disturbance drawn with ``rng``. At ``magnitude`` 1 with the default ``ranges``: belt speed
        scale uniform in 1 +- 0.2 and belt delay uniform in [0, 0.5] s (only for a scene with a belt), and
        every box shifted in a direction uniform on the circle by a distance uniform in [0, 2 cm], and
        turned by a yaw uniform in +- 5 degrees; every range scales linearly with ``magnitude`` (0: no
        disturbance). Masses, damping and observations are left nominal (set them with
        `dataclasses.replace`)."""
        if isinstance(magnitude, bool) or not isinstance(magnitude, (int, float)) or not magnitude >= 0:
            raise ConfigError(key="magnitude", expected="a disturbance magnitude >= 0", got=magnitude)
        fields: dict[str, Any] = {}
        if scene.belt is not None:
            spread = ranges.belt_speed_spread * magnitude
            fields["belt_speed_scale"] = max(0.0, 1.0 + float(rng.uniform(-spread, spread)))
            fields["belt_delay"] = float(rng.uniform(0.0, ranges.belt_delay * magnitude))
        offsets = {}
        for box in scene.boxes:
            direction = float(rng.uniform(0.0, 2 * math.pi))
            distance = float(rng.uniform(0.0, ranges.box_shift * magnitude))
            yaw = float(rng.uniform(-ranges.box_yaw * magnitude, ranges.box_yaw * magnitude))
            offsets[box.name] = (distance * math.cos(direction), distance * math.sin(direction), yaw)
        return cls(box_offsets=offsets, **fields)


class BoxObserver:
    """What an executor sees of the boxes under a disturbance's ``observation_noise`` and
    ``observation_delay``: `observe` records the true poses at each time and returns the ones of
    ``observation_delay`` earlier (the oldest recorded while the history is shorter than that), their
    positions with Gaussian noise of standard deviation ``observation_noise`` (m) drawn from ``rng``;
    orientations are returned as recorded."""

    def __init__(self, disturbance: Disturbance, rng: np.random.Generator):
        self.noise = disturbance.observation_noise
        self.delay = disturbance.observation_delay
        self.rng = rng
        self._history: collections.deque[tuple[float, dict[str, np.ndarray]]] = collections.deque()

    def observe(self, t: float, true_poses: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``true_poses``: box name -> world pose (xyz, then the quaternion w, x, y, z) at time ``t``
        (s, not earlier than the previous call's). Returns the observed poses, same layout."""
        if self._history and t < self._history[-1][0]:
            raise SimError(f"observations must come in time order: {t} s after {self._history[-1][0]} s")
        self._history.append((float(t), {name: np.array(pose, dtype=float) for name, pose in true_poses.items()}))
        seen = t - self.delay
        while len(self._history) > 1 and self._history[1][0] <= seen + 1e-12:
            self._history.popleft()  # the newest pose old enough to be seen stays first
        observed = {name: pose.copy() for name, pose in self._history[0][1].items()}
        if self.noise > 0:
            for pose in observed.values():
                pose[:3] += self.rng.normal(0.0, self.noise, 3)
        return observed
