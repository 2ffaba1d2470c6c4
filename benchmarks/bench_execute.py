"""Task success in MuJoCo under seeded disturbances, open loop against reactive (docs/benchmarks.md).

    .venv/bin/python benchmarks/bench_execute.py [--scenes conveyor clutter] [--episodes 50]
        [--magnitudes 0 0.5 1] [--modes "open loop" reactive] [--workers 2] [--out DIR] [--plans DIR]

Each scene is planned once with ``--config`` (default planner_quick.yaml; ``--plans DIR`` reuses the plan
folders saved there, else saves them there), then executed in ``--episodes`` seeded worlds per magnitude
and mode (`sydebo.sim.episodes`: the same worlds for both modes). The worlds are drawn within the scene's
ranges at magnitude 1 (`SCENE_RANGES`: the conveyor's belt speed +-20 %, belt start delay up to 0.5 s
and box positions off by up to 2 cm and 5 degrees; the clutter boxes by up to 1 cm and 5 degrees).

Prints a Markdown table per (scene, magnitude, mode): success rate, unintended contacts (deeper than 1 mm)
and corrections per episode, their latency (median, p95, max over every correction that ran: retimings,
bends, replans), the full replans (the planner ran) per episode and their median latency, planning wall time
and execution wall time per episode, and the reactive executor's wall time as a ratio of the open-loop
one on the same worlds. Episodes run in ``--workers`` processes, torch on one thread each. With ``--out``
the episode and replan tables are written there (``episodes.parquet``/``.csv``, ``replans.parquet``)
as each group finishes; a run started again with the same ``--out`` skips the groups already there.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from sydebo.planner import PlannerConfig, plan
from sydebo.records import load_plan, save_plan
from sydebo.scenes import load_scene
from sydebo.sim import SampleRanges
from sydebo.sim.episodes import MODES, episode_grid, run_episodes
from sydebo.threads import library_threads, set_library_threads

ROOT = Path(__file__).resolve().parents[1]
PLANNING_TIME = "planning_seconds.txt"  # beside a plan saved in --plans: its planning wall time
FULL_REPLANS = ("replanned", "retried", "resequenced", "failed")  # corrections that ran the planner (not a retiming or a bend)
SCENE_RANGES = {"conveyor": SampleRanges(), "clutter": SampleRanges(box_shift=0.01)}


def planned(name: str, config: PlannerConfig, plans: Path | None):
    """(the scene's plan, planning wall time in s: measured now, or when the plan in ``plans`` was made)."""
    folder = plans / name if plans is not None else None
    if folder is not None and (folder / "plan.json").is_file():
        timing = folder / PLANNING_TIME
        return load_plan(folder), float(timing.read_text()) if timing.is_file() else math.nan
    started = time.perf_counter()
    result = plan(load_scene(name), config=config, seed=0)
    seconds = time.perf_counter() - started
    if not result.solved:
        sys.exit(f"bench_execute: no plan for {name}: {result.explain()}")
    if folder is not None:
        save_plan(result, folder, overwrite=True)
        (folder / PLANNING_TIME).write_text(f"{seconds!r}\n")
    return result, seconds


def summarise(episodes: pd.DataFrame, replans: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for (scene, magnitude, mode), group in episodes.groupby(["scene", "magnitude", "mode"], sort=False):
        ran = replans[(replans["scene"] == scene) & (replans["magnitude"] == magnitude) & (replans["mode"] == mode)
                      & (replans["status"] != "skipped")] if len(replans) else pd.DataFrame(columns=["latency", "status"])
        latency = ran["latency"].to_numpy()
        full = ran[ran["status"].isin(FULL_REPLANS)]["latency"].to_numpy()  # the planner ran: slow
        rows.append({"scene": scene, "magnitude": magnitude, "mode": mode, "episodes": len(group),
                     "success": group["success"].mean(), "contacts/episode": group["unintended_contacts"].mean(),
                     "replans/episode": group["replans"].mean(),
                     "latency median (s)": float(np.median(latency)) if latency.size else math.nan,
                     "latency p95 (s)": float(np.percentile(latency, 95)) if latency.size else math.nan,
                     "latency max (s)": float(latency.max()) if latency.size else math.nan,
                     "full replans/episode": full.size / len(group),
                     "full replan latency median (s)": float(np.median(full)) if full.size else math.nan,
                     "planning (s)": group["planning_wall_time"].iloc[0],
                     "execution (s/episode)": group["wall_time"].mean()})
    table = pd.DataFrame(rows)
    open_loop = table[table["mode"] == "open loop"].set_index(["scene", "magnitude"])["execution (s/episode)"]
    table["wall vs open loop"] = [row["execution (s/episode)"] / open_loop.get((row["scene"], row["magnitude"]), math.nan)
                                  for _, row in table.iterrows()]
    return table


def markdown(table: pd.DataFrame) -> str:
    cells = [[f"{v:.3g}" if isinstance(v, float) else str(v) for v in row] for row in table.itertuples(index=False)]
    lines = ["| " + " | ".join(table.columns) + " |", "|" + "---|" * len(table.columns)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in cells])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", choices=sorted(SCENE_RANGES), default=["conveyor", "clutter"])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--magnitudes", nargs="+", type=float, default=[0.0, 0.5, 1.0])
    parser.add_argument("--modes", nargs="+", choices=sorted(MODES), default=list(MODES))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--config", default=str(ROOT / "experiments/configs/planner_quick.yaml"))
    parser.add_argument("--plans", type=Path, default=None, help="plan folders to reuse (or to save the plans in)")
    parser.add_argument("--out", type=Path, default=None, help="folder for the episode and replan tables")
    args = parser.parse_args()
    set_library_threads(1)  # the default (sydebo.threads), stated; the episode workers follow it
    config = PlannerConfig.load(args.config)
    done_episodes, done_replans = _done(args.out)
    all_episodes, all_replans = [done_episodes], [done_replans]
    for name in args.scenes:
        the_plan, planning = planned(name, config, args.plans)
        scene = load_scene(name)
        for magnitude in args.magnitudes:
            for mode in args.modes:
                if len(done_episodes) and ((done_episodes["scene"] == name) & (done_episodes["magnitude"] == magnitude)
                                           & (done_episodes["mode"] == mode)).any():
                    continue
                grid = episode_grid([magnitude], [mode], args.episodes, args.seed)
                print(f"{name}, magnitude {magnitude}, {mode}: {len(grid)} episodes", file=sys.stderr, flush=True)
                episodes, replans = run_episodes(the_plan, scene, grid, SCENE_RANGES[name], workers=args.workers)
                episodes = episodes.assign(scene=name, planning_wall_time=planning)
                all_episodes.append(episodes)
                all_replans.append(replans.assign(scene=name) if len(replans) else replans)
                _save(args.out, all_episodes, all_replans)
    episodes = pd.concat([e for e in all_episodes if len(e)], ignore_index=True)
    replans = pd.concat([r for r in all_replans if len(r)], ignore_index=True) if any(len(r) for r in all_replans) \
        else pd.DataFrame(columns=["scene", "magnitude", "mode", "status", "latency"])
    print(f"torch threads: {library_threads()} per worker, {args.workers} workers; "
          f"planner config {Path(args.config).name}; MuJoCo at 1 kHz")
    print(markdown(summarise(episodes, replans)))


def _done(out: Path | None) -> tuple[pd.DataFrame, pd.DataFrame]:
    if out is None or not (out / "episodes.parquet").is_file():
        return pd.DataFrame(), pd.DataFrame()
    replans = out / "replans.parquet"
    return pd.read_parquet(out / "episodes.parquet"), pd.read_parquet(replans) if replans.is_file() else pd.DataFrame()


def _save(out: Path | None, episodes: list[pd.DataFrame], replans: list[pd.DataFrame]) -> None:
    if out is None:
        return
    out.mkdir(parents=True, exist_ok=True)
    table = pd.concat([e for e in episodes if len(e)], ignore_index=True)
    table.to_parquet(out / "episodes.parquet", index=False)
    table.to_csv(out / "episodes.csv", index=False)
    kept = [r for r in replans if len(r)]
    if kept:
        pd.concat(kept, ignore_index=True).to_parquet(out / "replans.parquet", index=False)


if __name__ == "__main__":
    main()
