"""``plan-pass``: the command line. It parses, calls one library function, writes, exits.

With no arguments it plans the first pass of the bundled example (within 7 days of its epoch)
that needs reshaping for the default mount, writes its setpoints, metadata and figure to
``out/`` and prints a summary. ``--list`` lists passes instead.

Exit codes: 0 done, 1 bad input or no plan possible (the message names the value and what was
expected), 2 usage, 3 (``EXIT_BASELINE_SHIPPED``) the files are written but hold a baseline instead
of an optimised plan (the optimiser failed or did worse; the summary's ``status`` starts with
"baseline-shipped", ``shipped`` names the baseline and ``status_reason`` says why).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Callable

from ._ours import check_command

check_command("plan-pass", "orbit", "planner")      # before they are used: another project's would fail obscurely

import orbit  # noqa: E402

from . import cliargs  # noqa: E402
from .errors import LimitError, MountFileError
from .export import export_formats, pass_list_csv, pass_list_rows
from .job import DEFAULT_MOUNT, PlanRequest, run_plan, write_outputs
from .limits import load_mount, preset_names
from .options import OBJECTIVES
from .passlist import PassList, PassListRequest, list_passes
from .plan import PlanOptions

_log = logging.getLogger("planner.cli")   # the console lines (start_logging: -v, -q); named, as python -m makes __name__ "__main__"
EXIT_BASELINE_SHIPPED = 3
EXIT_CODES = {0: "done", 1: "bad input or no plan possible (the message names the value and what was expected)",
              2: "usage (an unknown option or a missing value)",
              EXIT_BASELINE_SHIPPED: "files written, but they hold a baseline instead of an optimised plan "
                                     "(the solver failed, the limits failed, or the plan was worse; the summary says why)"}


def _dut1(text: str) -> float:
    """--dut1: UT1-UTC in seconds; the IERS keeps |UT1-UTC| below 0.9 s (a larger value is a
    mistake: a TAI-UTC or GPS-UTC offset, or milliseconds)."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not abs(x) <= 0.9:
        raise argparse.ArgumentTypeError(f"{text} s is outside -0.9..0.9 s (UT1-UTC, which the IERS keeps within "
                                         f"0.9 s of UTC)")
    return x


