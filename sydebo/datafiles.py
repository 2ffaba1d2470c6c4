"""Data files named by short name (``data/<folder>/<name>.yaml``) or given by path."""

from __future__ import annotations

from pathlib import Path

DATA_DIR = Path(__file__).resolve().parent.parent / "data"
ROBOTS_DIR = DATA_DIR / "robots"  # NAME.urdf and NAME_limits.yaml


def resolve(name_or_path: str | Path, folder: Path, what: str, error: type[Exception], suffix: str = ".yaml") -> Path:
    """``name_or_path`` as a path if it has a suffix or exists, else ``folder/<name><suffix>``.

    Raises ``error`` naming the known names when a bare name matches no file in ``folder``.
    """
    path = Path(name_or_path)
    if path.suffix or path.exists():
        return path
    path = folder / f"{name_or_path}{suffix}"
    if not path.exists():
        known = sorted(p.stem for p in folder.glob(f"*{suffix}"))
        raise error(f"unknown {what} {str(name_or_path)!r}: not a file, and not one of {known}")
    return path
