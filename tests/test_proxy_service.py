"""track-pass --serve as a service (issue 27): the TOML config, stale elements refused, --fetch and
its refresh (from a local http.server: no network), SIGHUP reloading, the systemd unit."""

from __future__ import annotations

import functools
import http.server
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import orbit
from hardware.cli import main as track_main
from hardware.service import ServeConfig, load_serve_config, serve

from hamlib_peers import free_port

ROOT = str(Path(__file__).resolve().parents[1])
BUNDLED = orbit.bundled_elements_path()
NOW = "2023-07-05T04:00:00Z"          # the rehearsal clock: a day from the bundled elements' epochs


def _two_satellites(path: Path) -> Path:
    """The bundled elements' first two satellites (NOAA 15, ISS), as a TLE file."""
    path.write_text("".join(BUNDLED.read_text().splitlines(keepends=True)[:6]))
    return path


def _wait_for(predicate, what: str, timeout_s: float = 60.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = predicate()
        if got:
            return got
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


# ---- the config file -------------------------------------------------------------------------------

def test_the_config_file_is_read_with_the_flags_over_it(tmp_path):
    (tmp_path / "sub").mkdir()
    cfg_path = tmp_path / "sub" / "proxy.toml"
    cfg_path.write_text('listen = "127.0.0.1:4599"\nrotator = "rotctld://127.0.0.1:4534"\nmount = "azel-4dps"\n'
                        'station = "45.80,15.97,160"\nelements = "elements.tle"\nsatellite = 25544\n'
                        'log = "logs/proxy.log"\nsolver = "convex"\ntimeout_s = 2\nallow_remote = false\n'
                        'stop_on_disconnect = true\nmax_element_age_days = 3.5\nallow_stale = false\n')
    cfg = load_serve_config(cfg_path)
    assert (cfg.listen, cfg.rotator, cfg.mount, cfg.station, cfg.satellite) == (
        "127.0.0.1:4599", "rotctld://127.0.0.1:4534", "azel-4dps", "45.80,15.97,160", "25544")
    assert cfg.elements == tmp_path / "sub" / "elements.tle"              # relative to the file's folder
    assert cfg.log == tmp_path / "sub" / "logs" / "proxy.log"
    assert (cfg.solver, cfg.timeout_s, cfg.stop_on_disconnect, cfg.max_element_age_days) == ("convex", 2.0, True, 3.5)
    over = load_serve_config(cfg_path, [("listen", "127.0.0.1:4600"), ("elements_url", "amateur")])
    assert over.listen == "127.0.0.1:4600" and over.elements is None and over.elements_url == "amateur"
    assert over.config_path == cfg_path and dict(over.overrides) == {"listen": "127.0.0.1:4600",
                                                                     "elements_url": "amateur"}


@pytest.mark.parametrize("text, said", [
    ('station = "fer-zagreb"\nlisten_address = "127.0.0.1:4533"\n',
     "unknown key(s) ['listen_address'] ('listen_address': nearest 'listen')"),
    ('station = "fer-zagreb"\ntimeout_s = "2"\n', "timeout_s = '2', expected a finite number of seconds > 0"),
    # the command line's upper bounds hold in the file too (1e6 s would make the 10 Hz loop wait on a dead rotator)
    ('station = "fer-zagreb"\ntimeout_s = 1e6\n', "timeout_s = 1000000.0, expected a finite number of seconds > 0 and "
                                                  "<= 60 (a rotator that takes longer to reply is gone"),
    ('station = "fer-zagreb"\nidle_timeout_s = 1e9\n', "idle_timeout_s = 1000000000.0, expected a finite number of "
                                                       "seconds > 0 and <= 86400"),
    ('station = "fer-zagreb"\nmax_element_age_days = 1000\n', "max_element_age_days = 1000, expected a finite "
                                                              "number of days > 0 and <= 365"),
    ('station = "fer-zagreb"\nelements_url = "amateur"\nrefresh_hours = 1e4\n', "refresh_hours = 10000.0, "
                                                                                 "expected a finite number of hours > 0 and <= 720"),
    ('station = "fer-zagreb"\nallow_remote = 1\n', "allow_remote = 1, expected true or false"),
    ('station = "fer-zagreb"\nsolver = "ipopt"\n', "solver = 'ipopt', expected one of \"casadi\", \"convex\""),
    ('station = "fer-zagreb"\nlisten = "4533"\n', "listen = '4533', expected a \"HOST:PORT\" string"),
    ('station = "fer-zagreb"\nrotator = "ftp://x"\n', "rotator = 'ftp://x', expected a rotator URL string"),
    ('station = 45.8\n', "station = 45.8, expected a station preset"),
    ('station = "fer-zagreb"\nrefresh_hours = -1\n', "refresh_hours = -1, expected a finite number of hours > 0"),
    ('station = "fer-zagreb"\nrefresh_hours = 6\n', "refresh_hours (--refresh-hours) 6.0 needs elements_url"),
    ('station = "fer-zagreb"\nelements = "a.tle"\nelements_url = "amateur"\n', "give one of them"),
    ('rotator = "sim://"\n', "station is missing: name the station the proxy serves"),
    ('station = "fer-zagreb"\n[proxy]\nlisten = "x"\n', "unknown key(s) ['proxy']"),
    ('station = \n', "not valid TOML")])
def test_a_config_file_is_checked_naming_the_key_and_the_expectation(tmp_path, text, said):
    cfg_path = tmp_path / "proxy.toml"
    cfg_path.write_text(text)
    with pytest.raises(ValueError) as err:
        load_serve_config(cfg_path)
    assert said in str(err.value) and str(cfg_path) in str(err.value), err.value


def test_a_config_without_a_station_is_refused_by_track_pass_before_anything_opens(tmp_path, capsys):
    cfg_path = tmp_path / "proxy.toml"
    cfg_path.write_text('rotator = "rotctld://127.0.0.1:1"\n')
    assert track_main(["--serve", "--config", str(cfg_path)]) == 2
    assert "station is missing" in capsys.readouterr().err
    assert track_main(["--serve", "--config", str(cfg_path), "--station", "fer-zagreb", "--now", NOW,
                       "--log", str(tmp_path / "p.log")]) == 4     # named by the flag: on to the rotator


def test_the_example_config_in_contrib_loads():
    cfg = load_serve_config(Path(ROOT) / "contrib" / "proxy.toml")
    assert cfg.station and cfg.rotator.startswith("rotctld://") and cfg.elements_url and cfg.refresh_hours


def test_proxy_flags_without_serve_are_refused(tmp_path, capsys):
    assert track_main(["--config", str(tmp_path / "proxy.toml"), "--allow-stale"]) == 2
    assert "usage: --config, --allow-stale are for --serve (the proxy)" in capsys.readouterr().err


# ---- stale elements --------------------------------------------------------------------------------

def test_stale_elements_are_refused_at_start_unless_allowed(tmp_path):
    """The bundled 2023 elements on the wall clock (years old): refused, naming the age and how to
    refresh; --allow-stale serves them; with the rehearsal clock a day after them they are fresh."""
    out = tmp_path / "console.txt"
    with open(out, "w") as fh:
        code = serve(ServeConfig(listen=f"127.0.0.1:{free_port()}", log=tmp_path / "p.log"), out=fh)
    text = out.read_text()
    assert code == 2 and "refused: the elements in " in text and "are stale: the nearest epoch" in text, text
    days = float(text.split(") is ")[1].split(" days from now")[0])
    assert days > 365 and "more than max_element_age_days = 7: refresh them (--fetch URL|GROUP" in text, text
    assert "--allow-stale (allow_stale = true)" in text and not (tmp_path / "p.log").exists()
    for cfg in (ServeConfig(listen=f"127.0.0.1:{free_port()}", log=tmp_path / "a.log", allow_stale=True),
                ServeConfig(listen=f"127.0.0.1:{free_port()}", log=tmp_path / "b.log", now=NOW)):
        stop = threading.Event()
        stop.set()                          # serve, then stop at once
        with open(out, "w") as fh:
            assert serve(cfg, out=fh, stop=stop) == 0, out.read_text()
    assert "7 more than 7 days from now served anyway (allow_stale)" in (tmp_path / "a.log").read_text()
    assert "7 element sets from " in (tmp_path / "b.log").read_text()


def test_the_stale_ones_are_left_out_and_the_age_is_judged_against_max_element_age_days(tmp_path):
    from hardware.service import load_serve_elements
    now_s = float(orbit.to_seconds(NOW)[0])
    assert len(load_serve_elements(ServeConfig(), now_s).satellites) == 7
    with pytest.raises(ValueError, match="more than max_element_age_days = 0.01"):
        load_serve_elements(ServeConfig(max_element_age_days=0.01), now_s)
    epochs_d = sorted(abs(now_s - s.epoch_s) / 86400 for s in orbit.load_elements(BUNDLED).satellites)
    cut = (epochs_d[2] + epochs_d[3]) / 2
    served = load_serve_elements(ServeConfig(max_element_age_days=cut), now_s)
    assert len(served.satellites) == 3 and f"4 more than {cut:g} days from now left out" in served.note


# ---- --fetch and the refresh -----------------------------------------------------------------------

@pytest.fixture
def http_folder(tmp_path, monkeypatch):
    """A folder served by http.server on 127.0.0.1 (the test's own, stopped after it); the fetch
    cache in tmp_path."""
    monkeypatch.setenv("KEYHOLE_CACHE_DIR", str(tmp_path / "cache"))
    folder = tmp_path / "www"
    folder.mkdir()

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(folder)))
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    yield folder, f"http://127.0.0.1:{srv.server_address[1]}"
    srv.shutdown()
    srv.server_close()
    th.join(5.0)


