"""Command line: ``python -m sydebo demo``, ``plan``, ``track``, ``runs`` and ``figures``.

The demo runs the main job on the embedded default scene: the clutter scene planned end to end
(``plan`` with ``experiments/configs/planner_quick.yaml``) and tracked on MuJoCo (``track``), in one run
folder. ``plan`` runs the bilevel planner (`sydebo.planner`) on a scene and
writes its run folder, ``plan.json`` and ``actions.txt`` (the action table): the folder and its MCAP file
are opened before planning, the search is streamed into them, and SIGINT or SIGTERM closes the run as
interrupted (exit status 130 or 143). ``track`` executes a run
folder's plan on MuJoCo (`sydebo.sim.track_run`) with and without feed-forward and adds the tracking
tables to the folder. ``runs`` lists the run folders below a folder (`sydebo.records.index`).
``figures`` re-runs the figure notebooks (`sydebo.figures`) and writes their PNG and PDF files.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import os
import shutil
import sys
from pathlib import Path

import torch

from .datafiles import DATA_DIR

DEFAULT_RUNS = Path("runs")
# quick settings (dt 0.05, capped stage-1 DDP): the demo's plan takes about 2 minutes on 2 cores
DEMO_CONFIG = DATA_DIR.parent / "experiments" / "configs" / "planner_quick.yaml"
# What `runs` prints (besides the settings that differ from the defaults); --csv writes every column.
RUNS_SHOWN = ("run", "started", "scene", "status", "complete", "reason", "actions", "cost", "time_total", "seed",
              "git_revision", "tracking.ff.fingertip_error_max", "execution.success")


def _run_folder(out: str | None, prefix: str) -> Path:
    """``--out``, or a new folder name under ``runs/``: the prefix and the time (and a count if taken)."""
    if out is not None:
        return Path(out)
    stem = DEFAULT_RUNS / f"{prefix}-{dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    folder, count = stem, 1
    while folder.exists():
        count += 1
        folder = stem.with_name(f"{stem.name}-{count}")
    return folder


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job: plan the embedded clutter scene end to end (stage 1 and refinement), write its run
    folder, then execute it on MuJoCo and add the tracking results to the folder."""
    folder = _run_folder(args.out, "demo")
    parser = build_parser()  # the plan and track commands with their own defaults
    status = cmd_plan(parser.parse_args(["plan", args.scene, "--config", args.config, "--seed", str(args.seed),
                                         "--out", str(folder)] + (["--overwrite"] if args.overwrite else [])))
    if status != 0 or args.no_track:
        return status
    status = cmd_track(parser.parse_args(["track", str(folder)]))
    print(f"demo output in {folder.resolve()} (replay: {(folder / 'replay.html').resolve()})")
    return 2 if status == 2 else 0  # segments the simulator did not follow are reported above, not a failure


def plan_inputs(args: argparse.Namespace):
    """The scene and the `PlannerConfig` that ``plan`` and ``demo`` read, checked with the query settings
    they name (else a `SydeboError`)."""
    from .planner import PlannerConfig, query_settings
    from .scenes import load_scene

    scene = load_scene(args.scene)
    config = PlannerConfig.load(args.config) if args.config else PlannerConfig()
    query_settings(scene, config)
    return scene, config


