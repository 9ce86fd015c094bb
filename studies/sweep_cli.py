"""``sweep-passes``: run a sweep from a TOML config, write the pass rows (Parquet), the cell CSV, the
heat maps, the decision figure and a summary."""

from __future__ import annotations

import logging
from pathlib import Path

try:
    from planner._ours import check_command
except ModuleNotFoundError as exc:      # a planner without our planner/_ours.py: another project's
    if exc.name != "planner._ours":
        raise
    raise SystemExit("sweep-passes: error: keyhole-planner: the package 'planner' that Python imports is not "
                     "keyhole-planner's (it has no planner._ours); see the README, 'Package names'") from None

check_command("sweep-passes", "orbit", "planner", "hardware", "studies")    # before they are used: another project's would fail obscurely

from planner.cliargs import ArgumentParser, pipe_safe, show_progress, start_logging

from .sweep import SweepConfig, follower_note, heatmaps, load_config, run_sweep, summary

_log = logging.getLogger("studies.sweep_cli")   # the console lines (start_logging: -v, -q); named, as python -m makes __name__ "__main__"


@pipe_safe
def main(argv: list[str] | None = None) -> int:
    ap = ArgumentParser(prog="sweep-passes", description="Sweep beta, rotator rate and mount over passes.",
                        exit_codes={0: "done", 1: "bad input (config, resume mismatch)", 2: "usage",
                                    130: "interrupted (Ctrl-C): the finished cells are kept, run again to resume"})
    ap.add_argument("--config", type=Path, help="TOML with SweepConfig keys (default: the built-in small grid)")
    ap.add_argument("--out", type=Path, default=Path("out/sweep"), help="output folder (default out/sweep)")
    ap.add_argument("--workers", type=int, default=None, help="local processes (default: all cores)")
    ap.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="run on a Dask cluster")
    ap.add_argument("--no-resume", action="store_true", help="start over instead of resuming the CSV")
    args = ap.parse_args(argv)
    start_logging("sweep-passes", args.verbosity)
    try:
        cfg = load_config(args.config) if args.config else SweepConfig()
    except (ValueError, OSError) as exc:
        _log.error("error: %s", exc)
        return 1
    out_csv = args.out / "sweep.csv"
    try:
        rows = run_sweep(cfg, out_csv, workers=args.workers, scheduler=args.scheduler,
                         resume=not args.no_resume, progress=show_progress())
    except ValueError as exc:
        _log.error("error: %s", exc)
        return 1
    except KeyboardInterrupt:
        _log.error("interrupted; the finished units are in %s and the finished cells in %s: run the same "
                   "command again to resume", args.out / "passes", out_csv)
        return 130
    figs = heatmaps(rows, args.out, cfg.tolerance_deg, cfg.rate_hz)
    print(summary(rows))
    if rows:
        print(follower_note(cfg.rate_hz, cfg.tolerance_deg))
    print(f"wrote {out_csv} ({len(rows)} cells), {args.out / 'passes'} (one Parquet row per pass and cell)"
          + "".join(f", {f}" for f in figs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
