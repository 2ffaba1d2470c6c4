"""Regenerate the paper figures by executing the notebooks (``python -m sydebo figures``).

Each notebook has one papermill-style cell tagged ``parameters`` with small defaults (what the test
suite runs). ``run_notebook`` executes a notebook with nbclient after injecting a cell right after
that one, which overrides parameters; ``regenerate`` runs every figure notebook at the paper's size
and writes its PNG and PDF into ``figures_dir``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .errors import ConfigError

NOTEBOOKS_DIR = Path(__file__).resolve().parent.parent / "notebooks"

# notebook -> parameters of the paper-size run (docs/notebooks.md)
PAPER_SIZE = {
    "01_clutter_sorting": {"boxes": None, "n_solutions": 8},
    "02_conveyor_belt": {"boxes": None, "refine": True},
    "03_scalability": {"table": "experiments/results/scalability/table.parquet"},
    "04_admm_residuals": {"N": 100, "max_iterations": 600},
    "05_tracking": {"N": 100, "dt": 0.01},
    "06_dynamic_environment": {"table": "experiments/results/execute/episodes.parquet"},
}


class NotebookError(RuntimeError):
    """A notebook has no ``parameters`` cell or failed while executing."""


def run_notebook(path: str | Path, parameters: dict, workdir: str | Path, timeout: float = 1800) -> Path:
    """Execute the notebook at ``path`` with ``parameters`` overriding its ``parameters`` cell.

    The executed copy (with outputs) is written to ``workdir``, which is also the kernel's working
    directory; the stored notebook is left without outputs. The injected cell also checks that the
    kernel runs this interpreter's environment. Returns the executed copy's path.
    """
    import nbclient
    import nbformat

    path, workdir = Path(path), Path(workdir)
    notebook = nbformat.read(path, as_version=4)
    tagged = [i for i, cell in enumerate(notebook.cells) if "parameters" in cell.metadata.get("tags", [])]
    if len(tagged) != 1:
        raise NotebookError(f"{path} needs exactly one cell tagged 'parameters', found {len(tagged)}")
    # The kernel must run this interpreter's environment, not a python3 kernelspec from elsewhere.
    check = f"import sys as _sys\nassert _sys.prefix == {sys.prefix!r}, 'kernel outside the environment: ' + _sys.prefix"
    assignments = [f"{name} = {value!r}" for name, value in parameters.items()]
    injected = nbformat.v4.new_code_cell("\n".join([check, *assignments]))
    injected.metadata["tags"] = ["injected-parameters"]
    notebook.cells.insert(tagged[0] + 1, injected)
    workdir.mkdir(parents=True, exist_ok=True)
    executed = workdir / path.name
    try:
        nbclient.NotebookClient(notebook, timeout=timeout, kernel_name="python3",
                                resources={"metadata": {"path": str(workdir)}}).execute()
    except nbclient.exceptions.CellExecutionError as error:
        raise NotebookError(f"{path.name} failed: {str(error).splitlines()[-1] if str(error) else error}") from None
    finally:
        nbformat.write(notebook, executed)
    return executed


def regenerate(figures_dir: str | Path = "figures", workdir: str | Path = "/tmp/sydebo-figures",
               size: str = "paper") -> list[Path]:
    """Run every figure notebook (``size="paper"`` or ``"small"``) into ``figures_dir``; returns the files.

    A notebook that fails (e.g. ``03_scalability`` before the scalability sweep's table exists) does not stop
    the others; after all have run, `NotebookError` names every failure. A ``figures_dir`` that cannot be
    made a folder raises `sydebo.errors.ConfigError` before any notebook runs."""
    if size not in ("paper", "small"):
        raise ConfigError(key="size", expected="'paper' or 'small'", got=size)
    try:  # before the notebooks run: a bad folder is refused at once
        Path(figures_dir).mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError(f"cannot be made a folder ({error.strerror})", source=str(figures_dir)) from None
    figures_dir = Path(figures_dir).resolve()
    before = set(figures_dir.glob("*"))
    failures = []
    for name, paper in PAPER_SIZE.items():
        parameters = dict(paper if size == "paper" else {}, figures_dir=str(figures_dir))
        try:
            run_notebook(NOTEBOOKS_DIR / f"{name}.ipynb", parameters, workdir)
        except NotebookError as error:
            failures.append(str(error))
    if failures:
        raise NotebookError(f"{len(failures)} of {len(PAPER_SIZE)} notebooks failed: " + "; ".join(failures))
    return sorted(p for p in figures_dir.glob("*") if p not in before or p.stat().st_size > 0)