@pytest.mark.realtime
def test_fetched_elements_are_refreshed_whole_and_a_bad_download_keeps_those_in_use(tmp_path, http_folder):
    folder, base = http_folder
    (folder / "gp.tle").write_text(BUNDLED.read_text())
    cfg = ServeConfig(listen=f"127.0.0.1:{free_port()}", log=tmp_path / "p.log", now=NOW,
                      elements_url=f"{base}/gp.tle", refresh_hours=0.3 / 3600)
    got, stop, result = {}, threading.Event(), {}
    ready = threading.Event()

    def on_ready(srv, proxy):
        got["proxy"] = proxy
        ready.set()
    with open(tmp_path / "console.txt", "w") as fh:
        th = threading.Thread(target=lambda: result.setdefault("code", serve(cfg, out=fh, ready=on_ready, stop=stop)))
        th.start()
        try:
            assert ready.wait(30.0), (tmp_path / "console.txt").read_text()
            proxy = got["proxy"]
            assert len(proxy.identifier.satellites) == 7
            assert "downloaded 7 element sets" in proxy.log.of("elements")[0]
            (folder / "gp.tle").write_text("<html>rate limited</html>\n")          # corrupt
            said = _wait_for(lambda: [t for t in proxy.log.of("refresh") if "is not elements" in t], "a bad refresh")
            assert "keeping the 7 element sets in use" in said[0] and len(proxy.identifier.satellites) == 7
            stored = list((tmp_path / "cache").glob("url-*.txt"))
            assert len(stored) == 1 and stored[0].read_text() == BUNDLED.read_text()  # not replaced
            (folder / "gp.tle").unlink()                                               # HTTP 404
            _wait_for(lambda: [t for t in proxy.log.of("refresh") if "answered HTTP 404" in t], "a 404 refresh")
            assert len(proxy.identifier.satellites) == 7
            _two_satellites(folder / "gp.tle")
            said = _wait_for(lambda: [t for t in proxy.log.of("refresh") if t.startswith("elements refreshed")
                                      and "downloaded 2 element sets" in t], "a good refresh")
            assert said[0].endswith("; applied")
            assert [s.norad_id for s in proxy.identifier.satellites] == [25338, 25544]
        finally:
            stop.set()
            th.join(30.0)
    assert result["code"] == 0


