"""``track-pass``: stream a plan-pass setpoint file to a rotator (or send an on-off controller's
command schedule at its times, reading back every command interval and counting motor starts).
It parses, reads and checks the file (before the rotator is opened), opens the rotator, runs one
``TrackSession`` (its checks before motion, then the run), prints the budget before it starts and
the measured truth at the end, and exits with the session's code (``session.EXIT_CODES``, listed in ``--help``)."""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Callable, Literal, NoReturn, Sequence, TypedDict

import numpy as np
from numpy.typing import ArrayLike

try:
    from planner._ours import check_command
except ModuleNotFoundError as exc:      # a planner without our planner/_ours.py: another project's
    if exc.name != "planner._ours":
        raise
    raise SystemExit("track-pass: error: keyhole-planner: the package 'planner' that Python imports is not "
                     "keyhole-planner's (it has no planner._ours); see the README, 'Package names'") from None

check_command("track-pass", "orbit", "planner", "hardware")    # before they are used: another project's would fail obscurely

from planner.cliargs import ArgumentParser, pipe_safe, show_progress, start_logging
from planner.errors import LimitError
from planner.plan import load_solvers

from .checks import FLOAT_OPTIONS, Refused, with_article
from .clocks import RealClock, RehearsalClock, SimClock
from .drivers import ROTATOR_URLS, check_url, open_rotator
from .errors import RotatorError
from .onoff import pass_motor_starts
from .report import check_log_writable, count, log_error, next_free_log, plan_epoch_s
from .session import (
    EXIT_CODES,
    EXIT_HANGUP,
    EXIT_LOST,
    EXIT_REFUSED,
    Terminated,
    TrackOptions,
    TrackSession,
)
from .simulator import OnOffRotatorModel, RotatorModel, SimModel