def cmd_plan(args: argparse.Namespace) -> int:
    """Exit status 0: solved; 1: not solved (the report on stderr and in plan.json); 2: bad arguments, scene,
    settings or run folder (before planning); 130 / 143: interrupted by SIGINT / SIGTERM."""
    from tqdm import tqdm

    from .planner import plan
    from .records import PLAN_FILE, Interrupted, RunWriter, save_plan
    from .scenes import scene_to_dict

    scene, config = plan_inputs(args)
    writer = RunWriter(_run_folder(args.out, f"plan-{scene.name}"), overwrite=args.overwrite, scene=scene.name,
                       scene_data=scene_to_dict(scene), config=config.to_dict(), seed=args.seed)
    try:
        with writer, tqdm(desc=f"planning {scene.name}", unit=" expansions", file=sys.stderr,
                          dynamic_ncols=True) as bar:
            def progress(kind: str, data: dict) -> None:
                writer.add_planner_event(kind, data)
                if kind == "expand":
                    bar.update(1)
                    bar.set_postfix(depth=data["depth"], g=f"{data['g']:.4g}", refresh=False)
                elif kind == "search_start":
                    bar.set_description(f"planning {scene.name}, search {data['search']}")
                elif kind == "refine":
                    bar.write(f"refinement of {data['actions']} actions: "
                              + ("accepted" if data["accepted"] else f"rejected ({data['reason']})"), file=sys.stderr)

            result = plan(scene, n_solutions=args.solutions, decompose=not args.no_decompose, seed=args.seed,
                          config=config, progress=progress)
            plans = result if isinstance(result, list) else [result]
            writer.finish_plan(plans[0])  # the best plan is the folder's; with K > 1 each is in solution_k/
            tables = [p.action_table() for p in plans]
            if len(plans) > 1:
                for k, p in enumerate(plans):
                    save_plan(p, writer.write_dir / f"solution_{k}")
                tables = [f"solution {k} of {len(plans)}\n{table}" for k, table in enumerate(tables)]
            if plans[0].solved:
                (writer.write_dir / "actions.txt").write_text("\n\n".join(tables) + "\n")
    except Interrupted as stop:
        print(f"plan: {stop}; the run so far is in {writer.directory.resolve()} (incomplete)", file=sys.stderr)
        return stop.exit_status
    folder = writer.directory.resolve()
    if not plans[0].solved:
        print(f"plan: no plan for {scene.name}: {plans[0].explain()}", file=sys.stderr)
        print(f"report written to {folder / PLAN_FILE}")
        return 1
    if not plans[0].actions:  # solved without actions: there is no trajectory to record
        print(f"{scene.name}: {plans[0].report}; report written to {folder / PLAN_FILE}")
        return 0
    print("\n\n".join(tables))
    timings = plans[0].timings
    print(f"planned in {timings['total']:.1f} s (query {timings['query']:.1f} s, stage-1 DDP {timings['stage1_ddp']:.1f} s, "
          f"stage-2 ADMM {timings['stage2_admm']:.1f} s)")
    print(f"output written to {folder}")
    return 0


def cmd_runs(args: argparse.Namespace) -> int:
    """The index of the run folders below a folder: a table on stdout (or CSV); 2 for a bad folder or key."""
    from .records import RunRecordError, index

    try:
        table = index(args.directory)
    except RunRecordError as error:
        print(f"runs: {error}", file=sys.stderr)
        return 2
    if args.sort is not None:
        if args.sort not in table:
            print(f"runs: no column {args.sort!r} to sort by; the columns: {', '.join(table.columns)}", file=sys.stderr)
            return 2
        table = table.sort_values(args.sort, kind="stable", na_position="last")
    if args.csv:
        table.to_csv(sys.stdout, index=False)
        return 0
    if table.empty:
        print(f"no run folders below {args.directory}")
        return 0
    shown = table[[c for c in RUNS_SHOWN if c in table] + [c for c in table if c.startswith("config.")]].copy()
    shown["git_revision"] = shown["git_revision"].str[:10]
    shown["started"] = shown["started"].dt.strftime("%Y-%m-%d %H:%M:%S")
    print(shown.to_string(index=False))
    return 0


def track_inputs(args: argparse.Namespace):
    """The `SimConfig`, the `Disturbance` (or None) and the feed-forward settings that ``track`` runs with,
    checked (else a `SydeboError`); the run folder is read by `sydebo.sim.track_run`."""
    from .sim import Disturbance, SimConfig

    config = SimConfig(joint_damping=args.joint_damping, integrator=args.integrator,
                       payload_model=not args.no_payload_model)
    disturbance = Disturbance.load(args.disturbance) if args.disturbance else None
    return config, disturbance, [f for f, skip in ((True, args.no_feedforward), (False, args.no_pd)) if not skip]