def test_a_fetch_that_fails_with_no_stored_copy_is_refused(tmp_path, http_folder):
    _, base = http_folder
    out = tmp_path / "console.txt"
    with open(out, "w") as fh:
        code = serve(ServeConfig(listen=f"127.0.0.1:{free_port()}", log=tmp_path / "p.log", now=NOW,
                                 elements_url=f"{base}/missing.tle"), out=fh)
    assert code == 2 and "answered HTTP 404" in out.read_text() and "no stored copy" in out.read_text()


# ---- signals ---------------------------------------------------------------------------------------

@pytest.mark.realtime
def test_sighup_reloads_the_config_and_the_elements_and_serves_on(tmp_path):
    """SIGHUP stopped the proxy (exit 129); now it reads the config again and the elements: a good
    config is applied (what needs a restart is said and kept), a broken one leaves the proxy as it
    was; SIGTERM then stops it, exit 0."""
    log = tmp_path / "proxy.log"
    port = free_port()
    cfg_path = tmp_path / "proxy.toml"
    cfg_path.write_text(f'listen = "127.0.0.1:{port}"\nrotator = "sim://"\nstation = "fer-zagreb"\n'
                        f'log = "proxy.log"\n')
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "hardware.cli", "--serve", "--config", str(cfg_path),
                             "--now", NOW], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_DFL))
    try:
        _wait_for(lambda: log.exists() and "listen" in log.read_text(), "the proxy to listen")
        assert "7 satellites over FER Zagreb" in log.read_text()
        _two_satellites(tmp_path / "two.tle")
        cfg_path.write_text(f'listen = "127.0.0.1:{port + 1}"\nrotator = "sim://"\nstation = "dnipro-dnu"\n'
                            f'log = "proxy.log"\nelements = "two.tle"\n')
        proc.send_signal(signal.SIGHUP)
        said = _wait_for(lambda: [ln for ln in log.read_text().splitlines() if " reload " in ln and "reloaded" in ln],
                         "the reload")
        assert "2 element sets from " in said[0] and "station Dnipro DNU; applied" in said[0], said
        assert (f"not applied until a restart: listen = '127.0.0.1:{port + 1}' (serving on with "
                f"'127.0.0.1:{port}')") in log.read_text()
        cfg_path.write_text('station = "fer-zagreb"\nlisten_adress = "x"\n')
        proc.send_signal(signal.SIGHUP)
        _wait_for(lambda: "not reloaded, serving on as before: " in log.read_text(), "the refused reload")
        assert "unknown key(s) ['listen_adress']" in log.read_text()
        assert proc.poll() is None                                    # still serving
        with socket.create_connection(("127.0.0.1", port), timeout=10) as c:   # the address it started with
            c.sendall(b"p\n")
            got = b""
            while got.count(b"\n") < 2:
                chunk = c.recv(4096)
                assert chunk, got
                got += chunk
        assert len([float(x) for x in got.split()]) == 2, got        # the read-back's az and el
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    text = log.read_text()
    assert "SIGTERM: stopping (exit 0)" in text and text.rstrip().endswith("proxy closed, rotator stopped")
    assert "Traceback" not in err, err


