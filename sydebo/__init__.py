"""sydebo: symbolic-decision-embedded bilevel optimisation for long-horizon manipulation."""

__version__ = "0.1.0"