def cmd_track(args: argparse.Namespace) -> int:
    """Exit status 0: every segment followed (with feed-forward, or PD only where that is all that
    ran); 1: some segment not followed (listed); 2: the run folder or the options are unusable."""
    from .records import TRACKING_CSV, TRACKING_FILE, TRACKING_JSON
    from .sim import track_run

    config, disturbance, settings = track_inputs(args)
    reports = track_run(args.run_dir, config=config, feedforward=settings, strict=not args.mcap_only,
                        disturbance=disturbance)
    first = next(iter(reports.values()))
    print(f"tracked {args.run_dir}: {len(first.segments)} segments, {first.t[-1] - first.t[0]:.2f} s on MuJoCo at "
          f"{1 / config.timestep:.0f} Hz (kp {config.kp:g}, kd {config.kd:g}, joint damping {config.joint_damping}, "
          f"held box {'in' if config.payload_model else 'not in'} the controller's model)")
    print(f"{'controller':<18}{'fingertip mean':>15}{'fingertip max':>15}{'joint max':>13}  not followed")
    for feedforward, report in reports.items():
        failed = int((~report.segments["followed"]).sum())
        print(f"{'PD + feed-forward' if feedforward else 'PD only':<18}{report.fingertip_error_mean * 1e3:>12.3f} mm"
              f"{report.fingertip_error_max * 1e3:>12.3f} mm{report.joint_error_max * 1e3:>8.2f} mrad  "
              f"{failed} of {len(report.segments)}")
    for feedforward, report in reports.items():
        for row in report.segments[~report.segments["followed"]].itertuples(index=False):
            print(f"not followed ({'PD + feed-forward' if feedforward else 'PD only'}): segment {row.segment} "
                  f"{row.action}: {row.reason}")
    for feedforward, report in reports.items():
        if report.outcome is not None:
            print(f"outcome ({'PD + feed-forward' if feedforward else 'PD only'}): "
                  f"{'success' if report.outcome.success else 'failed'}")
            for line in report.outcome.failures():
                print(f"  {line}")
    folder = Path(args.run_dir).resolve()
    print(f"written {', '.join(str(folder / name) for name in (TRACKING_FILE, TRACKING_CSV, TRACKING_JSON))}")
    return 0 if first.followed else 1


def execute_inputs(args: argparse.Namespace):
    """The `ExecutionConfig` and the fixed `Disturbance` (or None) that ``execute`` runs with, checked
    (else a `SydeboError`)."""
    from .config import load
    from .sim import Disturbance
    from .sim.executor import ExecutionConfig

    config = load(ExecutionConfig, Path(args.config)) if args.config else ExecutionConfig()
    return config, Disturbance.load(args.disturbance) if args.disturbance else None


def cmd_execute(args: argparse.Namespace) -> int:
    """Exit status 0: every episode succeeded; 1: some did not (listed) or the scene has no plan; 2: bad
    input (before any episode); 130 / 143: interrupted, the episodes done so far kept (``--resume``)."""
    import pandas as pd
    from tqdm import tqdm

    from .planner import PlannerConfig, plan
    from .records import Interrupted, load_plan, save_plan, write_execution
    from .scenes import load_scene
    from .sim.executor import episode_disturbance, episode_row, execute
    from .sim.tracking import resolve_scene

    config, fixed = execute_inputs(args)
    folder = _episodes_folder(_run_folder(args.out, "execute"), args.overwrite, args.resume)
    source = Path(args.plan)
    if source.is_dir():
        the_plan = load_plan(source)
        scene = resolve_scene(the_plan, None)
    elif (folder / "plan").is_dir() and args.resume:
        the_plan = load_plan(folder / "plan")
        scene = resolve_scene(the_plan, None)
    else:
        scene = load_scene(args.plan)
        planner = PlannerConfig.load(args.planner_config) if args.planner_config else PlannerConfig()
        the_plan = plan(scene, config=planner, seed=args.seed)
        save_plan(the_plan, folder / "plan", overwrite=True)
        if not the_plan.solved:
            print(f"execute: no plan for {scene.name}: {the_plan.explain()}", file=sys.stderr)
            return 1
    table_file = folder / EPISODES_TABLE
    rows = pd.read_parquet(table_file).to_dict("records") if table_file.is_file() else []
    done = {int(row["episode"]) for row in rows}
    try:
        for k in tqdm(range(args.episodes), desc="episodes", file=sys.stderr, dynamic_ncols=True):
            if k in done:
                continue
            seed = args.seed + k
            disturbance = episode_disturbance(scene, seed, args.disturb, fixed)
            report = execute(the_plan, scene, disturbance, replan=not args.open_loop,
                             config=dataclasses.replace(config, observation_seed=seed))
            write_execution(report, folder / f"episode_{k:03d}", scene, overwrite=True)
            rows.append(episode_row(k, seed, args.disturb, not args.open_loop, report))
            _write_episodes(pd.DataFrame(rows), folder)  # after each episode: an interrupted run keeps its table
            if not report.success:
                tqdm.write(f"episode {k} (seed {seed}) failed: {'; '.join(report.outcome.failures())}", file=sys.stderr)
    except Interrupted as stop:
        print(f"execute: {stop}; {len(rows)} of {args.episodes} episodes kept in {folder.resolve()} "
              "(--resume goes on)", file=sys.stderr)
        return stop.exit_status
    table = pd.DataFrame(rows).sort_values("episode", kind="stable")
    successes = int(table["success"].sum())
    print(f"{successes} of {len(table)} episodes succeeded ({'open loop' if args.open_loop else 'reactive'}); "
          f"episodes written to {table_file.resolve()}")
    return 0 if successes == len(table) else 1


