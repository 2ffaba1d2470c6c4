"""Sweeps (sydebo.sweep, experiments/sweep.py): the smoke sweep's table against its run folders, the same
tables and plans (to the last bit) with 1 or 2 workers and on a local Ray cluster, resume after a kill
(local processes and Ray), failing points recorded, clear config and backend errors."""

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pandas as pd
import pytest

from plan_arrays import differences, plan_arrays
from sydebo.records import IncompleteRunWarning, load_plan, load_run
from sydebo.errors import ConfigError
from sydebo.sweep import RESULT_FILE, SweepConfig, SweepError, local_ray_cluster, read_result, run_dir, run_sweep

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "experiments" / "configs"
SMOKE = CONFIGS / "scalability_smoke.yaml"
SCRIPT = ROOT / "experiments" / "sweep.py"
# Columns that differ between two runs of the same point (clocks, folders).
VOLATILE = ["run_dir", "wall_time"]


def _stable(table: pd.DataFrame) -> pd.DataFrame:
    return table.drop(columns=VOLATILE + [c for c in table if c.startswith("time_")])


def assert_same_runs(config: SweepConfig, table: pd.DataFrame, out: Path, reference: pd.DataFrame, reference_out: Path):
    """The same table (all but clocks and folders, floats to the last bit) and, point by point, the same plan
    (every array of every segment, `plan_arrays`) in two output folders of one sweep."""
    pd.testing.assert_frame_equal(_stable(table), _stable(reference), check_exact=True)
    for point in config.points():
        plans = [plan_arrays(load_plan(run_dir(config, point, folder))) for folder in (out, reference_out)]
        assert differences(*plans) == [], point.name


@pytest.fixture(scope="module")
def ray_cluster():
    """A local Ray cluster, ray.init(num_cpus=2), this process connected; its address for other drivers."""
    with local_ray_cluster(2) as address:
        yield address


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """The smoke sweep run once, uninterrupted, on 2 worker processes."""
    out = tmp_path_factory.mktemp("smoke")
    config = SweepConfig.load(SMOKE)
    rows = []
    table = run_sweep(config, workers=2, out=out, progress=rows.append)
    return config, out, table, rows


def test_smoke_table_matches_run_folders(smoke):
    config, out, table, rows = smoke
    points = config.points()
    assert [(p.objects, p.decompose) for p in points] == [(1, True), (2, True), (1, False)]
    assert len(rows) == 3 and list(table["id"]) == [p.id for p in points]
    assert table["id"].is_unique and list(table["status"]) == ["solved"] * 3
    pd.testing.assert_frame_equal(pd.read_parquet(out / "table.parquet"), table)
    assert len(pd.read_csv(out / "table.csv")) == 3
    for point, row in zip(points, table.to_dict("records")):
        folder = run_dir(config, point, out)
        assert Path(row["run_dir"]) == folder and read_result(folder)["id"] == point.id
        plan = load_plan(folder)
        assert plan.solved and row["n_actions"] == len(plan.actions) == 4 * point.objects
        assert row["total_cost"] == pytest.approx(plan.total_cost, rel=1e-12)
        assert row["nodes_expanded"] == plan.stats["nodes_expanded"] and row["to_calls"] == plan.stats["to_calls"]
        assert row["to_calls"] == plan.stats["stage1_ddp_calls"] > 0 and row["stage2_admm_calls"] == 0  # stage 1 only
        assert row["n_subtasks"] == (point.objects if point.decompose else 1)
        for phase in ("query", "stage1_ddp", "search", "total"):
            assert row[f"time_{phase}"] == pytest.approx(plan.timings[phase]) and row[f"time_{phase}"] >= 0
        assert len(pd.read_parquet(folder / "summary.parquet")) == row["n_actions"]
        assert json.loads((folder / "point.json").read_text())["decompose"] == point.decompose
    # one box: decomposition and the monolithic search find the same plan
    assert table.loc[0, "total_cost"] == pytest.approx(table.loc[2, "total_cost"])
    assert [p.id for p in SweepConfig.load(SMOKE).points()] == [p.id for p in points]  # stable ids


def test_complete_sweep_is_skipped(smoke):
    config, out, table, _ = smoke
    stamps = {p.id: (run_dir(config, p, out) / RESULT_FILE).stat().st_mtime_ns for p in config.points()}
    rows = []
    again = run_sweep(config, workers=2, out=out, progress=rows.append)
    assert rows == []
    assert stamps == {p.id: (run_dir(config, p, out) / RESULT_FILE).stat().st_mtime_ns for p in config.points()}
    pd.testing.assert_frame_equal(again, table)


def test_worker_counts_give_the_same_tables_and_plans(smoke, tmp_path):
    """One worker plans the three points in turn in one process, two in two: nothing carries over."""
    config, out, table, _ = smoke
    assert_same_runs(config, run_sweep(config, workers=1, out=tmp_path), tmp_path, table, out)


def test_ray_sweep_gives_the_local_table(smoke, ray_cluster, tmp_path):
    config, out, table, _ = smoke
    import ray

    rows = []
    ray_table = run_sweep(config, workers=2, out=tmp_path, backend="ray", progress=rows.append)
    assert len(rows) == 3 and ray.is_initialized()  # the open connection was used, and left open
    assert_same_runs(config, ray_table, tmp_path, table, out)


