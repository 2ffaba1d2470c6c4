"""Command line: ``python -m sydebo demo``, ``plan``, ``track`` and ``figures``.

The demo runs the main job on the embedded default scene: the clutter scene planned end to end
(``plan`` with ``experiments/configs/planner_quick.yaml``) and tracked on MuJoCo (``track``), in one run
folder. ``plan`` runs the bilevel planner (`sydebo.planner`) on a scene and
writes its run folder, ``plan.json`` and ``actions.txt`` (the action table). ``track`` executes a run
folder's plan on MuJoCo (`sydebo.sim.track_run`) with and without feed-forward and adds the tracking
tables to the folder. ``figures`` re-runs the figure notebooks (`sydebo.figures`) and writes their PNG
and PDF files.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import sys
from pathlib import Path

import torch

from .datafiles import DATA_DIR

DEFAULT_RUNS = Path("runs")
# quick settings (dt 0.05, capped stage-1 DDP): the demo's plan takes about 2 minutes on 2 cores
DEMO_CONFIG = DATA_DIR.parent / "experiments" / "configs" / "planner_quick.yaml"


def _run_folder(out: str | None, prefix: str) -> Path:
    if out is not None:
        folder = Path(out)
    else:
        folder = DEFAULT_RUNS / f"{prefix}-{dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job: plan the embedded clutter scene end to end (stage 1 and refinement), write its run
    folder, then execute it on MuJoCo and add the tracking results to the folder."""
    folder = _run_folder(args.out, "demo")
    parser = build_parser()  # the plan and track commands with their own defaults
    status = cmd_plan(parser.parse_args(["plan", args.scene, "--config", args.config, "--seed", str(args.seed),
                                         "--out", str(folder)]))
    if status != 0 or args.no_track:
        return status
    status = cmd_track(parser.parse_args(["track", str(folder)]))
    print(f"demo output in {folder.resolve()} (replay: {(folder / 'replay.html').resolve()})")
    return 2 if status == 2 else 0  # segments the simulator did not follow are reported above, not a failure


