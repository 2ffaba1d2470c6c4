"""Symbolic layer timings: parse + ground + causal graph + decomposition for generated clutter scenes.

    .venv/bin/python benchmarks/bench_symbolic.py [--sizes 10 20 50 100] [--repeats 5] [--solve]

For each size, one scene with every box decoupled (each red box alone) and one partly coupled (chains
of three: a red box behind two black ones). Prints a Markdown table of median times; the target is
parse + ground + graph + decomposition of 100 boxes in at most 5 s. ``--solve`` adds the time to plan
the whole task one subtask at a time (pyperplan GBFS with hFF, re-decomposing after each subtask).
"""

from __future__ import annotations

import argparse
import statistics
import time

from pyperplan.heuristics.relaxation import hFFHeuristic
from pyperplan.search import greedy_best_first_search

from sydebo.scenes import generate_clutter_scene
from sydebo.symbolic import causal_graph, decompose, load_task, plan_by_decomposition, problem_from_scene

COUPLINGS = {"decoupled": 1, "chains of 3": 3}


def timed(function, *args, **kwargs):
    start = time.perf_counter()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - start


def gbfs_hff(task):
    return greedy_best_first_search(task, hFFHeuristic(task))


def measure(n_boxes: int, group_size: int, repeats: int, solve: bool) -> dict:
    scene = generate_clutter_scene(n_boxes, seed=0, group_size=group_size)
    samples: dict[str, list[float]] = {"generate": [], "parse+ground": [], "graph": [], "decompose": [], "solve": []}
    for _ in range(repeats):
        problem, seconds = timed(problem_from_scene, scene)
        samples["generate"].append(seconds)
        task, seconds = timed(load_task, problem.domain_text, problem.problem_text)
        samples["parse+ground"].append(seconds)
        graph, seconds = timed(causal_graph, task)
        samples["graph"].append(seconds)
        subtasks, seconds = timed(decompose, task, graph=graph)
        samples["decompose"].append(seconds)
    if solve:
        plan, seconds = timed(plan_by_decomposition, task, gbfs_hff)
        samples["solve"].append(seconds)
    row = {key: statistics.median(values) for key, values in samples.items() if values}
    row.update(facts=len(task.facts), operators=len(task.operators), subtasks=len(subtasks))
    row["total"] = row["parse+ground"] + row["graph"] + row["decompose"]
    if solve:
        row["plan length"] = len(plan)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 20, 50, 100])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--solve", action="store_true", help="also plan by decomposition (GBFS + hFF)")
    args = parser.parse_args()

    header = ["boxes", "coupling", "facts", "operators", "subtasks", "generate (s)", "parse+ground (s)",
              "graph (s)", "decompose (s)", "total (s)", "total / (facts+ops) (µs)"]
    if args.solve:
        header += ["solve (s)", "plan length"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for n_boxes in args.sizes:
        for coupling, group_size in COUPLINGS.items():
            row = measure(n_boxes, group_size, args.repeats, args.solve)
            cells = [n_boxes, coupling, row["facts"], row["operators"], row["subtasks"]]
            cells += [f"{row[key]:.3f}" for key in ("generate", "parse+ground", "graph", "decompose", "total")]
            cells.append(f"{1e6 * row['total'] / (row['facts'] + row['operators']):.1f}")
            if args.solve:
                cells += [f"{row['solve']:.2f}", row["plan length"]]
            print("| " + " | ".join(str(cell) for cell in cells) + " |", flush=True)


if __name__ == "__main__":
    main()