@pytest.mark.parametrize("backend", ["local", "ray"])
def test_resume_after_kill_gives_the_same_table(smoke, tmp_path, backend, request):
    """Kill the script (SIGKILL to its process group) after its first complete point, run it again: the
    complete points are skipped, the rest planned, the table is the uninterrupted one. Ray: the script
    drives the module's cluster (``--address``); the cluster stops the dead driver's tasks."""
    config, _, table, _ = smoke
    out = tmp_path / "resumed"
    command = [sys.executable, str(SCRIPT), str(SMOKE), "--workers", "1", "--out", str(out)]
    if backend == "ray":
        command += ["--backend", "ray", "--address", request.getfixturevalue("ray_cluster")]
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not list(out.glob(f"runs/*/{RESULT_FILE}")):
            assert process.poll() is None and time.monotonic() < deadline, "the sweep ended before a point completed"
            time.sleep(0.05)
    finally:
        os.killpg(process.pid, signal.SIGKILL)  # the script and its worker processes (its own session)
        process.wait()
    if backend == "ray":
        import ray

        deadline = time.monotonic() + 30
        while ray.available_resources().get("CPU", 0) < 2:  # the dead driver's running points are stopped
            assert time.monotonic() < deadline, "the killed sweep's Ray tasks kept running"
            time.sleep(0.05)
    done = {p.id: (run_dir(config, p, out) / RESULT_FILE).stat().st_mtime_ns
            for p in config.points() if read_result(run_dir(config, p, out))}
    assert 1 <= len(done) < 3
    finished = subprocess.run(command[:4] + ["2"] + command[5:], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stderr
    assert f"3 points ({len(done)} already complete), 3 solved" in finished.stdout
    again = {p.id: (run_dir(config, p, out) / RESULT_FILE).stat().st_mtime_ns for p in config.points() if p.id in done}
    assert again == done  # the points complete before the kill were not run again
    pd.testing.assert_frame_equal(_stable(pd.read_parquet(out / "table.parquet")), _stable(table))


def _alive(process) -> bool:
    import psutil

    try:
        return process.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _pool_workers(pid: int) -> list:
    """The live worker processes (multiprocessing spawn children) of process ``pid``."""
    import psutil

    workers = []
    for child in psutil.Process(pid).children():
        try:
            if "spawn_main" in " ".join(child.cmdline()):
                workers.append(child)
        except psutil.Error:  # ended meanwhile
            pass
    return workers


def test_interrupted_sweep_stops_its_workers_at_once(smoke, tmp_path):
    """Ctrl-C (SIGINT to the script's process group) while both workers plan: every worker is gone within
    2 s, the script exits 130 with one line, the interrupted points' run files are closed as interrupted,
    and the same command then finishes the sweep."""
    config, _, table, _ = smoke
    out = tmp_path / "interrupted"
    command = [sys.executable, str(SCRIPT), str(SMOKE), "--workers", "2", "--out", str(out)]
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while len(list(out.glob("runs/*/run.mcap"))) < 2:  # both workers have opened a point's run and plan it
            assert process.poll() is None and time.monotonic() < deadline, "the workers did not start planning"
            time.sleep(0.05)
        workers = _pool_workers(process.pid)
        assert len(workers) == 2
        os.killpg(process.pid, signal.SIGINT)
        signalled = time.monotonic()
        while any(_alive(worker) for worker in workers):
            assert time.monotonic() - signalled < 2.0, "a worker still runs 2 s after Ctrl-C"
            time.sleep(0.02)
        stdout, stderr = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert process.returncode == 130, stderr
    lines = [line for line in stderr.split("\n") if line.strip() and config.name not in line]  # not the bar
    assert lines == ["sweep: interrupted by SIGINT; the points complete so far are kept: run the same command to resume"], stderr
    records = []  # the points left without result.json (a point may have finished just before the signal)
    for folder in out.glob("runs/*"):
        if read_result(folder) is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", IncompleteRunWarning)
                records.append(load_run(folder, strict=False))
    interrupted = [record for record in records if not record.complete]
    assert interrupted and all(record.reason == "interrupted" for record in interrupted)
    assert all("interrupted by SIGTERM" in record.problems[-1] for record in interrupted)  # the sweep stopped them
    finished = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stderr
    pd.testing.assert_frame_equal(_stable(pd.read_parquet(out / "table.parquet")), _stable(table))


def test_failing_points_are_recorded_not_raised(tmp_path):
    # group_size 3 is not a conveyor layout (generate_conveyor_scene raises); node budget 1 leaves the other unsolved
    config = SweepConfig.from_dict({"name": "failing", "scenario": "generated_conveyor", "out": str(tmp_path),
                                    "planner": "planner_quick.yaml", "objects": 1,
                                    "planner_overrides": {"refine": False, "search": {"node_budget": 1}},
                                    "grids": [{"group_size": 3}, {"group_size": 1}]}, base_dir=CONFIGS)
    table = run_sweep(config, workers=2)
    raised, unsolved = table.to_dict("records")
    assert raised["status"] == "error" and not raised["solved"]
    assert raised["error"] == ("ConfigError: group_size: expected 1 or 2: a 0.4 m belt fits at most two boxes side by "
                               "side, got 3")
    assert "generate_conveyor_scene" in (Path(raised["run_dir"]) / "error.txt").read_text()
    assert unsolved["status"] == "node_budget" and not unsolved["solved"] and unsolved["n_actions"] == 0
    assert "node budget spent" in unsolved["error"] and unsolved["nodes_expanded"] == 1
    assert json.loads((Path(unsolved["run_dir"]) / "plan.json").read_text())["status"] == "node_budget"
    record = load_run(unsolved["run_dir"])  # the search recorded as it ran: no trajectories, its events
    assert record.complete and len(record["actions"]) == 0
    assert record["search_events"]["kind"].tolist() == ["search_start", "expand"]
    recorded = [read_result(directory) for directory in table["run_dir"]]
    assert [(r["status"], r["error"]) for r in recorded] == list(zip(table["status"], table["error"]))


BASE = {"name": "bad", "scenario": "generated_clutter", "out": "unused", "objects": [1]}


@pytest.mark.parametrize("change, message", [
    ({"objcts": [1]}, r"objcts: unknown key \['objcts'\]"),
    ({"scenario": "kitchen"}, r"scenario: expected one of .* or a scene file .*kitchen does not exist"),
    ({"objects": None}, r"grids\[0\].objects: expected the object counts of a generated scenario"),
    ({"objects": [1, None]}, r"objects\[1\]: expected an integer, got None"),
    ({"objects": [0, 2]}, r"grids\[0\].objects: expected values of 'objects' >= 1, got \[0, 2\]"),
    ({"seed": [0, -1]}, r"grids\[0\].seed: expected values of 'seed' in \[0, 2\*\*63\), got \[0, -1\]"),
    ({"decompose": ["yes"]}, r"decompose\[0\]: expected true or false, got 'yes'"),
    ({"grids": [{"seeds": [1]}]}, r"grids\[0\].seeds: unknown key \['seeds'\]"),
    ({"grids": []}, r"grids: expected a non-empty value"),
    ({"name": None}, r"name: missing \(required\)"),
    ({"planner": "missing.yaml"}, r"planner: expected a planner config file, got '.*missing.yaml \(does not exist\)'"),
    ({"planner_overrides": {"dtt": 0.1}}, r"planner.dtt: unknown key \['dtt'\]"),
    ({"planner_overrides": {"dt": -1}}, r"planner.dt: expected > 0, got -1"),
    ({"scenario": "clutter"}, r"grids\[0\].objects: expected no scene axes"),
])
def test_bad_configs_are_clear(change, message):
    data = {k: v for k, v in {**BASE, **change}.items() if v is not None}  # None: the key left out
    with pytest.raises(ConfigError, match=message):
        SweepConfig.from_dict(data, base_dir=CONFIGS)


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ConfigError, match="none.yaml: file not found"):
        SweepConfig.load(tmp_path / "none.yaml")
    (tmp_path / "broken.yaml").write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match="broken.yaml, line 2: not valid YAML"):
        SweepConfig.load(tmp_path / "broken.yaml")
    bad = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "broken.yaml")], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.startswith("sweep: ") and "not valid YAML" in bad.stderr


