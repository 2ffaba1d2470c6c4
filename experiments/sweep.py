"""Run a planner sweep: ``python experiments/sweep.py CONFIG.yaml [--workers N] [--out DIR]``.

Plans every point of the sweep config not complete yet in ``--workers`` processes (spawned, one torch
thread each; or on a Ray cluster with ``--backend ray``), with a progress bar on stderr, one run folder
per point under ``OUT/runs/``, and writes the table ``OUT/table.parquet`` / ``OUT/table.csv``. Interrupted
and restarted, it skips the points already complete. See docs/sweeps.md and ``sydebo.sweep``.
Exit status: 0 when every point is solved, 1 when some are not (their errors are in the table),
2 for a bad config or arguments, 130 / 143 when interrupted by SIGINT (Ctrl-C) / SIGTERM: the workers
stop at once, the points complete so far are kept, and the same command resumes.
"""

from __future__ import annotations

import sys
from pathlib import Path

from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from sydebo.cli import ArgumentParser, checked, print_error  # noqa: E402
from sydebo.errors import SydeboError  # noqa: E402
from sydebo.records import Interrupted, stop_on_signals  # noqa: E402
from sydebo.sweep import BACKENDS, SweepConfig, pending_points, run_sweep  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="sweep", description=__doc__.split("\n")[0])
    parser.add_argument("config", help="sweep config YAML (experiments/configs/)")
    parser.add_argument("--workers", type=checked(int, "at_least_one"), default=2,
                        help="parallel worker processes (default 2)")
    parser.add_argument("--out", help="output folder (default: the config's 'out')")
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="local processes (default) or a Ray cluster")
    parser.add_argument("--address", help="the Ray cluster's address, e.g. HEAD_NODE:6379, or auto "
                        "(default: start a local one of --workers CPUs)")
    parser.add_argument("--retry-failed", action="store_true", help="run the points recorded with status 'error' again")
    args = parser.parse_args(argv)
    try:
        with stop_on_signals():
            return sweep(args)
    except Interrupted as stop:
        print(f"sweep: {stop}; the points complete so far are kept: run the same command to resume", file=sys.stderr)
        return stop.exit_status


def sweep(args: argparse.Namespace) -> int:
    """The sweep of the parsed arguments: its table on stdout, the exit status (module docstring)."""
    try:
        config = SweepConfig.load(args.config)
        total = len(config.points())
        pending = len(pending_points(config, args.out, args.retry_failed))
        out = Path(args.out or config.out)
        with tqdm(total=total, initial=total - pending, desc=config.name, unit=" points", file=sys.stderr,
                  dynamic_ncols=True) as bar:
            def progress(row: dict) -> None:
                bar.update(1)
                if row["status"] != "solved":
                    bar.write(f"{row['name']}: {row['status']}: {row['error'].splitlines()[0] if row['error'] else ''}",
                              file=sys.stderr)

            table = run_sweep(config, workers=args.workers, out=args.out, backend=args.backend, address=args.address,
                              retry_failed=args.retry_failed, progress=progress)
    except SydeboError as error:
        print_error("sweep", error)
        return 2
    columns = ["name", "status", "n_actions", "total_cost", "nodes_expanded", "to_calls", "time_total"]
    print(table[columns].to_string(index=False))
    print(f"{total} points ({total - pending} already complete), {int(table['solved'].sum())} solved; "
          f"table written to {(out / 'table.parquet').resolve()}")
    return 0 if table["solved"].all() else 1


if __name__ == "__main__":
    sys.exit(main())