def _parser() -> argparse.ArgumentParser:
    ap = ArgumentParser(prog="track-pass", description="Track a planned pass with a rotator.", exit_codes=EXIT_CODES)
    ap.add_argument("setpoints", type=Path, nargs="?", default=None,
                    help="a .setpoints.csv written by plan-pass (its .plan.json beside it), or a .schedule.csv (an "
                         "on-off controller's commands, sent at their times); without it, the pass "
                         "is planned on the fly with the plan-pass flags after '--plan'")
    ap.add_argument("--plan", nargs=argparse.REMAINDER, default=None, metavar="PLAN-PASS-FLAGS",
                    help="plan on the fly: the rest of the line are plan-pass flags, so --plan comes last, "
                         "track-pass's own flags before it (e.g. --now 2023-07-05T04:20:00Z --plan --mount "
                         "cgc-type1-xy); a track-pass flag after it is refused, named")
    ap.add_argument("--rotator", default=None,
                    help="; ".join(ROTATOR_URLS) + " (default sim://)")
    ap.add_argument("--mount", default=None, metavar="PRESET|FILE.toml",
                    help="the mount the plan is for, when its .plan.json is missing, or to add a [protocol] table "
                         "(X/Y, AZ/X/Y joints through an az/el protocol); must be the plan's mount type")
    ap.add_argument("--log", type=Path, default=None,
                    help="tracking log CSV (default: next to the setpoints, a new name if one exists); never overwritten")
    ap.add_argument("--now", default=None, metavar="ISO-8601",
                    help="rehearsal: run the clock as if it were this UTC time now (any rotator: real motion, the "
                         "plan's own times)")
    ap.add_argument("--late", action="store_true",
                    help="too late to pre-position: join the pass mid-way from the dish's measured state instead of "
                         "refusing (the recovery every fault takes: a re-plan of the plan at hand with --plan, else "
                         "Ruckig's jerk-limited join onto the file's motion; refused still if that join from rest "
                         "cannot land before LOS). Exit 0 then "
                         "means tracked from the join on; the final line says 'tracked from t=... s to LOS "
                         "(joined late: AOS..t not tracked)', not 'pass tracked'")
    ap.add_argument("--margin", type=float, default=TrackOptions.margin_deg, metavar="DEG",
                    help="tolerance = planned error + driver quantisation + this margin (default %(default)s deg; at most "
                         "10: a wider one no longer tells a dish that follows from one that does not)")
    ap.add_argument("--follow-window", type=float, default=TrackOptions.follow_window_s, metavar="S",
                    help="above tolerance this long stops the run (default %(default)s s; at most 600: longer is most of "
                         "a pass, and a stuck rotator would never stop the run)")
    ap.add_argument("--lead", type=float, default=TrackOptions.lead_s, metavar="S",
                    help="pre-position at least this long before motion starts (default %(default)s s; at most 3600: a "
                         "slew takes minutes at most)")
    ap.add_argument("--speedup", type=float, default=None, metavar="X",
                    help="run in simulated time this many times faster: with sim:// (0: as fast as possible); with "
                         "rotctld:// only together with --now and --anchor, against the simulator's rotctld on the "
                         "same clock (python -m hardware.simulator rotctld --now T --anchor A --speedup X)")
    ap.add_argument("--park", default="own", metavar="own|none|A,B[,C]",
                    help="after Ctrl-C, SIGTERM or SIGHUP, once stopped: 'own' (default) the rotator's own park "
                         "command (rotctld's K: the backend's park; EasyComm II's PARK); GS-232B and Rot2Prog have "
                         "none and are only stopped. 'none': only stop. A,B[,C]: command these joint angles (az,el "
                         "for an az/el mount), refused before motion if outside the mount's or the rotator's travel. "
                         "Not with --serve: the proxy only stops on a signal; parking is the client's (K or P)")
    ap.add_argument("--timeout", type=float, default=None, metavar="S",
                    help="reply timeout in seconds (default 1; at most 60: a rotator slower to reply is gone)")
    ap.add_argument("--anchor", type=float, default=None, metavar="UNIX_S",
                    help="with --now: the wall-clock instant (Unix seconds) --now refers to, so that another "
                         "process (python -m hardware.simulator rotctld --now ... --anchor ...) shares the "
                         "rehearsal time")
    cl = ap.add_argument_group("closed loop", "--signal URL: track the received signal (hardware.closed_loop; "
                                              "docs/guide/closed-loop.md)")
    cl.add_argument("--signal", default=None, metavar="URL",
                    help="the received power: sim://?truth=FILE&along=S&cross=KM&bias=AZ,EL&cn0=DBHZ (the "
                         "simulator's receiver, from the read-backs), udp://127.0.0.1:PORT ('<time> <power dB>' "
                         "lines: an SDR power meter, GNU Radio, python -m hardware.simulator rotctld --signal-to) "
                         "or file://PATH (such lines replayed); the commands are corrected once a second and the "
                         "estimate logged to <stem>.corrections.csv. With --serve: a loop on each drive (its own "
                         "filter and corrections file); udp:// bound once for the proxy's life, sim:// the "
                         "simulator's receiver on each drive's pass, file:// read once and replayed on the clock")
    cl.add_argument("--tracker", choices=("filter", "step", "none"), default=None,
                    help="with --signal: the unscented Kalman filter with a conical scan (default), step-track, "
                         "or none (open loop: the signal is logged only)")
    cl.add_argument("--element-age", type=_element_age, default=None, metavar="DAYS",
                    help="with --signal: the elements' age the filter's prior is for, 0..30 days (default: the "
                         "plan's elements' epoch to AOS)")
    px = ap.add_argument_group("proxy", "--serve [HOST:PORT]: listen as a rotctld for Gpredict / SatNOGS and drive "
                                        "the rotator with planned passes (hardware.proxy; --mount default azel-4dps). "
                                        "--config FILE.toml holds these settings (contrib/proxy.toml; the flags "
                                        "given override it). It serves until stopped: exit 0 SIGTERM (a clean "
                                        "stop for systemd), 130 Ctrl-C (the rotator stopped first); SIGHUP reloads "
                                        "the config and the elements and serves on; 2 refused (stale elements "
                                        "too), 4 rotator unreachable")
    px.add_argument("--serve", metavar="HOST:PORT", nargs="?", const="",
                    help="e.g. 127.0.0.1:4533 (without it: the config's listen, else 127.0.0.1:4533)")
    px.add_argument("--config", type=Path, default=None, metavar="FILE.toml",
                    help="the proxy's settings (keys: listen, rotator, mount, station, elements or elements_url, "
                         "refresh_hours, max_element_age_days, allow_stale, satellite, log, solver, timeout_s, "
                         "allow_remote, stop_on_disconnect, idle_timeout_s, signal, tracker, element_age_days); "
                         "a config must name its station")
    px.add_argument("--elements", type=Path, default=None, help="the satellites to identify (default: bundled)")
    px.add_argument("--fetch", default=None, metavar="URL|GROUP|NORAD",
                    help="fetch the elements at start (an http(s) URL, or a CelesTrak group or NORAD number as "
                         "plan-pass --fetch), stored in the user cache folder; a failed fetch uses the stored copy")
    px.add_argument("--refresh-hours", type=float, default=None, metavar="H",
                    help="with --fetch: fetch again this often while serving (a failed or corrupt download keeps "
                         "the elements in use, logged; at most 720 h, 30 days: elements go stale within days)")
    px.add_argument("--max-age-days", type=float, default=None, metavar="DAYS",
                    help="refuse elements with no epoch within DAYS of now (default 7; the --now clock in a "
                         "rehearsal; at most 365: SGP4 elements a year from their epoch are kilometres off)")
    px.add_argument("--allow-stale", action="store_true", help="serve elements older than --max-age-days anyway")
    px.add_argument("--station", default=None,
                    help="preset or LAT,LON[,HEIGHT_M] or a station file (default fer-zagreb without --config; a "
                         "config must name it)")
    px.add_argument("--satellite", default=None, help="name or NORAD number: skip identification")
    px.add_argument("--allow-remote", action="store_true", help="listen on an address other than loopback")
    px.add_argument("--stop-on-disconnect", action="store_true", help="stop the rotator when the client leaves")
    px.add_argument("--idle-timeout", type=float, default=None, metavar="S",
                    help="a controlling client silent this long (no line at all, p included) loses control to the "
                         f"next client to send a motion command (default {_idle_timeout_default():g} s; at most 86400, a "
                         f"day: longer keeps a silent client in control for good)")
    px.add_argument("--solver", choices=("casadi", "convex"), default=None, help="planner solver (default casadi)")
    return ap