def test_fixed_scene_points_and_the_scalability_config():
    config = SweepConfig.from_dict({"name": "clutter", "scenario": "clutter", "out": "unused",
                                    "seed": [0, 1], "decompose": [True, False]})
    points = config.points()
    assert len(points) == 4 and len({p.id for p in points}) == 4 and all(p.objects is None for p in points)
    assert points[0].scene().name == "clutter" and points[0].name.startswith("clutter-dec-s0-")
    paper = SweepConfig.load(CONFIGS / "scalability.yaml")
    grid = [(p.objects, p.decompose) for p in paper.points()]
    assert grid == [(n, d) for n in range(1, 5) for d in (True, False)] + [(n, True) for n in range(5, 11)]
    # stage 1 only, with the quick discretisation (dt 0.05; docs/planner.md, the scalability numbers)
    assert paper.scenario == "generated_conveyor" and not paper.planner.refine and paper.planner.dt == 0.05


def test_backend_errors_are_clear(tmp_path, monkeypatch):
    config = SweepConfig.load(SMOKE)
    with pytest.raises(SweepError, match=r"unknown backend 'dask'; known: \['local', 'ray'\]"):
        run_sweep(config, out=tmp_path, backend="dask")
    with pytest.raises(SweepError, match="workers must be a positive integer"):
        run_sweep(config, out=tmp_path, workers=0)
    monkeypatch.setitem(sys.modules, "ray", None)  # as where ray is not installed: `import ray` fails
    with pytest.raises(SweepError, match=r"backend 'ray' needs ray, which is not installed \(pip install -r "
                                         r"requirements-cluster.txt\)"):
        run_sweep(config, out=tmp_path, backend="ray")
    assert not list(tmp_path.glob("runs/*"))  # nothing was started