def _elevation(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = float("nan")
    if not -90.0 <= x <= 90.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not an elevation in -90..90 deg")
    return x


def _parser() -> argparse.ArgumentParser:
    p = cliargs.ArgumentParser(prog="plan-pass", exit_codes=EXIT_CODES, description=(
        "Plan a satellite pass through a mount's keyhole, or list passes. With no arguments: the first "
        "pass of the bundled example satellites (CelesTrak, 2023-07-04) over FER Zagreb that needs reshaping "
        f"for the {DEFAULT_MOUNT} mount."))
    p.add_argument("--list", action="store_true", help="list upcoming passes instead of planning one")
    shape = p.add_mutually_exclusive_group()
    shape.add_argument("--csv", action="store_true", help="print the pass list as CSV (with --list)")
    shape.add_argument("--json", action="store_true", help="print the pass list or the plan summary as JSON")
    cliargs.add_elements_arguments(p)
    p.add_argument("--satellite", action="append", default=[], metavar="NAME|NORAD",
                   help="select a satellite by name or NORAD number (repeatable; default: all in the file)")
    cliargs.add_station_argument(p)
    p.add_argument("--start", metavar="ISO-8601", help="window start, UTC (default: now; the bundled example: its epoch)")
    p.add_argument("--hours", type=float, default=None,
                   help="window length in hours (default 24 for --list, 168 when planning)")
    p.add_argument("--min-elevation", type=float, default=0.0, metavar="DEG",
                   help="the elevation mask in degrees (default 0): AOS and LOS are where a pass crosses it, "
                        "so a pass is trimmed to its part above DEG, and one that never reaches DEG is not "
                        "found; to keep only high passes whole, use --min-max-elevation")
    p.add_argument("--min-max-elevation", type=_elevation, default=None, metavar="DEG",
                   help="keep only the passes that culminate at least DEG high (their maximum elevation; "
                        "a filter: AOS and LOS stay where --min-elevation puts them)")
    p.add_argument("--skip-bad", action="store_true", help="load the good entries of a file that has bad ones")
    p.add_argument("--dut1", type=_dut1, default=0.0, metavar="S",
                   help="UT1-UTC in seconds, within +-0.9 (the IERS keeps it there; default 0)")
    p.add_argument("--mount", default=None, metavar="PRESET|FILE.toml",
                   help=f"mount preset ({', '.join(preset_names())}) or a mount TOML file (default {DEFAULT_MOUNT}); "
                        f"with --list, each pass is marked with whether it crosses this mount's keyhole")
    p.add_argument("--pass", dest="pass_selector", default="keyhole", metavar="keyhole|next|INDEX|AOS-ISO",
                   help="which pass to plan (default keyhole: the first that needs reshaping; INDEX counts "
                        "from 0, a negative one from the last, -1 the last)")
    p.add_argument("--rate", type=float, default=10.0, metavar="HZ", help="setpoint rate (default 10 Hz)")
    p.add_argument("--solver", choices=("casadi", "convex"), default="casadi",
                   help="casadi (exact, warm-started from convex; default) or convex (SCP only, faster)")
    p.add_argument("--knot-spacing", type=float, default=1.0, metavar="S", help="optimiser knot spacing (default 1 s)")
    p.add_argument("--objective", choices=OBJECTIVES, default="max-then-time",
                   help="max-then-time (default): least worst pointing error, then least time above the "
                        "tolerance within 1 %% of it; max: the worst error alone; loss: the mean pointing loss")
    p.add_argument("--link", choices=("souza-2012", "fersat-x"), default=None,
                   help="add the link margin along the pass (plan and baselines) to the summary")
    p.add_argument("--best-time", action="store_true",
                   help="also search the least time above the tolerance reachable at the plan's worst error "
                        "(an independent IPOPT search over several paths and first guesses, each announced on "
                        "stderr as it starts and ends; adds minutes: on the default pass 6 searches of 0.3-2 min, "
                        "2.5-4.5 min of CPU, 3.5-9.5 min measured on a shared 2-core machine)")
    p.add_argument("--scan", default=None, metavar="conical|lissajous[:RADIUS_DEG[:PERIOD_S]]",
                   help="plan with a scan superposed (closed-loop tracking, issue 24): the plan leaves room for "
                        "its joint rate, acceleration and jerk, and the scan pauses where the plan needs an axis "
                        "whole (the summary says where); RADIUS_DEG defaults to a 0.2 dB scan loss on the beam of "
                        "--link (fersat-x without it: 0.138 deg), PERIOD_S to 4 s")
    p.add_argument("--time-offset", default=None, metavar="S|FILE",
                   help="plan on the elements shifted along track by S seconds (positive: the satellite ahead of "
                        "its elements), or by the last converged along-track estimate of a closed loop's "
                        "<stem>.corrections.csv; written in the summary and the sidecar")
    p.add_argument("--park", default=None, metavar="A,B[,C]",
                   help="where the mount starts the pre-positioning slew (joint angles; default: a park "
                        "at azimuth 0, elevation 90, X/Y 0,0)")
    p.add_argument("--out", type=Path, default=Path("out"), metavar="DIR", help="output folder (default out/)")
    p.add_argument("--format", action="append", default=None, metavar="csv|tdm|program-track",
                   help="planned pointing files to write (repeatable or comma-separated; default csv): csv (the "
                        "setpoints + .plan.json that track-pass reads), tdm (CCSDS TDM, KVN), program-track "
                        "(UTC az el per line at the setpoint rate)")
    p.add_argument("--no-figure", action="store_true",
                   help="do not draw the plan's PNG (saves the figure's time, about 1 s, and matplotlib's import)")
    return p


@cliargs.pipe_safe
def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    cliargs.start_logging("plan-pass", args.verbosity)
    if args.csv and not args.list:
        parser.error("--csv prints the pass list: use it with --list (a plan's files are chosen with --format)")
    try:
        if args.list:
            return _list(args)
        return _plan(args)
    except (orbit.ElementsError, MountFileError, LimitError, ValueError, KeyError, FileNotFoundError,
            TypeError, orbit.FetchError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        _log.error("error: %s", msg)
        return 1


def _list(args: argparse.Namespace) -> int:
    req = PassListRequest(elements=cliargs.resolve_elements(args, "plan-pass"), satellites=tuple(args.satellite),
                          station=args.station, start=args.start, hours=24.0 if args.hours is None else args.hours,
                          min_elevation_deg=args.min_elevation, min_max_elevation_deg=args.min_max_elevation,
                          skip_bad=args.skip_bad, dut1_s=args.dut1,
                          max_age_days=args.max_age_days, allow_stale=args.allow_stale)
    mount = load_mount(args.mount) if args.mount is not None else None
    result = list_passes(req, progress=_progress_bar("pass search", 2048), mount=mount,
                         keyhole_progress=_progress_bar("keyhole check", 200))
    for problem in result.problems:
        _log.warning("skipped bad entry: %s", problem)
    for note in result.notes:
        _log.warning("warning: %s", note)
    if args.json:
        json.dump(pass_list_rows(result.passes, result.keyhole), sys.stdout, indent=1)
        sys.stdout.write("\n")
    elif args.csv:
        sys.stdout.write(pass_list_csv(result.passes, result.keyhole))
    else:
        sys.stdout.write(format_table(result))
    return 0


def plan_request(args: argparse.Namespace) -> PlanRequest:
    park = None
    if args.park is not None:
        try:
            park = tuple(float(x) for x in args.park.split(","))
        except ValueError:
            raise ValueError(f"--park {args.park!r}: expected the joint angles as 'A,B[,C]' in degrees") from None
    scan, scan_link = None, None
    if args.scan is not None:
        from hardware.link import LINK_PRESETS

        from .scan import scan_from_spec
        scan_link = args.link or "fersat-x"
        scan = scan_from_spec(args.scan, LINK_PRESETS[scan_link].beamwidth_deg)
    time_offset = None
    if args.time_offset is not None:
        from .corrections import parse_time_offset, time_offset_from_file
        parsed = parse_time_offset(args.time_offset)
        time_offset = parsed if not isinstance(parsed, Path) else time_offset_from_file(parsed)
    options = PlanOptions(knot_spacing_s=args.knot_spacing, rate_hz=args.rate, solver=args.solver,
                          objective=args.objective, park_deg=park, scan=scan)
    return PlanRequest(elements=cliargs.resolve_elements(args, "plan-pass"), satellites=tuple(args.satellite),
                       station=args.station, start=args.start, hours=168.0 if args.hours is None else args.hours,
                       min_elevation_deg=args.min_elevation, min_max_elevation_deg=args.min_max_elevation,
                       mount=args.mount or DEFAULT_MOUNT, pass_selector=args.pass_selector,
                       options=options, skip_bad=args.skip_bad, dut1_s=args.dut1, link=args.link,
                       max_age_days=args.max_age_days, allow_stale=args.allow_stale,
                       best_time=args.best_time, time_offset=time_offset, scan_link=scan_link)


def check_out_folder(out: Path) -> None:
    """Refuse an ``--out`` that cannot be a folder (it, or the nearest existing folder above it, is
    a file) before the planning, not with mkdir's traceback after it."""
    here = Path(out)
    while not here.exists() and here != here.parent:
        here = here.parent
    if here.exists() and not here.is_dir():
        where = "is a file" if here == Path(out) else f"is under {str(here)!r}, which is a file"
        raise ValueError(f"--out {str(out)!r} {where}, expected a folder (the plan's files are written into it)")


def _plan(args: argparse.Namespace) -> int:
    formats = export_formats(args.format)          # refused before the planning, not after it
    check_out_folder(args.out)
    req = plan_request(args)
    if not args.json:
        _log.info("searching passes and planning (a few seconds%s)...",
                  "; then --best-time: minutes" if args.best_time else "")
    job = run_plan(req, progress=_progress_bar("keyhole check", 50))
    if args.best_time:              # minutes: say what it searches while it does (stderr, not the JSON)
        job.best_time(progress=lambda line: _log.info("--best-time: %s", line))
    files = write_outputs(job, args.out, formats, figure=not args.no_figure)
    for note in job.notes:
        _log.info("note: %s", note)
    summary = dict(job.summary(), files=[str(f) for f in files])
    if args.json:
        json.dump(summary, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(format_summary(summary))
    if job.plan.shipped != "plan":
        _log.warning("warning: %s: the %s baseline is shipped (%s)", job.plan.status, job.plan.shipped,
                     job.plan.status_reason)
        return EXIT_BASELINE_SHIPPED
    return 0


def _progress_bar(desc: str, min_total: int) -> Callable[[int, int], None] | None:
    if not cliargs.show_progress():
        return None
    from tqdm import tqdm
    bar: dict[str, tqdm] = {}

    def update(done: int, total: int) -> None:
        if total < min_total:
            return
        if "bar" not in bar:
            bar["bar"] = tqdm(total=total, desc=desc, file=sys.stderr, leave=False)
        bar["bar"].update(done - bar["bar"].n)
        if done >= total:
            bar["bar"].close()
    return update


BASELINE_LEGEND = {
    "follower": "a perfect servo chasing the plain reference within the limits (program track)",
    "gpredict": "Gpredict's rotator control: a new target each 1 s when 5 deg off, full-rate slews",
    "satnogs-flip": "SatNOGS's rule: the whole pass on the flipped branch, followed",
}


def _seconds_between(a_utc: str, b_utc: str) -> float:
    from datetime import datetime
    a, b = (datetime.fromisoformat(x.replace("Z", "+00:00")) for x in (a_utc, b_utc))
    return (b - a).total_seconds()


def _motion_line(s: dict) -> str:
    pre_s = s.get("pre_roll_s", _seconds_between(s["motion_start_utc"], s["aos"]))
    post_s = s.get("braking_s", _seconds_between(s["los"], s["motion_end_utc"]))
    first = ("the pre-position command" if s.get("solver") == "on-off schedule"
             else "pre-roll") + f" {pre_s:.1f} s before AOS"
    parts = [first + ("" if s.get("solver") == "on-off schedule" else " (running start from rest at the first setpoint)")
             if pre_s > 0.05 else "from rest at AOS",
             f"braking {post_s:.1f} s after LOS" if post_s > 0.05 else "at rest at LOS"]
    return (f"  motion {s['motion_start_utc']} to {s['motion_end_utc']} ({', '.join(parts)}); "
            f"shipped: {s['shipped']}")


def _solver_line(s: dict) -> str:
    by: dict[str, int] = {}
    for w in s["windows"]:
        by[w["solver"]] = by.get(w["solver"], 0) + 1
    shipped = (" (windows shipped from " + ", ".join(f"{k} {n}" for k, n in sorted(by.items())) + ")") if by else ""
    return (f"  solver {s['solver']}{shipped}, objective {s['objective']}: {s['status']}, planned in "
            f"{s['solve_time_s']:.2f} s (the plan alone: its baselines in, the pass search, files and figure not), "
            f"{len(s['windows'])} window(s)" + (" at " if s["windows"] else "")
            + ", ".join(f"{w['start_s']:.0f}..{w['end_s']:.0f} s" for w in s["windows"])
            + (" from AOS" if s["windows"] else ""))


def _refraction_line(r: dict) -> str:
    """'  refraction itu-r-p834: +0.726 deg at AOS, ...; AOS 12.3 s earlier, LOS 12.4 s later than geometric'."""
    shifts = f"{r['aos_shift_deg']:+.3f} deg at AOS, {r['tca_shift_deg']:+.3f} at TCA, {r['los_shift_deg']:+.3f} at LOS"
    if r.get("aos_earlier_s") is None:
        times = "the pass does not rise above the minimum elevation geometrically: refraction alone lifts it"
    else:
        times = (f"AOS {r['aos_earlier_s']:.1f} s earlier, LOS {r['los_later_s']:.1f} s later than the "
                 f"geometric ones")
    return f"  refraction {r['model']}: {shifts} (the targets are apparent; {r['conditions']}); {times}"


def format_summary(s: dict) -> str:
    lines = [f"{s['satellite']} ({s['norad_id']}) over {s['station']}: AOS {s['aos']}  TCA {s['tca']}  LOS {s['los']}",
             f"  max elevation {s['max_elevation_deg']:.2f} deg; mount {s['mount']}; strategy: {s['strategy']}",
             f"  pre-position: slew {s['preposition']['duration_s']:.1f} s from {s['preposition']['from_deg']}, "
             f"start {s['preposition']['start_utc']}, on target {s['preposition']['on_target_utc']}",
             _motion_line(s),
             _solver_line(s),
             f"  {'':16} {'max error deg':>14} {'time > ' + str(s['plan']['tolerance_deg']) + ' deg, s':>18}"
             + (f" {'motor starts':>13}" if "motor_starts" in s["plan"] else "")]
    for name, m in [("plan", s["plan"])] + list(s["baselines"].items()):
        lines.append(f"  {name:16} {m['max_error_deg']:14.4f} {m['time_above_tolerance_s']:18.1f}"
                     + (f" {m['motor_starts']:13d}" if "motor_starts" in m else ""))
    best = s.get("best_time_above_tolerance") or {}
    if best.get("time_s") is not None:
        lines.append(f"  {'best reachable':16} {best['at_max_error_deg']:14.4f} {best['time_s']:18.1f}   "
                     f"(least time found at the plan's worst error, --best-time: {best['found_by']})")
    lines += [f"  ({name}: {BASELINE_LEGEND[name]})" for name in s["baselines"] if name in BASELINE_LEGEND]
    if "time_offset" in s:
        to = s["time_offset"]
        sigma = f" +- {to['sigma_s']:.3f}" if to.get("sigma_s") is not None else ""
        lines.append(f"  time offset {to['along_track_s']:+.3f}{sigma} s along track ({to['source']}): planned where "
                     f"the elements put the satellite that much later")
        if to.get("cross_track_km_not_applied") is not None:
            lines.append(f"    (the file's cross-track estimate, {to['cross_track_km_not_applied']:+.3f} km, is not "
                         f"applied: a plan shifts the elements along track only)")
    if "scan" in s:
        sc = s["scan"]
        loss = sc.get("loss")
        lost = (f"; loss {loss['radius_loss_db']:.3f} dB at its radius (mean {loss['mean_db']:.3f}, worst "
                f"{loss['max_db']:.3f}) on the {loss['link']} beam of {loss['beamwidth_deg']:.2f} deg" if loss else "")
        sm = sc["sum_margin"]
        lines.append(f"  scan {sc['summary']}{lost}; plan + scan leave {100 * sm['margin']:.1f} % of the tightest "
                     f"limit where it runs ({sm['axis']} {sm['kind']})")
        lines += [f"    {line}" for line in sc["pause_lines"]]
    if "refraction" in s:
        lines.append(_refraction_line(s["refraction"]))
    if "pointing_model" in s:
        terms = ", ".join(f"{k.removesuffix('_deg').upper()} {v:+.4f}" for k, v in s["pointing_model"].items())
        lines.append(f"  pointing model {terms} deg: the setpoints are the joint angles that point the real beam "
                     f"(planned with these terms)")
    if "link" in s:
        lk = s["link"]
        lines.append(f"  link {lk['name']} (beam {lk['beamwidth_deg']:.2f} deg): "
                     + "; ".join(f"{k} min margin {v['min_margin_db']:.2f} dB, {v['seconds_below_rate']:.0f} s below rate"
                                 for k, v in lk.items() if isinstance(v, dict)))
    lines += [f"  wrote {f}" for f in s.get("files", [])]
    return "\n".join(lines) + "\n"


def format_table(result: PassList) -> str:
    st = result.station
    head = (f"Passes over {st.name} ({st.position_text()}) "
            f"from {orbit.isoformat(result.start_s, 0)} to {orbit.isoformat(result.end_s, 0)}, "
            f"{len(result.passes)} found")
    marks = result.keyhole
    if marks is not None:
        head += (f"; keyhole on {result.mount_name}: {marks.count('yes')} cross it"
                 + (f", {marks.count('unfit')} outside its travel" if "unfit" in marks else ""))
    cols = f"{'satellite':<24} {'norad':>6}  {'AOS (UTC)':<22} {'TCA (UTC)':<22} {'LOS (UTC)':<22} " \
           f"{'dur s':>6} {'max el':>7} {'AOS az':>7} {'LOS az':>7}" + ("  keyhole" if marks is not None else "")
    rows = []
    for k, p in enumerate(result.passes):
        mark = ("<" if p.starts_in_progress else " ") + (">" if p.ends_in_progress else " ")
        rows.append(f"{p.satellite.name[:24]:<24} {p.satellite.norad_id or '':>6}  {orbit.isoformat(p.aos_s, 1):<22} "
                    f"{orbit.isoformat(p.tca_s, 1):<22} {orbit.isoformat(p.los_s, 1):<22} {p.duration_s:6.0f} "
                    f"{p.max_elevation_deg:7.2f} {p.aos_azimuth_deg:7.2f} {p.los_azimuth_deg:7.2f}{mark}"
                    + (f" {marks[k]:>7}" if marks is not None else "") + "\n")
    foot = "(< already up at the window start, > still up at its end)\n" if any(
        p.starts_in_progress or p.ends_in_progress for p in result.passes) else ""
    if marks is not None:
        foot += ("(keyhole yes: no branch or turn of the plain reference stays within the mount's limits, "
                 "plan-pass --pass AOS reshapes it; unfit: the mount's travel cannot hold it)\n")
    return head + "\n" + cols + "\n" + "".join(rows) + foot


if __name__ == "__main__":
    raise SystemExit(main())