def _idle_timeout_default() -> float:
    from .proxy import ProxyOptions
    return ProxyOptions.idle_timeout_s


# notes the operator has already read (the late start, said at the join) or that the final line
# counts (read-backs not answered, retried commands): not repeated after the run
_NOTES_SAID_ELSEWHERE = ("late start", "no read-back at", "retry after")


_log = logging.getLogger("hardware.cli")   # the console lines (start_logging: -v, -q); named, as python -m makes __name__ "__main__"
_REFUSALS = ("usage:", "refused:", "cannot ")


def _say(text: str, level: int | None = None) -> None:
    """One console line, ``track-pass: text``: an error for a refusal (kept by -q), else a note (INFO)."""
    _log.log(level if level is not None else logging.ERROR if text.startswith(_REFUSALS) else logging.INFO,
             "%s", text)


def check_float_options(args: argparse.Namespace) -> str | None:
    """The first float option that is not finite or out of its range, as a usage message naming
    it, its value and the range it takes (``--margin nan: expected a finite number of degrees >= 0
    and <= 10 (why)``); None when all are good. An option not given (None) is not checked."""
    for opt in FLOAT_OPTIONS:
        v = getattr(args, opt.attribute)
        if v is not None and not opt.takes(v):
            return f"{opt.flag} {v!r}: expected {opt.expected()}"
    return None


class _OpenOptions(TypedDict, total=False):
    """open_rotator's keywords as main chooses them: the simulator's clock and model, or the reply timeout."""

    clock: Callable[[], float]
    model: SimModel
    timeout_s: float


def _element_age(text: str) -> float:
    from .estimate import check_age_days
    try:
        return check_age_days(text, "")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).strip()) from None


