"""``track-pass --serve`` as a service: the proxy (``hardware.proxy``) listening as a rotctld, run
until stopped. Its settings from a TOML config (``load_serve_config``: every key checked as the
mount and station files are; ``contrib/proxy.toml``), with the command line's flags over it; the
elements loaded or fetched and refused when stale (``load_serve_elements``); ``serve(config)``,
the one library call behind the command: SIGTERM a clean stop (exit 0, a service's), SIGHUP a
reload of the config and the elements, Ctrl-C 130; ``refresh_hours`` fetches the elements again
that often. ``contrib/keyhole-proxy.service`` runs it under systemd."""

from __future__ import annotations

import ipaddress
import math
import signal
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from types import FrameType
from typing import Any, Callable, Iterable, TextIO

import orbit
from planner.plan import PlanOptions

from .clocks import RealClock, RehearsalClock
from .errors import RotatorError
from .proxy import Proxy, ProxyLog, ProxyOptions, _console
from .report import log_error
from .rotctl_protocol import RotctlServer
from .session import EXIT_INTERRUPTED, EXIT_TERMINATED, Terminated


def check_listen_address(host: str, allow_remote: bool) -> None:
    """Loopback only unless ``allow_remote``: a rotator on the network is anyone's to move."""
    try:
        loop = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        loop = False
    if not loop and not allow_remote:
        raise ValueError(f"refusing to listen on {host!r}: the proxy moves the antenna for whoever connects, so "
                         f"it listens on 127.0.0.1 unless --allow-remote is given")


@dataclass(frozen=True)
class ServeConfig:
    """What ``serve`` runs: a config file's keys (``load_serve_config``) with the command line's
    flags over them, or the flags alone."""
    listen: str = "127.0.0.1:4533"
    rotator: str = "sim://"
    elements: Path | None = None             # an elements file; None: the bundled example (or elements_url)
    station: str = "fer-zagreb"              # (a config file must name it: no default there)
    mount: str = "azel-4dps"
    satellite: str | None = None
    now: str | None = None                   # ISO 8601: the rehearsal clock
    anchor_unix_s: float | None = None       # --anchor: the wall-clock instant --now refers to (a simulator's too)
    allow_remote: bool = False
    stop_on_disconnect: bool = False
    log: Path = Path("out/proxy.log")
    timeout_s: float = 1.0
    solver: str = "casadi"
    duration_s: float | None = None          # stop serving after this long (real seconds); None: until stopped
    idle_timeout_s: float = ProxyOptions.idle_timeout_s     # a silent controller loses control (clock s)
    elements_url: str | None = None          # --fetch: an http(s) URL, a CelesTrak group or a NORAD number
    refresh_hours: float | None = None       # fetch elements_url again this often while serving
    max_element_age_days: float = 7.0        # elements with no epoch this near now are refused ...
    allow_stale: bool = False                # ... unless this is set
    config_path: Path | None = None          # the TOML file it was read from: SIGHUP reads it again
    overrides: tuple[tuple[str, Any], ...] = ()   # the command line's values, over the file's at every reading
    signal: str | None = None                # --signal URL: a closed loop on each drive (hardware.proxy_signal)
    tracker: str | None = None               # --tracker (with signal; default "filter")
    element_age_days: float | None = None    # --element-age (with signal; default each pass's elements' age)