EPISODES_TABLE = "episodes.parquet"


def _episodes_folder(folder: Path, overwrite: bool, resume: bool) -> Path:
    """The folder ``execute`` writes its episodes into, created and writable before any work: an empty or
    new one; one that holds files only with ``overwrite`` (cleared) or ``resume`` (kept)."""
    from .records import RunRecordError

    if folder.exists() and not folder.is_dir():
        raise RunRecordError(f"output folder {folder} is a file, not a folder")
    if folder.is_dir() and any(folder.iterdir()) and not resume:
        if not overwrite:
            raise RunRecordError(f"output folder {folder} is not empty; pass --overwrite to replace it or --resume to "
                             "go on with its episodes")
        shutil.rmtree(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / ".writable").touch()
        (folder / ".writable").unlink()
    except OSError as error:
        raise RunRecordError(f"cannot write output folder {folder}: {error.strerror or error}") from None
    return folder


def _write_episodes(table, folder: Path) -> None:
    """``episodes.parquet`` and ``episodes.csv``, each replaced at once (a stop midway leaves the old one)."""
    for name, write in ((EPISODES_TABLE, lambda path: table.to_parquet(path, index=False)),
                        ("episodes.csv", lambda path: table.to_csv(path, index=False))):
        partial = folder / f".{name}.partial"
        write(partial)
        os.replace(partial, folder / name)


def cmd_figures(args: argparse.Namespace) -> int:
    from .figures import NotebookError, regenerate

    try:
        written = regenerate(args.out, size="small" if args.small else "paper")
    except NotebookError as error:
        print(f"figures: {error}", file=sys.stderr)
        return 1
    for path in written:
        print(path)
    return 0