@pipe_safe
def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    start_logging("track-pass", args.verbosity)
    bad = check_float_options(args)
    if bad is not None:                 # before anything is opened or moves, --serve or not
        _say(f"usage: {bad}")
        return EXIT_REFUSED
    if args.serve is not None:
        from .service import load_serve_config, serve
        ignored = [flag for flag, given in (
            ("a setpoints file", args.setpoints is not None), ("--plan", args.plan is not None),
            ("--speedup", args.speedup is not None), ("--late", args.late),
            ("--margin", args.margin != TrackOptions.margin_deg),
            ("--follow-window", args.follow_window != TrackOptions.follow_window_s),
            ("--lead", args.lead != TrackOptions.lead_s)) if given]
        if args.park != "own":
            _say(f"usage: --park {args.park} is not available with --serve: the proxy's Ctrl-C, SIGTERM and "
                 f"SIGHUP only stop the rotator, and parking is the client's to ask (its K: the rotator's own "
                 f"park, refused RPRT -11 where it has none; or its P to a park position, as Gpredict does)")
            return EXIT_REFUSED
        if ignored:
            _say(f"usage: --serve does not take {', '.join(ignored)} (the proxy plans the pass it identifies "
                 f"and runs it on the wall clock, or the --now rehearsal clock at 1x)")
            return EXIT_REFUSED
        if args.anchor is not None and args.now is None:
            _say("usage: --anchor goes with --now (the wall-clock instant the rehearsal time refers to)")
            return EXIT_REFUSED
        try:
            cfg = load_serve_config(args.config, serve_overrides(args))
        except (ValueError, FileNotFoundError) as exc:
            _say(f"refused: {exc}")
            return EXIT_REFUSED
        load_solvers()          # before the proxy's real-time loops start (import planner leaves them lazy)
        return serve(cfg)
    proxy_only = [flag for flag, given in (
        ("--config", args.config is not None), ("--fetch", args.fetch is not None),
        ("--refresh-hours", args.refresh_hours is not None), ("--max-age-days", args.max_age_days is not None),
        ("--allow-stale", args.allow_stale), ("--elements", args.elements is not None),
        ("--station", args.station is not None), ("--satellite", args.satellite is not None),
        ("--allow-remote", args.allow_remote), ("--stop-on-disconnect", args.stop_on_disconnect),
        ("--solver", args.solver is not None)) if given]
    if proxy_only:
        _say(f"usage: {', '.join(proxy_only)} {'is' if len(proxy_only) == 1 else 'are'} for --serve (the proxy); "
             f"a setpoint file carries its pass, and --plan takes plan-pass's flags")
        return EXIT_REFUSED
    args.rotator = args.rotator or "sim://"
    args.timeout = 1.0 if args.timeout is None else args.timeout
    from planner.setpoints import read_setpoints, sidecar_path
    # the planner's lazy imports (toppra and the matplotlib it loads, for the slew the checks time)
    # before any clock starts: made in the checks, their 1-3 s delayed a late join computed before
    # them (motion started 42.2 s ago where --now said 40), which then landed late and rejoined
    load_solvers()
    try:
        scheme = check_url(args.rotator)
    except ValueError as exc:
        _say(f"usage: {exc}")
        return EXIT_REFUSED
    # a rehearsal against the simulator's rotctld in its own process may run faster, on the one clock
    # both read (--now T --anchor A --speedup X in both); a real rotator does not speed up
    rehearsed = scheme == "rotctld" and args.now is not None and args.anchor is not None
    if args.speedup is not None and scheme != "sim" and not (rehearsed and args.speedup > 0):
        _say("usage: --speedup needs --rotator sim://, or rotctld:// with --now and --anchor and a speed-up > 0 "
             "(a rehearsal against python -m hardware.simulator rotctld run with the same --now, --anchor and "
             "--speedup); a real rotator does not speed up")
        return EXIT_REFUSED
    try:
        park_deg = parse_park(args.park)
    except ValueError as exc:
        _say(f"usage: {exc}")
        return EXIT_REFUSED
    now_s = None
    if args.now is not None:
        import orbit
        try:
            now_s = float(orbit.to_seconds([args.now])[0])
        except ValueError as exc:
            _say(f"usage: --now {exc}")
            return EXIT_REFUSED
    plan_at_hand = None                   # the Plan itself, when planned here: recoveries re-plan it
    if args.setpoints is None:
        if args.plan is None:
            _say("usage: give a setpoint file or --plan [plan-pass flags]")
            return EXIT_REFUSED
        from planner import cli as plan_cli
        from planner.job import run_plan, write_outputs
        plan_parser = plan_cli._parser()
        after = after_plan(ap, plan_parser, args.plan)
        if after:
            _say(f"usage: {', '.join(after)} came after --plan, which takes the rest of the line as plan-pass "
                 f"flags, and plan-pass does not take {'it' if len(after) == 1 else 'them'}: give track-pass's "
                 f"flags before --plan (track-pass {' '.join(f'{f} ...' for f in after)} --plan PLAN-PASS-FLAGS)")
            return EXIT_REFUSED
        pargs = plan_parser.parse_args(args.plan)
        try:
            job = run_plan(plan_cli.plan_request(pargs))
        except (ValueError, LimitError, KeyError, FileNotFoundError) as exc:
            _say(f"cannot plan: {exc}")
            return EXIT_REFUSED
        args.setpoints = write_outputs(job, pargs.out)[0]
        plan_at_hand = job.plan
        _say(f"planned {job.pass_.satellite.name}, AOS {job.summary()['aos']}: {args.setpoints}")
    try:                                  # refused here, before the rotator is opened
        mount = None
        if args.mount is not None:
            from planner.limits import load_mount
            mount = load_mount(args.mount)
            side = sidecar_path(args.setpoints)
            planned = json.loads(side.read_text()).get("mount", {}) if side.is_file() else {}
            if planned and (planned.get("type") != mount.type or list(planned.get("axes", {})) != list(mount.axis_names)):
                raise ValueError(f"{args.setpoints} was planned for {with_article(str(planned.get('type')))} "
                                 f"mount "
                                 f"({planned.get('name')!r}, axes {', '.join(planned.get('axes', {}))}); --mount "
                                 f"{args.mount} is {with_article(mount.type)} mount (axes {', '.join(mount.axis_names)})")
        schedule = None
        if args.setpoints.name.endswith(".schedule.csv"):     # an on-off controller's command schedule
            if args.late:
                raise ValueError("--late joins a setpoint stream; a command schedule is started before AOS")
            from planner.schedule_file import read_schedule

            from .report import CommandSchedule
            commands = read_schedule(args.setpoints, mount)
            table = commands.as_setpoint_table(commands.controller.min_command_interval_s)
            schedule = CommandSchedule(*commands.commands())
        else:
            table = read_setpoints(args.setpoints, mount)
    except (LimitError, ValueError, FileNotFoundError) as exc:
        why = str(exc)
        if "no mount given" in why:
            why = f"{exc}: name it with --mount PRESET|FILE.toml (the mount the plan was made for)"
        _say(f"refused: {why}")
        return EXIT_REFUSED
    default_log = args.setpoints.with_name(args.setpoints.name.replace(".setpoints.csv", ".track.csv"))
    if default_log == args.setpoints:
        default_log = args.setpoints.with_suffix(".track.csv")
    if args.log is not None and args.log.exists():
        _say(f"refused: the log {args.log} exists and is never overwritten; choose another --log")
        return EXIT_REFUSED
    log = args.log or next_free_log(default_log)
    if log != (args.log or default_log):
        _say(f"{default_log.name} exists (an earlier run): logging to {log.name}")
    try:                                  # a log that cannot be written: refused before the rotator is opened
        check_log_writable(log)
    except OSError as exc:
        _say(f"refused: {log_error(log, exc)}; choose another --log")
        return EXIT_REFUSED
    axes = table.mount.axes
    clock: SimClock | RealClock
    model: SimModel
    opener: _OpenOptions
    if args.speedup is not None and scheme != "sim":
        assert now_s is not None
        clock = RehearsalClock(now_s, speedup=args.speedup, anchor_unix_s=args.anchor)
        opener = {"timeout_s": args.timeout}
        _say(f"rehearsal at {args.speedup:g}x against {args.rotator}: the rotator must run on the same clock "
             f"(the simulator's rotctld with --now {args.now} --anchor {args.anchor!r} --speedup {args.speedup:g})")
    elif args.speedup is not None:
        clock = SimClock(now_s if now_s is not None else plan_epoch_s(table) + float(table.t_s[0]) - 10.0,
                         args.speedup if args.speedup > 0 else math.inf)
        if schedule is not None:
            model = OnOffRotatorModel(commands.controller, start_deg=tuple(table.q_deg[0]), clock=clock.now)
        else:
            model = RotatorModel([a.max_rate_deg_s for a in axes], [a.max_accel_deg_s2 for a in axes],
                                 start_deg=tuple(table.q_deg[0]), clock=clock.now,
                                 travel_deg=[(a.min_deg, a.max_deg) for a in axes])
        opener = {"clock": clock.now, "model": model}
    else:
        clock = RehearsalClock(now_s, anchor_unix_s=args.anchor) if now_s is not None else RealClock()
        opener = {"timeout_s": args.timeout}
    aim = None
    if args.signal is not None:           # the source opened (a malformed URL refused) before the rotator
        from .closed_loop import corrections_path, open_closed_loop
        from .signal_source import SignalError
        try:
            aim = open_closed_loop(args.signal, table, tracker=args.tracker or "filter", clock=clock,
                                   corrections=corrections_path(log), say=lambda text: _say(text),
                                   age_days=args.element_age)
        except (SignalError, ValueError, OSError) as exc:
            _say(f"refused: --{exc}" if str(exc).startswith("signal ") else f"refused: --signal: {exc}")
            return EXIT_REFUSED
    elif args.tracker is not None or args.element_age is not None:
        _say("usage: --tracker and --element-age go with --signal URL")
        return EXIT_REFUSED
    try:
        rot = open_rotator(args.rotator, mount=table.mount, **opener)
    except ValueError as exc:
        _say(f"usage: {exc}")
        if aim is not None:
            aim.close()
        return EXIT_REFUSED
    except RotatorError as exc:
        _say(f"cannot open {args.rotator}: {exc}")
        if aim is not None:
            aim.close()
        return EXIT_LOST
    options = TrackOptions(lead_s=args.lead, late=args.late, margin_deg=args.margin,
                           follow_window_s=args.follow_window, park=park_deg is not False,
                           park_deg=park_deg if isinstance(park_deg, tuple) else None)

    def status(t_rel: float, err: float, meas: Sequence[float]) -> None:
        if show_progress() and err == err:
            k = min(int(np.searchsorted(table.t_s, t_rel)), table.t_s.size - 1)
            rates = " ".join(f"{r:6.2f}" for r in table.rate_deg_s[k])
            try:                  # a terminal that has gone (hung up) must not end the run without a stop
                print(f"\rt={t_rel:7.1f} s from AOS  error {err:7.3f} deg  at {meas[0]:8.2f} {meas[1]:7.2f}  "
                      f"rates {rates} deg/s   ", end="", file=sys.stderr)
            except OSError:
                pass

    def on_signal(signum: int, frame: FrameType | None) -> NoReturn:
        raise Terminated("SIGHUP", EXIT_HANGUP) if signum == signal.SIGHUP else Terminated()
    previous = {}
    if _main_thread():        # SIGHUP too (a closed ssh session), unless ignored (nohup)
        for sig in (signal.SIGTERM, signal.SIGHUP):
            if sig == signal.SIGTERM or signal.getsignal(sig) == signal.SIG_DFL:
                previous[sig] = signal.signal(sig, on_signal)
    session = TrackSession(table, rot, log, clock=clock, options=options, status=status, schedule=schedule,
                           plan=plan_at_hand, aim=aim)
    try:
        try:
            checked = session.check()
        except Refused as exc:
            _say(f"refused: {exc}")
            return EXIT_REFUSED
        except RotatorError as exc:
            _say(f"cannot check {args.rotator}: {exc}")
            return EXIT_LOST
        assert session.budget is not None          # check() states it
        for line in session.budget.lines():
            _say(line)
        _say(session.park_line())
        for note in session.result.notes:      # said when it joins, not after the final line
            if note.startswith("late start"):
                _say(note)
        import orbit
        _say(("rehearsal clock " + orbit.isoformat(clock.now(), 1) + "; " if now_s is not None else "")
             + ("late: joining the moving plan now" if checked.late else
                f"pre-positioning {preposition_when(checked.preposition_utc_s, clock.now())}; "
                f"slew {checked.slew_s:.1f} s);"
                f" motion starts {orbit.isoformat(checked.motion_start_utc_s, 1)}")
             + f"; logging to {log}")
        res = session.run()
    finally:
        rot.close()
        if aim is not None:
            aim.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    try:                          # (the log holds the same; a closed terminal keeps the exit code)
        for note in res.notes:    # what happened on the way, before the final line that sums it up
            if not note.startswith(_NOTES_SAID_ELSEWHERE):
                _say(note, logging.WARNING)
        print(f"\ntrack-pass: {res.summary()}; {count(res.rows_logged, 'log row')} in {log}")
        if aim is not None:           # the final line: the offsets, their convergence, the next plan's time offset
            print(f"track-pass: {aim.final_line()}")
        if schedule is not None:
            sim_model = getattr(rot, "model", None)
            _say(motor_starts_line(commands.started, res.commands_sent, res.motor_starts,
                                   pass_motor_starts(sim_model) if isinstance(sim_model, OnOffRotatorModel) else None))
    except OSError:
        pass
    return res.exit_code