# a config file's keys: (kind, what it takes); the fields of ServeConfig a file may set
_CONFIG_KEYS = {
    "listen": ("str", 'a "HOST:PORT" string such as "127.0.0.1:4533"'),
    "rotator": ("str", 'a rotator URL string such as "rotctld://127.0.0.1:4534"'),
    "mount": ("str", "a mount preset or a mount file (.toml) as a string"),
    "station": ("str", 'a station preset, "LAT,LON[,HEIGHT_M]" or a station file (.toml, .qth) as a string'),
    "elements": ("path", "an elements file (TLE, OMM, classical .toml) as a string"),
    "elements_url": ("str", "an http(s) URL, a CelesTrak group such as \"amateur\" or a NORAD number, as a string"),
    "refresh_hours": ("positive", "a number of hours > 0"),
    "max_element_age_days": ("positive", "a number of days > 0"),
    "allow_stale": ("bool", "true or false"),
    "satellite": ("satellite", "a satellite name (a string) or a NORAD number"),
    "log": ("path", "the proxy log's path as a string"),
    "solver": ("solver", 'one of "casadi", "convex"'),
    "timeout_s": ("positive", "a number of seconds > 0"),
    "allow_remote": ("bool", "true or false"),
    "stop_on_disconnect": ("bool", "true or false"),
    "idle_timeout_s": ("positive", "a number of seconds > 0"),
    "signal": ("str", 'a signal URL string: "udp://127.0.0.1:PORT", "sim://?..." or "file://PATH"'),
    "tracker": ("tracker", 'one of "filter", "step", "none"'),
    "element_age_days": ("nonnegative", "a number of days >= 0"),
}
_SOLVERS = ("casadi", "convex")
# what only a restart changes (the listening socket, the open rotator, its mount, the log file)
_RESTART_KEYS = ("listen", "rotator", "mount", "log", "timeout_s", "allow_remote", "signal", "tracker",
                 "element_age_days")


def load_serve_config(path: str | Path | None, overrides: Iterable[tuple[str, object]] = ()) -> ServeConfig:
    """A ServeConfig from a TOML file (keys as ``_CONFIG_KEYS``; relative paths from the file's
    folder), ``overrides`` (ServeConfig field, value pairs: the command line's) over it; with no
    file, the overrides alone.

    Checked as the mount and station files are: not TOML, an unknown key (with the nearest known
    one), a wrong type or value, a file that names no ``station`` (a config has no default
    station), both elements and elements_url, or refresh_hours without elements_url: one
    ValueError naming the file, the key, the value and what was expected."""
    import difflib
    import tomllib
    kw: dict[str, Any] = {}
    where = ""
    if path is not None:
        path = Path(path)
        where = f"{path}: "
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise FileNotFoundError(f"config file {str(path)!r} does not exist") from None
        except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"{path}: not valid TOML ({exc})") from None
        unknown = sorted(set(doc) - set(_CONFIG_KEYS))
        if unknown:
            near = "".join(f" ({k!r}: nearest {n[0]!r})" for k in unknown
                           if (n := difflib.get_close_matches(k, sorted(_CONFIG_KEYS), n=1, cutoff=0.5)))
            raise ValueError(f"{path}: unknown key(s) {unknown}{near}; expected some of {sorted(_CONFIG_KEYS)}")
        kw = {k: _config_value(path, k, v) for k, v in doc.items()}
    given = dict(overrides)
    if "elements" in given or "elements_url" in given:     # a flag's elements replace the file's, either kind
        kw.pop("elements", None)
        kw.pop("elements_url", None)
    kw.update(given)
    if path is not None and kw.get("station") is None:
        raise ValueError(f"{path}: station is missing: name the station the proxy serves (station = a preset such "
                         f"as \"fer-zagreb\", \"LAT,LON[,HEIGHT_M]\" or a station file; or --station): a config "
                         f"has no default station")
    if kw.get("elements") is not None and kw.get("elements_url") is not None:
        raise ValueError(f"{where}elements {str(kw['elements'])!r} and elements_url (--fetch) "
                         f"{kw['elements_url']!r}: give one of them")
    if kw.get("signal") is None and (kw.get("tracker") is not None or kw.get("element_age_days") is not None):
        raise ValueError(f"{where}tracker (--tracker) and element_age_days (--element-age) go with signal "
                         f"(--signal URL)")
    if kw.get("signal") is not None:
        from .proxy_signal import check_signal
        check_signal(kw["signal"], kw.get("tracker"), kw.get("element_age_days"))
    if kw.get("refresh_hours") is not None and kw.get("elements_url") is None:
        raise ValueError(f"{where}refresh_hours (--refresh-hours) {kw['refresh_hours']!r} needs elements_url "
                         f"(--fetch): there is nothing to fetch again")
    return ServeConfig(**kw, config_path=path, overrides=tuple(given.items()))


