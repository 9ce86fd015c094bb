"""``plan-pass``: the command line. It parses, calls one library function, writes, exits.

Exit codes: 0 done, 1 bad input (the message names the value and what was expected), 2 usage.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import orbit

from .passlist import PassListRequest, list_passes


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="plan-pass", description=(
        "Predict satellite passes over a ground station. With no arguments, lists the next 24 h of "
        "passes of the bundled example satellites (CelesTrak, 2023-07-04) over FER Zagreb."))
    p.add_argument("--list", action="store_true", help="list upcoming passes (the default action for now)")
    p.add_argument("--json", action="store_true", help="print the pass list as a JSON array")
    p.add_argument("--elements", type=Path, metavar="FILE",
                   help="TLE (2/3-line), OMM (.json/.xml/.kvn/.csv) or classical-elements .toml; "
                        "default: the bundled example")
    p.add_argument("--satellite", action="append", default=[], metavar="NAME|NORAD",
                   help="select a satellite by name or NORAD number (repeatable; default: all in the file)")
    p.add_argument("--station", default="fer-zagreb",
                   help=f"preset ({', '.join(orbit.PRESET_STATIONS)}) or LAT,LON[,HEIGHT_M] (default fer-zagreb)")
    p.add_argument("--start", metavar="ISO-8601", help="window start, UTC (default: now; the bundled example: its epoch)")
    p.add_argument("--hours", type=float, default=24.0, help="window length in hours (default 24)")
    p.add_argument("--min-elevation", type=float, default=0.0, metavar="DEG",
                   help="minimum elevation in degrees (default 0)")
    p.add_argument("--skip-bad", action="store_true", help="load the good entries of a file that has bad ones")
    p.add_argument("--dut1", type=float, default=0.0, metavar="S", help="UT1-UTC in seconds (default 0)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        req = PassListRequest(elements=args.elements, satellites=tuple(args.satellite), station=args.station,
                              start=args.start, hours=args.hours, min_elevation_deg=args.min_elevation,
                              skip_bad=args.skip_bad, dut1_s=args.dut1)
        result = list_passes(req, progress=_progress_bar())
    except (orbit.ElementsError, ValueError, KeyError, FileNotFoundError, TypeError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"plan-pass: error: {msg}", file=sys.stderr)
        return 1
    for problem in result.problems:
        print(f"plan-pass: skipped bad entry: {problem}", file=sys.stderr)
    for note in result.notes:
        print(f"plan-pass: warning: {note}", file=sys.stderr)
    if args.json:
        json.dump([p.summary() for p in result.passes], sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(format_table(result))
    return 0


def _progress_bar():
    if not sys.stderr.isatty():
        return None
    from tqdm import tqdm
    bar = {}

    def update(done, total):
        if total < 2048:
            return
        if "bar" not in bar:
            bar["bar"] = tqdm(total=total, unit="sat", desc="pass search", file=sys.stderr, leave=False)
        bar["bar"].update(done - bar["bar"].n)
        if done >= total:
            bar["bar"].close()
    return update


def format_table(result) -> str:
    st = result.station
    head = (f"Passes over {st.name} ({st.latitude_deg:.4f} N, {st.longitude_deg:.4f} E, {st.height_m:.0f} m) "
            f"from {orbit.isoformat(result.start_s, 0)} to {orbit.isoformat(result.end_s, 0)}, "
            f"{len(result.passes)} found\n")
    cols = f"{'satellite':<24} {'norad':>6}  {'AOS (UTC)':<21} {'TCA (UTC)':<21} {'LOS (UTC)':<21} " \
           f"{'dur s':>6} {'max el':>7} {'AOS az':>7} {'LOS az':>7}\n"
    rows = []
    for p in result.passes:
        mark = ("<" if p.starts_in_progress else " ") + (">" if p.ends_in_progress else " ")
        rows.append(f"{p.satellite.name[:24]:<24} {p.satellite.norad_id or '':>6}  {orbit.isoformat(p.aos_s, 1):<21} "
                    f"{orbit.isoformat(p.tca_s, 1):<21} {orbit.isoformat(p.los_s, 1):<21} {p.duration_s:6.0f} "
                    f"{p.max_elevation_deg:7.2f} {p.aos_azimuth_deg:7.2f} {p.los_azimuth_deg:7.2f}{mark}\n")
    foot = "(< already up at the window start, > still up at its end)\n" if any(
        p.starts_in_progress or p.ends_in_progress for p in result.passes) else ""
    return head + cols + "".join(rows) + foot


if __name__ == "__main__":
    raise SystemExit(main())