# --serve's flags and the ServeConfig fields they set (given: over the config file's keys)
_SERVE_FLAGS = (("serve", "listen"), ("rotator", "rotator"), ("mount", "mount"), ("station", "station"),
                ("elements", "elements"), ("fetch", "elements_url"), ("refresh_hours", "refresh_hours"),
                ("max_age_days", "max_element_age_days"), ("satellite", "satellite"), ("log", "log"),
                ("solver", "solver"), ("timeout", "timeout_s"), ("now", "now"), ("allow_stale", "allow_stale"),
                ("allow_remote", "allow_remote"), ("stop_on_disconnect", "stop_on_disconnect"),
                ("idle_timeout", "idle_timeout_s"), ("signal", "signal"), ("tracker", "tracker"),
                ("element_age", "element_age_days"), ("anchor", "anchor_unix_s"))


def serve_overrides(args: argparse.Namespace) -> list[tuple[str, object]]:
    """The --serve flags given (a value, or a switch turned on), as (ServeConfig field, value):
    what the command line sets over a config file (``load_serve_config``)."""
    return [(field, getattr(args, flag)) for flag, field in _SERVE_FLAGS
            if getattr(args, flag) not in (None, False, "")]


def after_plan(track_parser: argparse.ArgumentParser, plan_parser: argparse.ArgumentParser,
               plan_args: Sequence[str]) -> list[str]:
    """The track-pass flags among ``--plan``'s arguments that plan-pass does not take (``--now``,
    ``--rotator``: given after --plan, they went to plan-pass), in their order; [] when none."""
    def flags(parser: argparse.ArgumentParser) -> set[str]:
        return {s for action in parser._actions for s in action.option_strings}
    ours, theirs = flags(track_parser), flags(plan_parser)
    found: list[str] = []
    for arg in plan_args:
        flag = arg.split("=", 1)[0]
        if flag in ours and flag not in theirs and flag not in found:
            found.append(flag)
    return found


