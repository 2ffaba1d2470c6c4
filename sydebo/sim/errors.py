"""The simulator's error type (its own module, so that every part of `sydebo.sim` can raise it)."""

from ..errors import SydeboError


class SimError(SydeboError):
    """A plan the simulator cannot run (no segments, a box the scene lacks, torque limits of the wrong size)."""
