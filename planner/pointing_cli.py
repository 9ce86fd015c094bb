"""``fit-pointing``: the command line. It parses, calls ``planner.pointing_fit``, writes, exits.

``fit-pointing OFFSETS.csv --mount M`` fits the mount's pointing terms to the measured offsets
(the CSV's columns: ``planner.pointing_fit``) and prints the ``[pointing_model]`` table to paste
into the mount file, with each term's 1-sigma uncertainty and the correlation matrix as comments.

Exit codes: 0 fitted, 1 bad input or a fit the rows cannot support (the message names the
value or the terms), 2 usage.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from . import cliargs
from .errors import LimitError, MountFileError, PointingFitError
from .limits import load_mount, preset_names
from .pointing import TERMS
from .pointing_fit import MAX_CORRELATION, fit_pointing, read_offsets

_log = logging.getLogger("planner.pointing_cli")   # the console lines (start_logging: -v, -q); named, as python -m makes __name__ "__main__"
EXIT_CODES = {0: "fitted: the [pointing_model] table is printed (and written with --out)",
              1: "bad input, or a fit the rows cannot support (the message names the value or the terms)",
              2: "usage (an unknown option or a missing value)"}


def _parser() -> cliargs.ArgumentParser:
    p = cliargs.ArgumentParser(prog="fit-pointing", exit_codes=EXIT_CODES, description=(
        "Fit a mount's pointing model (index errors, axis tilts, non-perpendicularity, collimation, sag) by "
        "least squares to measured pointing offsets, and print the [pointing_model] table for the mount file "
        "with each term's 1-sigma uncertainty and the correlations. OFFSETS.csv columns: the joint angles "
        "(azimuth_deg,elevation_deg for AZ/EL; x_deg,y_deg for X/Y; azimuth_deg,x_deg,y_deg for AZ/X/Y) or "
        "time_utc with --setpoints, and the offsets on the sky along the two moving axes "
        "(offset_azimuth_deg,offset_elevation_deg: cross-elevation and elevation; offset_x_deg,offset_y_deg): "
        "where the beam really pointed minus where the mount without a model says it points."))
    p.add_argument("offsets", type=Path, metavar="OFFSETS.csv", help="the measured offsets (see above)")
    p.add_argument("--mount", required=True, metavar="PRESET|FILE.toml",
                   help=f"mount preset ({', '.join(preset_names())}) or a mount TOML file; its own "
                        f"[pointing_model], if any, is not used: the offsets are against the plain kinematics")
    p.add_argument("--terms", default=None, metavar="T1,T2,...",
                   help="the terms to fit (default all of the mount type's: AZ/EL " + ",".join(TERMS["azel"])
                        + "; X/Y " + ",".join(TERMS["xy"]) + "; AZ/X/Y " + ",".join(TERMS["azxy"]) + ")")
    p.add_argument("--setpoints", type=Path, default=None, metavar="FILE.setpoints.csv",
                   help="the setpoint file that was flown, for offset rows given by time_utc")
    p.add_argument("--max-correlation", type=float, default=MAX_CORRELATION, metavar="R",
                   help=f"refuse a fit where two terms correlate beyond +-R (default {MAX_CORRELATION})")
    p.add_argument("--out", type=Path, default=None, metavar="FILE.toml", help="also write the table to this file")
    return p


@cliargs.pipe_safe
def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    cliargs.start_logging("fit-pointing", args.verbosity)
    try:
        mount = load_mount(args.mount)
        terms = None if args.terms is None else [t.strip() for t in args.terms.split(",") if t.strip()]
        rows = read_offsets(args.offsets, mount, args.setpoints)
        fit = fit_pointing(mount, rows.q_deg, rows.offset_deg, terms, max_correlation=args.max_correlation)
    except (PointingFitError, MountFileError, LimitError, ValueError, FileNotFoundError) as exc:
        _log.error("error: %s", exc)
        return 1
    text = fit.toml([f"fit-pointing {args.offsets} --mount {args.mount}"
                     + (f" --terms {','.join(fit.terms)}" if terms else "")])
    sys.stdout.write(text)
    if args.out is not None:
        args.out.write_text(text)
        _log.info("wrote %s", args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