def _config_value(path: Path, key: str, v: Any) -> Any:
    """One key of a proxy config file, checked; a path made relative to the file's folder."""
    kind, expected = _CONFIG_KEYS[key]

    def bad(why: str = "") -> ValueError:
        return ValueError(f"{path}: {key} = {v!r}, expected {expected}{why}")
    if kind == "bool":
        if not isinstance(v, bool):
            raise bad()
        return v
    if kind in ("positive", "nonnegative"):
        from .checks import FLOAT_CONFIG_KEYS
        opt = FLOAT_CONFIG_KEYS.get(key)          # the command line's range, where the key has a flag
        if opt is not None:
            if not opt.takes(v):
                raise ValueError(f"{path}: {key} = {v!r}, expected {opt.expected()}")
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and
                                                                            (v > 0 or kind == "nonnegative" and v == 0)):
            raise bad()
        return float(v)
    if kind == "satellite":
        if isinstance(v, bool) or not isinstance(v, (str, int)) or not str(v).strip():
            raise bad()
        return str(v)
    if not isinstance(v, str) or not v.strip():
        raise bad()
    if kind == "solver" and v not in _SOLVERS or kind == "tracker" and v not in ("filter", "step", "none"):
        raise bad()
    if key == "signal":
        from .proxy_signal import check_signal
        try:
            check_signal(v)
        except ValueError as exc:
            raise bad(f" ({exc})") from None
        if v.startswith("file://") and not Path(v[7:]).is_absolute():
            return f"file://{path.parent / Path(v[7:]).expanduser()}"
    if key == "listen":
        try:
            parse_listen(v)
        except ValueError:
            raise bad() from None
    if key == "rotator":
        from .drivers import check_url
        try:
            check_url(v)
        except ValueError as exc:
            raise bad(f" ({exc})") from None
    here = path.parent
    if kind == "path":
        return here / Path(v).expanduser()
    if key == "mount" and v.lower().endswith(".toml") or key == "station" and v.lower().endswith((".toml", ".qth")):
        return str(here / Path(v).expanduser())
    return v


@dataclass(frozen=True)
class ServedElements:
    """The elements the proxy serves (``load_serve_elements``)."""
    satellites: tuple
    path: Path
    note: str                                # for the log: where from, how many, how old
    from_cache: bool = False                 # a fetch that fell back on its stored copy (nothing new)


