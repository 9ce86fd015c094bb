"""Command-line pieces shared by ``plan-pass``, ``track-pass`` and ``sweep-passes``.

* :class:`ArgumentParser`: ``--version`` (from the installed package metadata, one source), an
  epilogue listing the command's exit codes, and option values that start with a minus:
  argparse takes ``--station -33.92,18.42,20`` for two flags (only a plain number such as ``-5``
  passes as a value), so such a value is joined to its option (``--station=-33.92,18.42,20``)
  before parsing.
* :func:`add_station_argument`, :func:`add_elements_arguments`: the station and the elements
  options (``--elements``, ``--fetch``, ``--max-age-days``, ``--allow-stale``) with one help text.
* :func:`resolve_elements`: ``--fetch`` turned into a cached CelesTrak file (orbit.fetch).
* ``-v``/``--verbose`` and ``-q``/``--quiet`` on every command (the parser adds them) and
  :func:`start_logging`: the four package loggers (``orbit``, ``planner``, ``hardware``,
  ``studies``; a module's logger under its package's) write to stderr as ``PROG: message``. By
  default at INFO: the console lines as they have always been; ``-v`` adds DEBUG (which solver, the
  windows and their timings, the pass search, the sweep's units), as ``PROG: debug: LOGGER: message``;
  ``-q`` keeps the warnings, the errors and the final result (stdout), and no progress bars
  (:func:`show_progress`).
"""

from __future__ import annotations

import argparse
import functools
import logging
import math
import os
import re
import sys
import textwrap
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import orbit

from . import __version__
from ._compiled import describe as _loops_description

_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d)")
PACKAGES = ("orbit", "planner", "hardware", "studies")     # one logger each; module loggers under them
_log = logging.getLogger(__name__)


EXIT_BROKEN_PIPE = 141        # 128 + SIGPIPE: what a shell tool killed by its closed pipe returns


def pipe_safe(main: Callable[..., int]) -> Callable[..., int]:
    """A command's ``main`` whose output may go to a reader that stops early (``plan-pass --list |
    head``): a closed pipe ends the command quietly with 141, not a traceback; what it wrote until
    then was delivered, and files it wrote are complete (the pipe is only standard output)."""
    @functools.wraps(main)
    def wrapped(*args: Any, **kwargs: Any) -> int:
        try:
            code = main(*args, **kwargs)
            sys.stdout.flush()
            return code
        except BrokenPipeError:
            devnull = os.open(os.devnull, os.O_WRONLY)       # the interpreter's flush at exit finds no pipe
            os.dup2(devnull, sys.stdout.fileno())
            return EXIT_BROKEN_PIPE
    return wrapped


def exit_code_epilog(codes: Mapping[int, str]) -> str:
    """'exit codes:' and one line per code, for a parser's epilogue."""
    return "exit codes:\n" + "\n".join(f"  {code:<4} {what}" for code, what in sorted(codes.items()))


class ArgumentParser(argparse.ArgumentParser):
    """argparse with ``--version``, an exit-code epilogue and values that start with a minus."""

    def __init__(self, *args: Any, exit_codes: Mapping[int, str] | None = None, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)   # keeps the epilogue's lines
        if kwargs.get("description") and "\n" not in kwargs["description"]:
            kwargs["description"] = textwrap.fill(kwargs["description"], 79)
        if exit_codes:
            epilog = kwargs.get("epilog")
            kwargs["epilog"] = (epilog + "\n\n" if epilog else "") + exit_code_epilog(exit_codes)
        super().__init__(*args, **kwargs)
        self.add_argument("--version", action="version", version=f"%(prog)s {__version__} (keyhole-planner; "
                                                               f"{_loops_description()})")
        talk = self.add_mutually_exclusive_group()
        talk.add_argument("-v", "--verbose", action="store_const", dest="verbosity", const=1, default=0,
                          help="also print debug detail on stderr (solvers, windows and timings, searches)")
        talk.add_argument("-q", "--quiet", action="store_const", dest="verbosity", const=-1,
                          help="print only warnings, errors and the result (no notes, no progress)")

    def parse_known_args(self, args: Sequence[str] | None = None,  # type: ignore[override]
                         namespace: argparse.Namespace | None = None) -> tuple[argparse.Namespace, list[str]]:
        argv = list(sys.argv[1:] if args is None else args)
        return super().parse_known_args(join_negative_values(self, argv), namespace)


