"""The paper-figure notebooks run top to bottom at their small default size and draw their figures.

`python -m sydebo figures --small` executes every notebook once per test session (`small_figures`), with
``sydebo.figures.run_notebook`` (nbclient), the kernel ``python3`` of this interpreter and ``MPLBACKEND=Agg``;
the cell it injects after the papermill ``parameters`` cell points ``figures_dir`` at a temporary folder,
so the run writes nothing into the repository, and checks that the kernel runs in this interpreter's
environment. The notebooks end with their own check of the figure's claim (the K best clutter plans
bifurcate; belt contacts meet the belt's prediction and throws land in their bin; the single search tree
does no less work than the decomposed chain, or at the smoke size both agree; residuals fall; feed-forward
tracks better than PD alone), which fails the cell, the command and so the tests.
"""

import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from sydebo.figures import NotebookError, run_notebook

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
jupyter_client = pytest.importorskip("jupyter_client")

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
# notebook -> (figure file stem, PNG size in pixels: figsize x dpi as the notebook sets them)
FIGURES = {
    "01_clutter_sorting": ("fig6_clutter_bifurcation", (1560, 660)),
    "02_conveyor_belt": ("conveyor_belt", (1540, 1100)),
    "03_scalability": ("fig7_scalability", (1440, 552)),
    "04_admm_residuals": ("fig9_admm_residuals", (1650, 600)),
    "05_tracking": ("fig8_tracking", (1650, 540)),
    "06_dynamic_environment": ("dynamic_environment", (1320, 480)),
}
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def kernel_env(tmp_path_factory):
    """Headless matplotlib and Jupyter/IPython state under /tmp; skips when the kernel cannot start."""
    home = tmp_path_factory.mktemp("jupyter")
    env = {"MPLBACKEND": "Agg", "MPLCONFIGDIR": str(home / "mpl"), "IPYTHONDIR": str(home / "ipython"),
           "JUPYTER_CONFIG_DIR": str(home / "config"), "JUPYTER_DATA_DIR": str(home / "data")}
    saved = {name: os.environ.get(name) for name in env}
    os.environ.update(env)
    manager = jupyter_client.KernelManager(kernel_name="python3")
    try:
        manager.start_kernel()
        client = manager.client()
        client.start_channels()
        client.wait_for_ready(timeout=60)
        client.stop_channels()
    except Exception as error:  # any failure to start is an environment problem, not a notebook bug
        pytest.skip(f"the python3 Jupyter kernel cannot start here ({type(error).__name__}: {error})")
    finally:
        if manager.has_kernel:
            manager.shutdown_kernel(now=True)
    yield
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


def _png_size(path: Path) -> tuple[int, int]:
    header = path.read_bytes()[:24]
    assert header[:8] == PNG_SIGNATURE, f"{path} is not a PNG"
    assert header[12:16] == b"IHDR"
    return struct.unpack(">II", header[16:24])


def test_notebooks_are_stored_without_outputs():
    for name in FIGURES:
        notebook = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
        nbformat.validate(notebook)
        code = [cell for cell in notebook.cells if cell.cell_type == "code"]
        assert all(not cell.outputs and cell.execution_count is None for cell in code), name
        tagged = [cell for cell in code if "parameters" in cell.metadata.get("tags", [])]
        assert len(tagged) == 1 and "figures_dir" in tagged[0].source, name


@pytest.fixture(scope="module")
def small_figures(kernel_env, tmp_path_factory):
    """`python -m sydebo figures --small`, run once: every notebook executed at its small size. Returns
    (the figure folder, the command's result)."""
    out = tmp_path_factory.mktemp("figures") / "figures"
    done = subprocess.run([sys.executable, "-m", "sydebo", "figures", "--small", "--out", str(out)],
                          capture_output=True, text=True, timeout=1500, env=dict(os.environ))
    return out, done


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_notebook_runs_and_draws_its_figure(name, small_figures):
    figures, done = small_figures
    assert done.returncode == 0, done.stderr[-2000:]
    stem, size = FIGURES[name]
    png, pdf = figures / f"{stem}.png", figures / f"{stem}.pdf"
    assert _png_size(png) == size
    assert png.stat().st_size > 20_000  # a drawn figure, not a blank canvas (a blank 1050x600 PNG is 4 kB)
    assert pdf.read_bytes()[:5] == b"%PDF-" and pdf.stat().st_size > 5_000


def test_figures_command_writes_png_and_pdf(small_figures):
    out, done = small_figures
    assert done.returncode == 0, done.stderr[-2000:]
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(f"{stem}.{suffix}" for stem, _ in FIGURES.values() for suffix in ("pdf", "png"))
    assert all(str(out / name) in done.stdout for name in names)


def test_notebook_without_parameters_cell_is_refused(tmp_path):
    notebook = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("x = 1")])
    path = tmp_path / "bare.ipynb"
    nbformat.write(notebook, path)
    with pytest.raises(NotebookError, match="exactly one cell tagged 'parameters'"):
        run_notebook(path, {}, tmp_path / "run")


@pytest.mark.slow
def test_tracking_notebook_reads_a_run_folder(kernel_env, two_box_run, tmp_path):
    """05_tracking with ``run_query``: a planned run's record (the session's two-box clutter plan), picked
    from the index of the run folders, tracked in its scene. Slow: the default suite runs every notebook
    once, in `small_figures`."""
    figures = tmp_path / "figures"
    parameters = {"figures_dir": str(figures), "runs_dir": str(two_box_run.parent),
                  "run_query": "scene == 'clutter_2_g2_s0' and status == 'solved'"}
    executed = run_notebook(NOTEBOOKS / "05_tracking.ipynb", parameters, tmp_path, timeout=600)
    assert _png_size(figures / "fig8_tracking.png") == FIGURES["05_tracking"][1]
    text = "".join(output.get("text", "") for cell in nbformat.read(executed, as_version=4).cells
                   for output in cell.get("outputs", []))
    assert "8 actions" in text and "ID-PD + feed-forward" in text