def load_serve_elements(cfg: ServeConfig, now_s: float) -> ServedElements:
    """The elements of ``cfg``: fetched (``elements_url``: an http(s) URL with ``orbit.fetch.fetch_url``,
    else a CelesTrak group or NORAD number with ``fetch_gp``), or the file, or the bundled example;
    the element sets farther than ``max_element_age_days`` from ``now_s`` left out (named in the
    note), and ValueError when that leaves none, naming the age and how to refresh, unless
    ``allow_stale``. FetchError (a ValueError) when a fetch fails with no stored copy."""
    fetched = None
    if cfg.elements_url is not None:
        from orbit.fetch import fetch_gp, fetch_url
        url = cfg.elements_url.strip()
        fetched = fetch_url(url) if "://" in url else fetch_gp(url)
        path = fetched.path
    else:
        path = Path(cfg.elements) if cfg.elements is not None else orbit.bundled_elements_path()
    sats = list(orbit.load_elements(path).satellites)
    if not sats:
        raise ValueError(f"{path}: no usable element set")
    max_d = cfg.max_element_age_days
    age = orbit.check_element_age(sats, now_s, now_s, max_d, allow_stale=True)
    nearest = min(sats, key=lambda s: abs(now_s - s.epoch_s))
    nearest_d = abs(now_s - nearest.epoch_s) / 86400.0
    if not age.fresh and not cfg.allow_stale:
        raise ValueError(f"the elements in {path} are stale: the nearest epoch ({nearest.label()}, "
                         f"{nearest.epoch_iso[:19]}Z) is {nearest_d:.1f} days from now ({orbit.isoformat(now_s, 0)}), "
                         f"more than max_element_age_days = {max_d:g}: refresh them (--fetch URL|GROUP or "
                         f"elements_url in the config: fetched at start and every refresh_hours; or a newer "
                         f"--elements file), or serve them anyway with --allow-stale (allow_stale = true)")
    used = sats if cfg.allow_stale else list(age.fresh)
    note = (f"{len(used)} element sets from {path}, the nearest epoch {nearest_d:.1f} days from now "
            f"({nearest.label()})")
    if age.stale:
        sat, d = age.oldest or age.stale[0]
        note += (f"; {len(age.stale)} more than {max_d:g} days from now "
                 + ("served anyway (allow_stale)" if cfg.allow_stale else "left out")
                 + f" (the oldest: {sat.label()}, {d:.0f} days)")
    if fetched is not None:
        note = f"{fetched.note}; {note}"
    return ServedElements(tuple(used), Path(path), note, fetched.from_cache if fetched is not None else False)


def _proxy_options(cfg: ServeConfig) -> ProxyOptions:
    return ProxyOptions(satellite=cfg.satellite, stop_on_disconnect=cfg.stop_on_disconnect,
                        idle_timeout_s=cfg.idle_timeout_s, plan_options=PlanOptions(solver=cfg.solver))