# ---- the systemd unit ------------------------------------------------------------------------------

def test_the_systemd_unit_runs_the_proxy_from_its_config_as_a_service():
    unit = (Path(ROOT) / "contrib" / "keyhole-proxy.service").read_text()
    lines = {ln.split("=", 1)[0]: ln.split("=", 1)[1] for ln in unit.splitlines() if "=" in ln
             and not ln.startswith("#")}
    assert lines["Type"] == "simple" and lines["Restart"] == "on-failure" and lines["KillSignal"] == "SIGTERM"
    assert lines["User"] == "keyhole" and "track-pass --serve --config /etc/keyhole/proxy.toml" in lines["ExecStart"]
    assert lines["ExecReload"] == "/bin/kill -HUP $MAINPID"
    assert "Restart=on-failure" in unit and "systemctl enable --now keyhole-proxy" in unit    # its install lines


# ---- the console through the logger ----------------------------------------------------------------

def test_the_proxys_console_goes_through_the_logger_and_minus_q_keeps_only_warnings(tmp_path, capsys):
    """track-pass --serve's console lines go through the ``hardware.proxy`` logger (as every
    command's, start_logging): the log's lines by default, at their event's level; with -q only
    the warnings and errors (a refusal still said); the log file keeps every line either way."""
    from planner.cliargs import start_logging
    try:
        stop = threading.Event()
        stop.set()                                       # serve, then stop at once
        start_logging("track-pass", 0)
        assert serve(ServeConfig(listen=f"127.0.0.1:{free_port()}", log=tmp_path / "a.log", now=NOW), stop=stop) == 0
        err = capsys.readouterr().err
        assert "track-pass: " in err and " listen " in err and "rotctld-compatible proxy on 127.0.0.1:" in err, err
        start_logging("track-pass", -1)                  # -q
        assert serve(ServeConfig(listen=f"127.0.0.1:{free_port()}", log=tmp_path / "b.log", now=NOW), stop=stop) == 0
        assert capsys.readouterr().err == ""
        assert " listen " in (tmp_path / "b.log").read_text()
        assert serve(ServeConfig(listen=f"127.0.0.1:{free_port()}", log=tmp_path / "c.log")) == 2    # stale: refused
        err = capsys.readouterr().err
        assert err.startswith("track-pass: refused: the elements in ") and "are stale" in err, err
    finally:
        start_logging("track-pass", 0)


def test_the_proxys_rehearsal_clock_takes_anchor_as_track_pass_does(tmp_path, capsys):
    """A cold trial: `track-pass --serve --now T --anchor A` ignored --anchor (its listen line gave the
    proxy's own start, 2.39 s off the simulator's clock, which the filter would read as an along-track
    offset). The anchor is used; without --now it is refused, naming it."""
    cfg = load_serve_config(None, [("listen", f"127.0.0.1:{free_port()}"), ("log", tmp_path / "p.log"),
                                   ("now", NOW), ("anchor_unix_s", 1797960000.25)])
    seen = []
    stop = threading.Event()

    def ready(srv, proxy):
        seen.append(proxy.clock.anchor_unix_s)
        stop.set()
    with open(tmp_path / "console.txt", "w") as fh:
        assert serve(cfg, out=fh, stop=stop, ready=ready) == 0, (tmp_path / "console.txt").read_text()
    assert seen == [1797960000.25]
    assert f"rehearsal clock from {NOW} at unix 1797960000.250 (a client's --anchor)" in (tmp_path / "p.log").read_text()
    assert track_main(["--serve", f"127.0.0.1:{free_port()}", "--anchor", "1797960000"]) == 2
    assert "--anchor goes with --now" in capsys.readouterr().err