def cmd_plan(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .errors import SydeboError
    from .planner import PlannerConfig, plan
    from .records import save_plan
    from .scenes import SceneError, load_scene

    try:
        scene = load_scene(args.scene)
        config = PlannerConfig.load(args.config) if args.config else PlannerConfig()
    except (OSError, SceneError, SydeboError) as error:
        print(f"plan: {error}", file=sys.stderr)
        return 2
    torch.set_num_threads(1)  # the TO tensors are small: threads contend (docs/to.md)
    folder = _run_folder(args.out, f"plan-{scene.name}")
    with tqdm(desc=f"planning {scene.name}", unit=" expansions", file=sys.stderr, dynamic_ncols=True) as bar:
        def progress(kind: str, data: dict) -> None:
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
    summaries = [p.summary() for p in plans]
    (folder / "plan.json").write_text(json.dumps(summaries[0] if len(plans) == 1 else summaries, indent=2) + "\n")
    if not plans[0].solved:
        print(f"plan: no plan for {scene.name}: {plans[0].explain()}", file=sys.stderr)
        print(f"report written to {(folder / 'plan.json').resolve()}")
        return 1
    tables = []
    for k, p in enumerate(plans):
        save_plan(p, folder if len(plans) == 1 else folder / f"solution_{k}", overwrite=True)
        tables.append((f"solution {k} of {len(plans)}\n" if len(plans) > 1 else "") + p.action_table())
    (folder / "actions.txt").write_text("\n\n".join(tables) + "\n")
    print("\n\n".join(tables))
    timings = plans[0].timings
    print(f"planned in {timings['total']:.1f} s (query {timings['query']:.1f} s, stage-1 DDP {timings['stage1_ddp']:.1f} s, "
          f"stage-2 ADMM {timings['stage2_admm']:.1f} s)")
    print(f"output written to {folder.resolve()}")
    return 0


def cmd_track(args: argparse.Namespace) -> int:
    """Exit status 0: every segment followed (with feed-forward, or PD only where that is all that
    ran); 1: some segment not followed (listed); 2: the run folder or the options are unusable."""
    from .errors import SydeboError
    from .records import TRACKING_CSV, TRACKING_FILE, TRACKING_JSON
    from .sim import Disturbance, SimConfig, track_run

    settings = [f for f, skip in ((True, args.no_feedforward), (False, args.no_pd)) if not skip]
    try:
        config = SimConfig(joint_damping=args.joint_damping, integrator=args.integrator,
                           payload_model=not args.no_payload_model)
        disturbance = Disturbance.load(args.disturbance) if args.disturbance else None
        torch.set_num_threads(1)  # the reference's dynamics run on small tensors: threads contend (docs/sim.md)
        reports = track_run(args.run_dir, config=config, feedforward=settings, strict=not args.mcap_only,
                            disturbance=disturbance)
    except SydeboError as error:
        print(f"track: {error}", file=sys.stderr)
        return 2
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


def cmd_execute(args: argparse.Namespace) -> int:
    """Exit status 0: every episode succeeded; 1: some did not (listed); 2: bad input."""
    import pandas as pd
    from tqdm import tqdm

    from .config import load
    from .errors import SydeboError
    from .planner import PlannerConfig, plan
    from .records import load_plan, save_plan, write_execution
    from .scenes import load_scene
    from .sim import Disturbance
    from .sim.executor import ExecutionConfig, episode_disturbance, episode_row, execute
    from .sim.tracking import resolve_scene

    try:
        config = load(ExecutionConfig, Path(args.config)) if args.config else ExecutionConfig()
        fixed = Disturbance.load(args.disturbance) if args.disturbance else None
        folder = _run_folder(args.out, "execute")
        torch.set_num_threads(1)  # small tensors: threads contend (docs/to.md)
        source = Path(args.plan)
        if source.is_dir():
            the_plan = load_plan(source)
            scene = resolve_scene(the_plan, None)
        else:
            scene = load_scene(args.plan)
            planner = PlannerConfig.load(args.planner_config) if args.planner_config else PlannerConfig()
            the_plan = plan(scene, config=planner, seed=args.seed)
            if not the_plan.solved:
                print(f"execute: no plan for {scene.name}: {the_plan.explain()}", file=sys.stderr)
                return 1
            save_plan(the_plan, folder / "plan", overwrite=True)
        rows = []
        for k in tqdm(range(args.episodes), desc="episodes", file=sys.stderr, dynamic_ncols=True):
            seed = args.seed + k
            disturbance = episode_disturbance(scene, seed, args.disturb, fixed)
            report = execute(the_plan, scene, disturbance, replan=not args.open_loop,
                             config=dataclasses.replace(config, observation_seed=seed))
            write_execution(report, folder / f"episode_{k:03d}", scene)
            rows.append(episode_row(k, seed, args.disturb, not args.open_loop, report))
            if not report.success:
                tqdm.write(f"episode {k} (seed {seed}) failed: {'; '.join(report.outcome.failures())}", file=sys.stderr)
    except SydeboError as error:
        print(f"execute: {error}", file=sys.stderr)
        return 2
    table = pd.DataFrame(rows)
    table.to_parquet(folder / "episodes.parquet", index=False)
    table.to_csv(folder / "episodes.csv", index=False)
    successes = int(table["success"].sum())
    print(f"{successes} of {len(table)} episodes succeeded ({'open loop' if args.open_loop else 'reactive'}); "
          f"episodes written to {(folder / 'episodes.parquet').resolve()}")
    return 0 if successes == len(table) else 1


def _magnitude(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (value >= 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sydebo", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="plan the embedded clutter scene end to end and track it on MuJoCo")
    demo.add_argument("--out", help="run folder (default: runs/demo-TIMESTAMP)")
    demo.add_argument("--scene", default="clutter", help="scene name or YAML (default: the embedded clutter scene)")
    demo.add_argument("--config", default=str(DEMO_CONFIG), help="planner config YAML (default: planner_quick.yaml)")
    demo.add_argument("--seed", type=int, default=0, help="seed of the IK restarts")
    demo.add_argument("--no-track", action="store_true", help="plan only, skip the MuJoCo tracking")
    demo.set_defaults(handler=cmd_demo)
    planner = sub.add_parser("plan", help="plan a scene with the bilevel planner and write its run folder")
    planner.add_argument("scene", help="clutter, conveyor or a scene YAML file")
    planner.add_argument("--solutions", type=_positive_int, default=1, help="K best plans (default 1)")
    planner.add_argument("--no-decompose", action="store_true", help="one search over the whole task")
    planner.add_argument("--seed", type=int, default=0, help="seed of the IK restarts")
    planner.add_argument("--config", help="planner config YAML (sydebo.planner.PlannerConfig)")
    planner.add_argument("--out", help="run folder (default: runs/plan-SCENE-TIMESTAMP)")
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
    executor = sub.add_parser("execute", help="execute a plan on MuJoCo in seeded, disturbed worlds, replanning as it goes")
    executor.add_argument("plan", help="a run folder with a plan, or a scene (clutter, conveyor, YAML) to plan first")
    which = executor.add_mutually_exclusive_group()
    which.add_argument("--disturb", type=_magnitude, metavar="MAGNITUDE",
                       help="draw each episode's world at this magnitude (1: belt +-20 %%, delay <= 0.5 s, boxes <= 2 cm, 5 deg)")
    which.add_argument("--disturbance", metavar="YAML", help="one fixed world for every episode (sydebo.sim.Disturbance)")
    executor.add_argument("--episodes", type=_positive_int, default=1, help="episodes (default 1)")
    executor.add_argument("--seed", type=int, default=0, help="seed of the first episode (and of the plan's IK restarts)")
    executor.add_argument("--open-loop", action="store_true", help="run the plan as it is, without replanning")
    executor.add_argument("--config", help="executor settings YAML (sydebo.sim.ExecutionConfig)")
    executor.add_argument("--planner-config", help="planner settings YAML when planning a scene first")
    executor.add_argument("--out", help="output folder (default: runs/execute-TIMESTAMP)")
    executor.set_defaults(handler=cmd_execute)
    figures = sub.add_parser("figures", help="regenerate the paper figures (PNG and PDF) by running the notebooks")
    figures.add_argument("--out", default="figures", help="figure folder (default: figures)")
    figures.add_argument("--small", action="store_true", help="the notebooks' small test-size parameters")
    figures.set_defaults(handler=cmd_figures)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
