"""The simulator's error type (its own module, so that every part of `sydebo.sim` can raise it)."""


class SimError(ValueError):
    """A plan or configuration the simulator cannot run (no segments, unknown scene, bad option)."""