class ArgumentParser(argparse.ArgumentParser):
    """argparse with its errors on one line, ``COMMAND: message``, and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog.split()[-1]}: {_one_line(message)} (--help lists the options)\n")


def _one_line(text: str) -> str:
    """``text`` with every run of white space (line breaks too) as one space."""
    return " ".join(text.split())


def checked(kind: type, check: str):
    """An argparse ``type``: the option's text as ``kind`` (int or float) passing the named check of
    `sydebo.config.CHECKS`, as a setting would."""
    from .config import check_value
    from .errors import ConfigError

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, "
                                             f"got {text!r}") from None
        try:
            return check_value("", value, kind, check)
        except ConfigError as error:
            raise argparse.ArgumentTypeError(error.detail) from None

    return parse


def print_error(command: str, error: Exception) -> None:
    """An input error as the one line ``COMMAND: message`` on stderr."""
    print(f"{command}: {_one_line(str(error))}", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog="python -m sydebo", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="plan the embedded clutter scene end to end and track it on MuJoCo")
    demo.add_argument("--out", help="run folder (default: runs/demo-TIMESTAMP)")
    demo.add_argument("--scene", default="clutter", help="scene name or YAML (default: the embedded clutter scene)")
    demo.add_argument("--config", default=str(DEMO_CONFIG), help="planner config YAML (default: planner_quick.yaml)")
    demo.add_argument("--seed", type=checked(int, "seed"), default=0, help="seed of the IK restarts")
    demo.add_argument("--no-track", action="store_true", help="plan only, skip the MuJoCo tracking")
    demo.add_argument("--overwrite", action="store_true", help="replace the run that --out holds")
    demo.set_defaults(handler=cmd_demo)
    planner = sub.add_parser("plan", help="plan a scene with the bilevel planner and write its run folder")
    planner.add_argument("scene", help="a scene of data/scenes (clutter, conveyor, wall_between_tables, ...) or a scene YAML file")
    planner.add_argument("--solutions", type=checked(int, "at_least_one"), default=1, help="K best plans (default 1)")
    planner.add_argument("--no-decompose", action="store_true", help="one search over the whole task")
    planner.add_argument("--seed", type=checked(int, "seed"), default=0, help="seed of the IK restarts")
    planner.add_argument("--config", help="planner config YAML (sydebo.planner.PlannerConfig)")
    planner.add_argument("--out", help="run folder (default: runs/plan-SCENE-TIMESTAMP)")
    planner.add_argument("--overwrite", action="store_true",
                         help="replace the run that --out holds, as a whole (without it such a folder is refused)")
    planner.set_defaults(handler=cmd_plan)
    tracker = sub.add_parser("track", help="execute a run folder's plan on MuJoCo and add the tracking results to it")
    tracker.add_argument("run_dir", help="run folder written by `plan` (or sydebo.records.write_run)")
    only = tracker.add_mutually_exclusive_group()
    only.add_argument("--no-feedforward", action="store_true", help="PD only (skip the run with feed-forward)")
    only.add_argument("--no-pd", action="store_true", help="with feed-forward only (skip the PD-only run)")
    tracker.add_argument("--joint-damping", choices=("zero", "urdf"), default="zero",
                         help="plant joint damping: zero (as the planning model, default) or the URDF's, compensated")
    tracker.add_argument("--integrator", choices=("euler", "implicitfast", "rk4"), default="euler",
                         help="MuJoCo integrator (default euler)")
    tracker.add_argument("--no-payload-model", action="store_true",
                         help="leave the held box out of the controller's model (its weight becomes a disturbance)")
    tracker.add_argument("--disturbance", metavar="YAML",
                         help="the true world against the run's scene (sydebo.sim.Disturbance fields)")
    tracker.add_argument("--mcap-only", action="store_true",
                         help="accept a folder with run.mcap but no summary.parquet or replay.html")
    tracker.set_defaults(handler=cmd_track)
    runs = sub.add_parser("runs", help="list the run folders below a folder: scene, settings, status, cost, times")
    runs.add_argument("directory", nargs="?", default=str(DEFAULT_RUNS), help="where to look (default: runs)")
    runs.add_argument("--sort", metavar="KEY", help="sort by this column (e.g. cost, started, time_total)")
    runs.add_argument("--csv", action="store_true", help="every column, as CSV on stdout")
    runs.set_defaults(handler=cmd_runs)
    executor = sub.add_parser("execute", help="execute a plan on MuJoCo in seeded, disturbed worlds, replanning as it goes")
    executor.add_argument("plan", help="a run folder with a plan, or a scene (clutter, conveyor, YAML) to plan first")
    which = executor.add_mutually_exclusive_group()
    which.add_argument("--disturb", type=checked(float, "non_negative"), metavar="MAGNITUDE",
                       help="draw each episode's world at this magnitude (1: belt +-20 %%, delay <= 0.5 s, boxes <= 2 cm, 5 deg)")
    which.add_argument("--disturbance", metavar="YAML", help="one fixed world for every episode (sydebo.sim.Disturbance)")
    executor.add_argument("--episodes", type=checked(int, "at_least_one"), default=1, help="episodes (default 1)")
    executor.add_argument("--seed", type=checked(int, "seed"), default=0, help="seed of the first episode (and of the plan's IK restarts)")
    executor.add_argument("--open-loop", action="store_true", help="run the plan as it is, without replanning")
    executor.add_argument("--config", help="executor settings YAML (sydebo.sim.ExecutionConfig)")
    executor.add_argument("--planner-config", help="planner settings YAML when planning a scene first")
    executor.add_argument("--out", help="output folder (default: runs/execute-TIMESTAMP)")
    again = executor.add_mutually_exclusive_group()
    again.add_argument("--overwrite", action="store_true", help="replace what --out holds")
    again.add_argument("--resume", action="store_true",
                       help="go on with the episodes --out holds (same plan, seeds and options)")
    executor.set_defaults(handler=cmd_execute)
    figures = sub.add_parser("figures", help="regenerate the paper figures (PNG and PDF) by running the notebooks")
    figures.add_argument("--out", default="figures", help="figure folder (default: figures)")
    figures.add_argument("--small", action="store_true", help="the notebooks' small test-size parameters")
    figures.set_defaults(handler=cmd_figures)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command: exit status 0 on success, 1 for an unsolved task or a failed run, 2 for bad input (a
    `sydebo.errors.SydeboError` raised by a command, which checks its inputs first), reported on one line;
    SIGINT and SIGTERM stop it with one line on stderr and the shell's status (130, 143)."""
    from .errors import SydeboError
    from .records import Interrupted, stop_on_signals
    from .threads import library_thread_scope

    args = build_parser().parse_args(argv)
    with stop_on_signals():
        try:
            with library_thread_scope():  # every command on the library's thread count (sydebo.threads)
                return args.handler(args)
        except Interrupted as stop:
            print(f"{args.command}: {stop}", file=sys.stderr)
            return stop.exit_status
        except SydeboError as error:
            print_error(args.command, error)
            return 2


if __name__ == "__main__":
    sys.exit(main())
