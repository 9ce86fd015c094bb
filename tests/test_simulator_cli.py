"""``python -m hardware.simulator``: the on-off emulation on a pty from the command line, driven by
real Hamlib (rotctld -m 603), as an operator rehearses a schedule without writing Python."""

import os
import re
import signal
import subprocess
import sys
import time

import pytest

from hardware.drivers import RotctldRotator

from hamlib_peers import Rotctld


@pytest.mark.hamlib
@pytest.mark.realtime
def test_simulator_command_line_serves_a_gs232b_on_a_pty_to_real_hamlib():
    env = dict(os.environ, PYTHONPATH=os.getcwd() + os.pathsep + os.environ.get("PYTHONPATH", ""))
    sim = subprocess.Popen([sys.executable, "-m", "hardware.simulator", "gs232b", "--mount", "g5500-gs232b",
                            "--start", "10,0"], stdout=subprocess.PIPE, text=True, env=env)
    peer = None
    try:
        line = sim.stdout.readline()
        m = re.search(r"on (/dev/pts/\d+)$", line.strip())
        assert m and "on-off" in line and "(10.0, 0.0)" in line, line
        peer = Rotctld(603, m.group(1))
        r = RotctldRotator("127.0.0.1", peer.port, timeout_s=3.0)
        assert [round(x) for x in r.read_joints([10.0, 0.0])[:2]] == [10, 0]
        r.set_position([10.0, 0.0])                      # inside the dead band: no start
        r.set_position([16.0, 0.0])                      # azimuth: one start at 6.2 deg/s
        time.sleep(1.5)
        assert [round(x) for x in r.read_joints([16.0, 0.0])[:2]] == [16, 0]
        r.close()
    finally:
        if peer is not None:
            peer.stop()
        sim.send_signal(signal.SIGTERM)
        out, _ = sim.communicate(timeout=10)
    assert sim.returncode == 0
    assert re.search(r"received 2 commands \(\d+ bytes\); motor starts 1\+0 = 1", out), out


@pytest.mark.realtime
def test_a_rot2prog_emulation_without_a_mount_runs_the_spid_preset():
    """It used to emulate a G-5500 (6.2 / 2.7 deg/s) behind the Rot2Prog protocol."""
    env = dict(os.environ, PYTHONPATH=os.getcwd() + os.pathsep + os.environ.get("PYTHONPATH", ""))
    sim = subprocess.Popen([sys.executable, "-m", "hardware.simulator", "rot2prog"], stdout=subprocess.PIPE, text=True,
                           env=env)
    try:
        line = sim.stdout.readline()
    finally:
        sim.send_signal(signal.SIGTERM)
        out, _ = sim.communicate(timeout=10)
    assert "rot2prog emulation of SPID" in line and "speed (1.5, 1.5) deg/s" in line, line
    assert sim.returncode == 0


@pytest.mark.realtime
def test_the_rotctld_simulator_serves_an_xy_mount_through_its_protocol_table(tmp_path):
    """A cold trial: an X/Y mount file with the [protocol] table the refusal suggests (x, y with
    offset_deg = [90, 90]) was refused by the simulator ("azimuth field (x) 90.001 deg, outside
    -90..90"): it served the joints, not the fields track-pass sends. It now serves the fields
    (0..180 each) and moves the joints behind them."""
    import socket

    from planner.limits import PRESETS
    mount = tmp_path / "xy-through-rotctld.toml"
    mount.write_text((PRESETS / "cgc-type1-xy.toml").read_text()
                     + '\n[protocol]\naxes = ["x", "y"]\noffset_deg = [90.0, 90.0]\nsign = [1, 1]\n')
    env = dict(os.environ, PYTHONPATH=os.getcwd() + os.pathsep + os.environ.get("PYTHONPATH", ""))
    sim = subprocess.Popen([sys.executable, "-m", "hardware.simulator", "rotctld", "--mount", str(mount), "--port", "0",
                            "--start", "90,90"], stdout=subprocess.PIPE, text=True, env=env)
    try:
        line = sim.stdout.readline()
        port = int(re.search(r"on 127\.0\.0\.1:(\d+)", line).group(1))
        with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
            f = s.makefile("rw")

            def ask(cmd: str, lines: int) -> list[str]:
                f.write(cmd + "\n")
                f.flush()
                return [f.readline().strip() for _ in range(lines)]
            caps = " ".join(ask("\\dump_caps", 1))
            while "Max Elevation" not in caps:
                caps += " " + f.readline().strip()
            assert re.search(r"Min Azimuth:\s*0(\.0+)?\b", caps) and re.search(r"Max Azimuth:\s*180(\.0+)?\b", caps), caps
            assert ask("P 90.001 170.0", 1) == ["RPRT 0"]          # x = 0.001, y = 80 deg: inside the travel
            assert ask("P 181.0 90.0", 1)[0].startswith("RPRT -")   # x = 91 deg: beyond the X axis's stop
    finally:
        sim.send_signal(signal.SIGTERM)
        out, _ = sim.communicate(timeout=10)
    assert sim.returncode == 0, out
