"""Ballistic flight of a released point (a thrown box's centre) under constant gravity, no drag.

One closed form, used by the contact models (the throw's predicted landing), the planner (the
recorded flight of a thrown box) and the viewer: with z up and g the gravity magnitude,

    p(t) = p0 + v0 t - (0, 0, g t^2 / 2),

and the point comes down through the height h (on its way down) after

    t_h = (v0z + sqrt(v0z^2 + 2 g (p0z - h))) / g.

The functions take numpy arrays or torch tensors (``[..., 3]`` points and velocities, broadcasting
over the leading dimensions) and return the same kind, so they run inside the optimiser's batched,
differentiable models as well as on recorded trajectories.
"""

from __future__ import annotations

import numpy as np
import torch

# Smallest discriminant of the landing time: a point that never comes down to the height lands at its
# apex (a finite answer, and a finite derivative of the square root).
_MIN_DISCRIMINANT = 1e-12


def _sqrt_clamped(value):
    if isinstance(value, torch.Tensor):
        return torch.sqrt(value.clamp_min(_MIN_DISCRIMINANT))
    return np.sqrt(np.maximum(value, _MIN_DISCRIMINANT))


def flight_position(position, velocity, elapsed, gravity: float):
    """Where a point released at ``position`` with ``velocity`` ``[..., 3]`` is ``elapsed`` seconds later
    (``[...]``, broadcast against the points), ``[..., 3]``."""
    elapsed = elapsed[..., None]
    drop = 0.5 * gravity * elapsed**2
    out = position + velocity * elapsed
    if isinstance(out, torch.Tensor):
        return torch.cat((out[..., :2], out[..., 2:] - drop), -1)
    out = np.array(out, dtype=float, copy=True)
    out[..., 2:] -= drop
    return out


def fall_time(vertical_velocity, drop, gravity: float):
    """Time until a point launched with ``vertical_velocity`` (up positive) has come down ``drop`` below its
    start (negative: it lands above the start), on its way down; the apex time when it never does."""
    return (vertical_velocity + _sqrt_clamped(vertical_velocity * vertical_velocity + 2 * gravity * drop)) / gravity


def landing_point(position, velocity, height, gravity: float):
    """Where (x, y) ``[..., 2]`` a point released at ``position`` with ``velocity`` ``[..., 3]`` crosses the
    plane z = ``height`` (``[..., 1]``) on its way down (the apex when it never comes down to it)."""
    flight = fall_time(velocity[..., 2:3], position[..., 2:3] - height, gravity)
    return position[..., :2] + velocity[..., :2] * flight