def join_negative_values(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """``['--station', '-33.9,18.4']`` -> ``['--station=-33.9,18.4']`` for options of ``parser`` that
    take one value; stops at ``--`` and at an option that takes the rest of the line."""
    # nargs None: exactly one value (flags such as store_true, --help, --version have nargs 0)
    takes_one = {s for a in parser._actions if a.nargs is None and a.option_strings for s in a.option_strings}
    rest = {s for a in parser._actions if a.nargs == argparse.REMAINDER for s in a.option_strings}
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok == "--" or tok in rest:
            out.extend(argv[i:])
            break
        if tok in takes_one and i + 1 < len(argv) and _NEGATIVE_VALUE.match(argv[i + 1]):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def add_station_argument(parser: argparse.ArgumentParser, default: str = "fer-zagreb") -> None:
    parser.add_argument("--station", default=default, metavar="PRESET|LAT,LON[,H]|FILE",
                        help=f"preset ({', '.join(orbit.PRESET_STATIONS)}), LAT,LON[,HEIGHT_M] in deg and m "
                             f"(south and west negative: --station -33.92,18.42,20), or a station file: .toml "
                             f"(name, latitude_deg, longitude_deg, height_m, horizon_mask = [[az, el], ...], "
                             f"refraction = \"itu-r-p834\" | \"bennett\" | \"none\" with bennett's pressure_hpa, "
                             f"temperature_c) or a Gpredict .qth (default {default})")


def _positive_days(text: str) -> float:
    try:
        days = float(text)
    except ValueError:
        days = math.nan
    if not (math.isfinite(days) and days > 0):
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of days > 0")
    return days


def add_elements_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--elements", type=Path, metavar="FILE",
                        help="TLE (2/3-line), OMM (.json/.xml/.kvn/.csv) or classical-elements .toml; "
                             "default: the bundled example")
    parser.add_argument("--fetch", metavar="GROUP|NORAD", default=None,
                        help="download current elements from CelesTrak (OMM JSON): a group such as stations, "
                             "weather, amateur, active, or a NORAD number; cached in the user cache folder and "
                             "asked again at most every 2 h; offline, the cache is used with its age stated")
    parser.add_argument("--max-age-days", type=_positive_days, default=14.0, metavar="DAYS",
                        help="refuse elements whose epoch is more than DAYS from the window (default 14)")
    parser.add_argument("--allow-stale", action="store_true",
                        help="use elements older than --max-age-days anyway (with a warning)")


def resolve_elements(args: argparse.Namespace, prog: str) -> Path | None:
    """The elements file of ``--elements`` or ``--fetch`` (downloaded or cached; the note logged at
    INFO, prefixed with the running command's name by :func:`start_logging`; ``prog`` is kept for
    the callers)."""
    fetch = getattr(args, "fetch", None)
    if fetch is None:
        return getattr(args, "elements", None)
    if getattr(args, "elements", None) is not None:
        raise ValueError(f"--elements {args.elements} and --fetch {fetch}: give one of them")
    from orbit.fetch import fetch_gp
    result = fetch_gp(fetch)
    _log.info("%s", result.note)
    return result.path


class _StderrHandler(logging.Handler):
    """Writes each record to the ``sys.stderr`` of the moment (a test's capture may replace it)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            sys.stderr.write(self.format(record) + "\n")
            sys.stderr.flush()
        except Exception:                          # noqa: BLE001 (logging's own rule: never raise)
            self.handleError(record)


class _Formatter(logging.Formatter):
    def __init__(self, prog: str) -> None:
        super().__init__()
        self.prog = prog

    def format(self, record: logging.LogRecord) -> str:
        text = record.getMessage()
        if record.levelno < logging.INFO:
            return f"{self.prog}: debug: {record.name}: {text}"
        return f"{self.prog}: {text}"


def start_logging(prog: str, verbosity: int = 0) -> None:
    """Send the package loggers to stderr for a command: ``verbosity`` -1 (``-q``: WARNING and
    above), 0 (INFO, the default console lines) or 1 (``-v``: DEBUG too). Called again (another
    command in the same process), it replaces the handler it set before."""
    level = logging.DEBUG if verbosity > 0 else logging.WARNING if verbosity < 0 else logging.INFO
    handler = _StderrHandler()
    handler.setFormatter(_Formatter(prog))
    for name in PACKAGES:
        logger = logging.getLogger(name)
        for old in [h for h in logger.handlers if isinstance(h, _StderrHandler)]:
            logger.removeHandler(old)
        logger.addHandler(handler)
        logger.setLevel(level)


def show_progress() -> bool:
    """Progress bars and status lines: on a terminal, unless ``-q``."""
    return sys.stderr.isatty() and logging.getLogger("planner").isEnabledFor(logging.INFO)
