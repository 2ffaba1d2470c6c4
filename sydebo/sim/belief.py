"""What an executor believes about the boxes: their last observed poses, and the belt's velocity
estimated from its own observations of the boxes riding on it.

Observations come with their time (the time the pose was true: the observation delay is the sensor's
own, known latency). A box rides on the belt while its last observed centre is over the belt's top
within `RIDE_TOLERANCE` of the height a box resting there has. The belt's velocity is the median of the
riding boxes' least-squares slopes over the last ``window`` seconds of observations (robust to a box
held back on the belt), once the observations span at least ``min_span``; before that it is the scene's (the
planner's) belt velocity. A box is predicted to move with the belt velocity while it rides on it, and
to stay where it was last seen otherwise.
"""

from __future__ import annotations

import collections
import math
from typing import Mapping

import numpy as np
import torch

from ..scenes import Scene
from ..spatial import quaternion_to_matrix

RIDE_TOLERANCE = 0.01  # m: a box this close to its resting height over the belt rides on it
STEADY_TOLERANCE = 0.1  # of the planned belt speed: how far the slopes of a window's halves may differ


class Belief:
    """Box poses and the belt velocity as the executor believes them (module docstring)."""

    def __init__(self, scene: Scene, window: float = 1.0, min_span: float = 0.3):
        self.scene, self.window, self.min_span = scene, window, min_span
        self.prior = np.zeros(3) if scene.belt is None else np.asarray(scene.belt.velocity, dtype=float)
        self._sizes = {box.name: box.size for box in scene.boxes}
        self._tracks: dict[str, collections.deque] = {box.name: collections.deque() for box in scene.boxes}

    def update(self, t: float, poses: Mapping[str, np.ndarray]) -> None:
        """Observed poses (position, then the quaternion w, x, y, z) true at time ``t``."""
        for name, pose in poses.items():
            track = self._tracks[name]
            if track and t <= track[-1][0]:
                continue  # a delayed sensor repeats its last pose until a newer one is old enough
            track.append((float(t), np.asarray(pose, dtype=float).copy()))
            while track and track[0][0] < t - self.window:
                track.popleft()

    def seen(self, name: str) -> bool:
        return bool(self._tracks[name])

    def last(self, name: str) -> tuple[float, np.ndarray]:
        """(time, pose) of the box's last observation."""
        return self._tracks[name][-1]

    def rides(self, name: str) -> bool:
        """Whether the box's last observed centre rests on the belt."""
        belt = self.scene.belt
        if belt is None or not self._tracks[name]:
            return False
        centre = self._tracks[name][-1][1][:3]
        resting = belt.top_z + self._sizes[name][2] / 2
        return abs(centre[2] - resting) <= RIDE_TOLERANCE and belt.contains_xy(centre[:2])

    def belt_velocity(self) -> np.ndarray:
        """The belt's velocity [3] (m/s): the slope fitted to the riding boxes, else the prior."""
        velocity, span = self._fit()
        return self.prior.copy() if velocity is None or span < self.min_span else velocity

    def belt_settled(self) -> bool:
        """Whether the belt velocity is known well enough to act on: fitted over a full window, running
        (at least half the planned speed) and steady (the slopes of the window's two halves agree within
        `STEADY_TOLERANCE` of the planned speed). A belt that has not started yet, or starts within the
        window, gives a slope that predicts its boxes far too late."""
        velocity, span = self._fit()
        if velocity is None or span < 0.95 * self.window:
            return False
        planned = float(np.linalg.norm(self.prior))
        if float(np.linalg.norm(velocity)) < 0.5 * planned:
            return False
        newest = max(track[-1][0] for track in self._tracks.values() if track)
        middle = newest - span / 2
        early, _ = self._fit(until=middle)
        late, _ = self._fit(since=middle)
        return early is not None and late is not None \
            and float(np.linalg.norm(early - late)) <= STEADY_TOLERANCE * planned

    def _fit(self, since: float = -math.inf, until: float = math.inf) -> tuple[np.ndarray | None, float]:
        """(the belt velocity from the observations between ``since`` and ``until`` or None, the time
        span it is fitted over): each riding box's least-squares slope, then their median, so that a box
        held back (touched by the gripper, pressed against another) does not drag the estimate."""
        slopes, span = [], 0.0
        for name, track in self._tracks.items():
            if len(track) < 2 or not self.rides(name):
                continue
            track = [(t, pose) for t, pose in track if since <= t <= until]
            if len(track) < 2:
                continue
            times = np.array([t for t, _ in track])
            positions = np.array([pose[:3] for _, pose in track])
            centred = times - times.mean()
            slopes.append(centred @ (positions - positions.mean(0)) / float(centred @ centred))
            span = max(span, float(times[-1] - times[0]))
        if not slopes:
            return None, span
        velocity = np.median(np.array(slopes), axis=0)
        velocity[2] = 0.0
        return velocity, span

    def position(self, name: str, t: float) -> np.ndarray:
        """Where the box is believed to be at time ``t`` [3]."""
        seen, pose = self.last(name)
        if self.rides(name):
            return pose[:3] + self.belt_velocity() * (t - seen)
        return pose[:3].copy()

    def pose_matrix(self, name: str, t: float) -> np.ndarray:
        """The believed world pose [4, 4] at time ``t`` (the last observed orientation)."""
        pose = np.eye(4)
        pose[:3, :3] = quaternion_to_matrix(torch.from_numpy(self.last(name)[1][3:7])).numpy()
        pose[:3, 3] = self.position(name, t)
        return pose