def parse_listen(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--serve {text!r}: expected HOST:PORT, e.g. 127.0.0.1:4533")
    return host.strip("[]") or "127.0.0.1", int(port)


_UNUSABLE = (ValueError, KeyError, FileNotFoundError, orbit.ElementsError, orbit.FetchError)


def serve(cfg: ServeConfig, *, out: TextIO | None = None,
          ready: Callable[[RotctlServer, Proxy], None] | None = None,
          stop: threading.Event | None = None) -> int:
    """Run the proxy until stopped (``duration_s``, or ``stop`` set: a caller's clean stop). Exit codes: 0 done or SIGTERM (a clean stop
    of a service), 2 refused (bad address, config, elements (stale ones too), mount or station), 4
    rotator unreachable, 130 Ctrl-C; SIGTERM and Ctrl-C stop the rotator first. SIGHUP does not
    stop: the config file is read again and the elements fetched or read again (``_reload``); with
    ``refresh_hours`` the elements are fetched again that often (``_refresh``). The console lines
    (each log line, the refusals) go to ``out`` when given, else to the ``hardware.proxy`` logger
    at their event's level (errors for failed drives and plans, warnings for refused drives,
    switches, idle controllers, accept errors and reloads, the rest INFO): ``track-pass -q`` keeps
    only those above INFO, and a service's journal gets them with their level."""
    from planner.limits import load_mount

    from .drivers import open_rotator

    def refuse(text: str) -> None:            # a refusal: on ``out`` when given, else the logger (kept by -q)
        if out is not None:
            print(f"track-pass: {text}", file=out)
        else:
            _console.error("%s", text)
    try:
        host, port = parse_listen(cfg.listen)
        check_listen_address(host, cfg.allow_remote)
        mount = load_mount(cfg.mount)
        station = orbit.station_from_text(cfg.station)
        clock = (RehearsalClock(float(orbit.to_seconds(cfg.now)[0]), anchor_unix_s=cfg.anchor_unix_s) if cfg.now
                 else RealClock())
        served = load_serve_elements(cfg, clock.now())
    except _UNUSABLE as exc:
        refuse(f"refused: {exc}")
        return 2
    try:                                     # a log that cannot be written: refused before the rotator is opened
        log = ProxyLog(cfg.log, clock, echo=out, console=_console if out is None else None)
    except OSError as exc:
        refuse(f"refused: {log_error(cfg.log, exc)}; choose another --log (log in the config)")
        return 2
    received = None
    if cfg.signal is not None:               # its udp port bound (or its file read) before the rotator, once
        from .proxy_signal import ProxySignal
        try:
            received = ProxySignal(cfg.signal, clock, tracker=cfg.tracker or "filter",
                              element_age_days=cfg.element_age_days, on_error=lambda text: log("error", text))
        except (ValueError, OSError) as exc:     # SignalURLError, SignalFormatError are ValueErrors
            refuse(f"refused: --{exc}" if str(exc).startswith("signal ") else f"refused: --signal: {exc}")
            log.close()
            return 2
    try:
        rot = open_rotator(cfg.rotator, timeout_s=cfg.timeout_s, mount=mount, clock=clock.now)
    except (RotatorError, ValueError) as exc:
        refuse(f"cannot open {cfg.rotator}: {exc}")
        _close(received, log)
        return 4
    try:
        proxy = Proxy(rot, mount, served.satellites, station, clock=clock, log=log, options=_proxy_options(cfg),
                      signal=received)
    except (KeyError, ValueError, RotatorError) as exc:
        refuse(f"refused: {exc.args[0] if isinstance(exc, KeyError) else exc}")
        rot.close()
        _close(received, log)
        return 2
    try:
        srv = RotctlServer(proxy.session_for, host, port, on_disconnect=proxy.on_disconnect, on_event=log)
    except OSError as exc:                   # e.g. the station's own rotctld already on the port
        refuse(f"refused: cannot listen on {host}:{port}: {exc.strerror or exc} "
               "(another rotctld or proxy there? --serve another port)")
        proxy.shutdown()
        rot.close()
        _close(received, log)
        return 2
    log("listen", f"rotctld-compatible proxy on {srv.host}:{srv.port} for mount {mount.name or mount.type} "
                  f"({cfg.rotator}); {len(served.satellites)} satellites over {station.name}"
                  + (f" (refraction {station.refraction.model}: a client's geometric elevations are pointed at "
                     f"the apparent ones)" if station.refraction.on else "")
                  + (f"; config {cfg.config_path}" if cfg.config_path else "")
                  + (f"; rehearsal clock from {cfg.now} at unix {clock.anchor_unix_s:.3f} (a client's --anchor)"
                     if isinstance(clock, RehearsalClock) else ""))
    log("elements", served.note)
    if received is not None:
        log("closed-loop", received.describe())
        received.start()
    if ready is not None:
        ready(srv, proxy)
    code = 0
    stop_why, drive_exit = "proxy shutting down", None
    hangup = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        if signum == signal.SIGHUP:
            hangup.set()                     # reloaded by the loop below, not here in the handler
        else:
            raise Terminated("SIGTERM", 0)
    previous = {}
    if threading.current_thread() is threading.main_thread():
        # SIGTERM (systemd's stop) stops as Ctrl-C does but exits 0, a clean stop of a service;
        # SIGHUP (systemctl reload, or a closed terminal) reloads and serves on
        for sig in (signal.SIGTERM, signal.SIGHUP):
            previous[sig] = signal.signal(sig, _on_signal)
        previous[signal.SIGINT] = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        t_end = None if cfg.duration_s is None else time.monotonic() + cfg.duration_s
        refresh_s = cfg.refresh_hours * 3600.0 if cfg.refresh_hours and cfg.elements_url else None
        next_refresh = None if refresh_s is None else time.monotonic() + refresh_s
        while (t_end is None or time.monotonic() < t_end) and not (stop is not None and stop.is_set()):
            time.sleep(0.2)
            if hangup.is_set():
                hangup.clear()
                cfg = _reload(cfg, proxy, log)
                refresh_s = cfg.refresh_hours * 3600.0 if cfg.refresh_hours and cfg.elements_url else None
                next_refresh = None if refresh_s is None else time.monotonic() + refresh_s
            elif next_refresh is not None and refresh_s is not None and time.monotonic() >= next_refresh:
                _refresh(cfg, proxy, log)
                next_refresh = time.monotonic() + refresh_s
    except KeyboardInterrupt as exc:
        what = f"{exc.signame}" if isinstance(exc, Terminated) else "Ctrl-C"
        code = exc.exit_code if isinstance(exc, Terminated) else EXIT_INTERRUPTED
        log("shutdown", f"{what}: stopping (exit {code})")
        # a drive under way ends as track-pass alone would on that signal (130 Ctrl-C, 143 SIGTERM)
        stop_why, drive_exit = f"{what}: the proxy stopping", (EXIT_TERMINATED if isinstance(exc, Terminated)
                                                                  else EXIT_INTERRUPTED)
    finally:
        proxy.stopping()
        srv.close()
        proxy.shutdown(stop_why, drive_exit)
        stopped = proxy.stop_rotator()
        rot.close()
        log("shutdown", f"proxy closed, {stopped}")
        _close(received, log)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return code


def _close(sig: Any, log: ProxyLog) -> None:
    """The signal source (its udp port) and the log closed, at the proxy's end."""
    if sig is not None:
        sig.close()
    log.close()


def _reload(cfg: ServeConfig, proxy: "Proxy", log: ProxyLog) -> ServeConfig:
    """SIGHUP: the config file read again (the command line's values over it, as at start) and the
    elements fetched or read again; applied only when all of it loads (else the proxy serves on as
    it was, logged). What only a restart changes (``_RESTART_KEYS``) is kept, and a change to it
    logged. The config now served."""
    what = f"config {cfg.config_path} and elements" if cfg.config_path else "elements"
    try:
        read = load_serve_config(cfg.config_path, cfg.overrides) if cfg.config_path else cfg
        kept = [k for k in _RESTART_KEYS if getattr(read, k) != getattr(cfg, k)]
        new = replace(read, now=cfg.now, duration_s=cfg.duration_s, **{k: getattr(cfg, k) for k in _RESTART_KEYS})
        station = orbit.station_from_text(new.station)
        served = load_serve_elements(new, proxy.clock.now())
        applied = proxy.reconfigure(served.satellites, station, _proxy_options(new))
    except _UNUSABLE as exc:
        log("reload", f"SIGHUP: {what} not reloaded, serving on as before: "
                      f"{exc.args[0] if isinstance(exc, KeyError) else exc}")
        return cfg
    log("reload", f"SIGHUP: {what} reloaded: {served.note}; station {station.name}; {applied}")
    if kept:
        log("reload", "not applied until a restart: " + ", ".join(
            f"{k} = {str(getattr(read, k))!r} (serving on with {str(getattr(cfg, k))!r})" for k in kept))
    return new


def _refresh(cfg: ServeConfig, proxy: "Proxy", log: ProxyLog) -> None:
    """``refresh_hours`` due: the elements fetched again and swapped in at once, whole; a failed
    or corrupt download (or one that is stale) keeps the elements in use, logged."""
    keeping = f"keeping the {len(proxy.identifier.satellites)} element sets in use"
    try:
        served = load_serve_elements(cfg, proxy.clock.now())
        if served.from_cache:
            log("refresh", f"nothing new: {served.note}; {keeping}")
            return
        applied = proxy.reconfigure(served.satellites, orbit.station_from_text(cfg.station), _proxy_options(cfg))
    except _UNUSABLE as exc:
        log("refresh", f"elements not refreshed ({exc.args[0] if isinstance(exc, KeyError) else exc}); {keeping}")
        return
    log("refresh", f"elements refreshed: {served.note}; {applied}")
