"""Planner wall times on the paper's scenes, against the speed targets (docs/benchmarks.md).

    .venv/bin/python benchmarks/bench_planner.py [--cases clutter clutter8 conveyor] [--config YAML] [--out DIR]

Cases: ``clutter`` — the best clutter plan with stage-2 refinement (target 180 s); ``clutter-no-collision``
— the same without stage 2's collision avoidance (``collision: null``; the row after it prints the ratio
of the two, target <= 1.5); ``clutter8`` — the 8
best clutter plans, stage 1 only (DDP costs, no refinement; target 600 s; the authors' recorded run took
4,179 s); ``conveyor`` — the conveyor plan with refinement (target 300 s). Each case is one `plan` call
in this process (torch on one thread, as the planner runs), timed end to end. Prints a Markdown table
with the plan's status, actions, cost, search statistics, the time per phase and the ratio to the target
(< 1 meets it). ``--out DIR`` also saves each plan's run folder there.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import torch

from sydebo.planner import PlannerConfig, plan
from sydebo.records import save_plan
from sydebo.scenes import load_scene
from sydebo.threads import set_library_threads

ROOT = Path(__file__).resolve().parents[1]
CASES = {  # name: (scene, n_solutions, refine, target seconds, the authors' recorded seconds or None)
    "clutter": ("clutter", 1, True, 180.0, None),
    "clutter-no-collision": ("clutter", 1, True, 180.0, None),
    "clutter8": ("clutter", 8, False, 600.0, 4179.0),
    "conveyor": ("conveyor", 1, True, 300.0, None),
}


def run_case(name: str, config: PlannerConfig, out: Path | None) -> dict:
    scene_name, k, refine, target, authors = CASES[name]
    config = dataclasses.replace(config, refine=refine)
    if name.endswith("-no-collision"):
        config = dataclasses.replace(config, collision=None)
    started = time.perf_counter()
    result = plan(load_scene(scene_name), n_solutions=k, config=config, seed=0)
    seconds = time.perf_counter() - started
    plans = result if isinstance(result, list) else [result]
    best = plans[0]
    if out is not None and best.solved:
        for i, p in enumerate(plans):
            save_plan(p, out / name / (f"solution_{i + 1}" if k > 1 else ""), overwrite=True)
    row = {"case": name, "status": best.status, "plans": sum(p.solved for p in plans),
           "actions": len(best.actions), "cost": best.total_cost, "seconds": seconds, "target": target,
           "ratio": seconds / target, "authors": authors,
           "expanded": best.stats.get("nodes_expanded"), "ddp_calls": best.stats.get("stage1_ddp_calls"),
           "admm_calls": best.stats.get("stage2_admm_calls"),
           "t_query": best.timings.get("query"), "t_ddp": best.timings.get("stage1_ddp"),
           "t_admm": best.timings.get("stage2_admm")}
    if not best.solved:
        row["report"] = best.explain()
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", choices=sorted(CASES), default=list(CASES))
    parser.add_argument("--config", default=str(ROOT / "experiments/configs/planner_quick.yaml"))
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    set_library_threads(1)  # the default (sydebo.threads), stated
    torch.set_num_threads(1)
    config = PlannerConfig.load(args.config)
    print(f"config {Path(args.config).name}; torch {torch.__version__}, {torch.get_num_threads()} thread")
    header = ("case", "status", "plans", "actions", "cost", "s", "target s", "ratio", "authors s", "expanded",
              "DDP calls", "ADMM calls", "query s", "DDP s", "ADMM s")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    seconds = {}
    for name in args.cases:
        r = run_case(name, config, args.out)
        seconds[name] = r["seconds"]
        cells = (r["case"], r["status"], r["plans"], r["actions"], f"{r['cost']:.6g}", f"{r['seconds']:.1f}",
                 f"{r['target']:.0f}", f"{r['ratio']:.2f}", "" if r["authors"] is None else f"{r['authors']:.0f}",
                 r["expanded"], r["ddp_calls"], r["admm_calls"], f"{r['t_query']:.1f}", f"{r['t_ddp']:.1f}",
                 f"{r['t_admm']:.1f}")
        print("| " + " | ".join(str(c) for c in cells) + " |", flush=True)
        if "report" in r:
            print(f"  {r['case']}: {r['report']}", flush=True)
    if {"clutter", "clutter-no-collision"} <= set(seconds):
        ratio = seconds["clutter"] / seconds["clutter-no-collision"]
        print(f"clutter with collision avoidance / without: {ratio:.2f} (target <= 1.5)")


if __name__ == "__main__":
    main()
