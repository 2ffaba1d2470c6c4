"""`python -m sydebo ...` -- see sydebo.cli."""

from .cli import main

raise SystemExit(main())