def preposition_when(preposition_utc_s: float, now_s: float) -> str:
    """When pre-positioning starts, as said before motion: ahead, now, or now though it was due
    earlier (a start after the pre-position time that still leaves the slew its time)."""
    import orbit
    wait, at = preposition_utc_s - now_s, orbit.isoformat(preposition_utc_s, 1)
    if wait > 0:
        return f"in {wait:.0f} s ({at}"
    return f"now (due {at}, {-wait:.1f} s ago" if wait < -0.5 else f"now ({at}"


def parse_park(text: str) -> tuple[float, ...] | Literal[False] | None:
    """--park: 'own' -> None (the rotator's own park), 'none' -> False (stop only), 'A,B[,C]' ->
    the joint angles; ValueError naming the value otherwise."""
    t = text.strip().lower()
    if t == "own":
        return None
    if t == "none":
        return False
    try:
        q = tuple(float(x) for x in t.split(","))
    except ValueError:
        q = ()
    if len(q) not in (2, 3) or not all(math.isfinite(x) for x in q):
        raise ValueError(f"--park {text!r}: expected 'own', 'none' or the park position's joint angles as "
                         f"'A,B[,C]' in degrees (e.g. --park 180,45)")
    return q


def motor_starts_line(started: ArrayLike, commands_sent: int, seen: Sequence[int],
                      switched: Sequence[int] | None = None) -> str:
    """The summary's motor starts: planned (per axis; when the run stopped early, also those of
    the commands it sent, the pre-position row first), seen in the read-backs, and the simulator's."""
    started = np.asarray(started, bool)
    planned = started[1:].sum(axis=0)
    sent = min(int(commands_sent), started.shape[0])
    early = (f" ({int(started[1:sent].sum())} in the {sent} of {started.shape[0]} commands sent)"
             if sent < started.shape[0] else "")
    counted = f"; the simulator switched {sum(switched)}" if switched is not None else ""
    return (f"motor starts: {int(planned.sum())} planned ({'+'.join(map(str, planned))}){early}, "
            f"{sum(seen)} seen in the read-backs{counted}")


def _main_thread() -> bool:
    import threading
    return threading.current_thread() is threading.main_thread()


if __name__ == "__main__":
    raise SystemExit(main())
