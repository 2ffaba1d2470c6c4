"""Data files named by short name (``data/<folder>/<name>.yaml``) or given by path."""

from __future__ import annotations

from pathlib import Path

DATA_DIR = Path(__file__).resolve().parent.parent / "data"
ROBOTS_DIR = DATA_DIR / "robots"  # NAME.urdf and NAME_limits.yaml


def is_file(path: str | Path) -> bool:
    """Whether ``path`` names a file (False also for a name the file system cannot hold: too long)."""
    try:
        return Path(path).is_file()
    except OSError:
        return False


def is_folder(path: str | Path) -> bool:
    """Whether ``path`` names a folder (False also for a name the file system cannot hold)."""
    try:
        return Path(path).is_dir()
    except OSError:
        return False


def resolve(name_or_path: str | Path, folder: Path, what: str, error: type[Exception], suffix: str = ".yaml") -> Path:
    """``name_or_path`` as a path if it has a suffix or exists, else ``folder/<name><suffix>``.

    Raises ``error`` naming the known names when a bare name matches no file in ``folder``.
    """
    if not isinstance(name_or_path, (str, Path)):
        raise error(f"expected a {what} name or a path, got {name_or_path!r}")
    path = Path(name_or_path)
    if path.suffix or is_file(path) or is_folder(path):
        return path
    path = folder / f"{name_or_path}{suffix}"
    if not is_file(path):
        known = sorted(p.stem for p in folder.glob(f"*{suffix}"))
        raise error(f"unknown {what} {str(name_or_path)!r}: not a file, and not one of {known}")
    return path
