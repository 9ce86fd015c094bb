"""The live run through serial controllers: Hamlib 4.5.4's own backends (``rotctld -m 603``,
``-m 202``) in front of this project's device emulations on a pty, and this project's serial
drivers against the same emulations; plus the state machine driven phase by phase."""

import csv
import math
import os

import pytest

from hardware.clocks import RehearsalClock, SimClock
from hardware.drivers import RotctldRotator, SimRotator, open_rotator, parse_easycomm_position, parse_gs232_position
from hardware.session import (
    EXIT_INTERRUPTED,
    EXIT_NOT_ARRIVED,
    EXIT_OK,
    Phase,
    TrackOptions,
    TrackSession,
    link_budget,
    wrapped_deg,
)
from hardware.simulator import EasyCommIIDevice, GS232BDevice, Rot2ProgDevice, RotatorModel
from planner import LimitError
from planner.setpoints import read_setpoints

from hamlib_peers import Rotctld
from live_plans import write_plan

START = "2023-07-05T04:00:00Z"


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.fixture
def pty_device(request):
    made = []

    def make(cls, start_deg=(10.0, 5.0), rate_deg_s=(6.0, 6.0), **kw):
        master, slave = os.openpty()
        model = RotatorModel(list(rate_deg_s), [10.0, 10.0], start_deg=start_deg)
        dev = cls(model, master, **kw)
        made.append((dev, master, slave))
        return model, dev, os.ttyname(slave)
    yield make
    for dev, master, slave in made:
        dev.close()
        os.close(master)
        os.close(slave)


def _run_on(rot, plan, log, **options):
    """A session of ``plan`` on the open rotator ``rot``, started 1.5 s before its first row
    (lead 1 s); the rotator is closed after. Returns (session, result)."""
    try:
        s = TrackSession(plan, rot, log, clock=RehearsalClock(float(plan_start(plan)) - 1.5),
                         options=TrackOptions(lead_s=1.0, **options))
        return s, s.run()
    finally:
        rot.close()


def _run_rot2prog(path, plan, log, **options):
    """A session of ``plan`` on the Rot2Prog at ``path``, started 1.5 s before its first row."""
    return _run_on(open_rotator(f"rot2prog://{path}", mount=plan.mount), plan, log, **options)


def test_parsers_take_gs232a_gs232b_and_easycomm_equals_replies():
    assert parse_gs232_position(b"AZ=123  EL=045\r\n") == (123.0, 45.0)          # GS-232B
    assert parse_gs232_position(b"+0123+0045\r\n") == (123.0, 45.0)               # GS-232A
    assert parse_gs232_position(b"AZ=123.4 EL=45.6\r\n") == (123.4, 45.6)        # an EasyComm-style board
    assert parse_easycomm_position(b"AZ123.4 EL45.6\n") == (123.4, 45.6)
    assert parse_easycomm_position(b"AZ=123.4 EL=45.6\n") == (123.4, 45.6)
    assert wrapped_deg(400.0 - 40.0) == 0.0 and wrapped_deg(-350.0) == pytest.approx(10.0)


class GS232ADevice(GS232BDevice):
    """The emulation answering C2 as a GS-232A does: ``+0aaa+0eee``."""

    def reply(self, line):
        if line == "C2":
            q = self.model.position()
            return f"+0{int(round(q[0])) % 360:03d}+0{int(round(q[1])):03d}\r\n"
        return super().reply(line)


@pytest.mark.hamlib
@pytest.mark.realtime
def test_a_gs232a_reply_reads_the_same_through_hamlib_601_and_this_driver(pty_device):
    model, dev, path = pty_device(GS232ADevice, start_deg=(123.0, 45.0))
    peer = Rotctld(601, path)
    try:
        r = RotctldRotator("127.0.0.1", peer.port, timeout_s=3.0)
        assert r.get_position() == (123.0, 45.0)                 # Hamlib's gs232a backend parses it
        r.close()
    finally:
        peer.stop()
    rot = open_rotator(f"gs232b://{path}")
    try:
        assert rot.get_position() == (123.0, 45.0)               # and so does this project's driver
    finally:
        rot.close()


@pytest.mark.hamlib
@pytest.mark.realtime
def test_easycomm2_opens_at_19200_like_hamlib_and_refuses_a_negative_azimuth_like_hamlib(pty_device):
    model, dev, path = pty_device(EasyCommIIDevice)
    rot = open_rotator(f"easycomm2://{path}")
    try:
        assert rot.t._ser.baudrate == 19200
        with pytest.raises(LimitError, match="azimuth field -10.000 deg is outside the controller's travel 0..360"):
            rot.set_position([-10.0, 20.0])
    finally:
        rot.close()
    # Hamlib's 202 backend refuses the same position: nothing reaches the wire either
    peer = Rotctld(202, path)
    try:
        r = RotctldRotator("127.0.0.1", peer.port, timeout_s=3.0)
        mark = len(dev.received)
        from hardware.errors import ProtocolError
        with pytest.raises(ProtocolError, match="rotctld reported error"):
            r._send_position([-10.0, 20.0])
        info = r.describe()
        assert info.travel_deg == ((0.0, 360.0), (0.0, 180.0)) and info.resolution_deg == 0.1
        r.close()
    finally:
        peer.stop()
    assert b"AZ-" not in bytes(dev.received[mark:])


@pytest.mark.realtime
def test_a_reading_of_360_plus_reported_modulo_360_is_no_false_stall(pty_device, tmp_path):
    """GS-232B reports azimuth modulo 360: the dish past 360 deg reads back 000, 001, ... The follow
    error is wrapped, so a plan through 360 deg is tracked (this project's driver, rehearsal clock)."""
    model, dev, path = pty_device(GS232BDevice, start_deg=(358.0, 10.0))
    plan = read_setpoints(write_plan(tmp_path, START, (358.0, 10.0), (0.5, 0.0), 8, rate_hz=2.0))
    # margin 2 deg: the simulated servo overshoots whole-degree steps by up to 1 deg
    s, res = _run_on(open_rotator(f"gs232b://{path}", mount=plan.mount), plan, tmp_path / "wrap.csv", margin_deg=2.0)
    assert res.exit_code == EXIT_OK and res.tracked, res.summary()
    assert b"W361 010\r\r" in bytes(dev.received) and b"C2\r" in bytes(dev.received)
    track = [r for r in _rows(tmp_path / "wrap.csv") if r["event"] == "track"]
    assert max(float(r["meas_azimuth_deg"]) for r in track) > 360.0      # read 00x, logged as 36x
    # the budget: GS-232B whole degrees enter the tolerance
    assert s.budget.quantisation_deg == pytest.approx(math.sqrt(2) / 2)


def plan_start(plan):
    from hardware.session import plan_epoch_s
    return plan_epoch_s(plan) + plan.t_s[0]


@pytest.mark.hamlib
@pytest.mark.realtime
def test_ctrl_c_behind_hamlib_603_says_it_cannot_park(pty_device, tmp_path):
    model, dev, path = pty_device(GS232BDevice, start_deg=(20.0, 10.0))
    peer = Rotctld(603, path)
    plan = read_setpoints(write_plan(tmp_path, START, (20.0, 10.0), (0.5, 0.0), 20, rate_hz=1.0))
    r = RotctldRotator("127.0.0.1", peer.port, timeout_s=3.0, axes=plan.mount.axes)

    def operator(t_rel, err, meas):
        if t_rel >= 1.0:
            raise KeyboardInterrupt
    try:
        s = TrackSession(plan, r, tmp_path / "603.csv", clock=RehearsalClock(float(plan_start(plan)) - 3.0),
                         options=TrackOptions(lead_s=2.5, margin_deg=1.0), status=operator)
        res = s.run()
        r.close()
    finally:
        peer.stop()
    assert res.exit_code == EXIT_INTERRUPTED, res.summary()
    assert "not parked" in res.reason and "cannot park" in res.reason and "Hamlib model 603, GS-232B" in res.reason
    assert "rotator stopped and parked" not in res.reason
    events = [r["event"] for r in _rows(tmp_path / "603.csv")]
    assert events[-2:] == ["stop", "park-unavailable"]
    assert bytes(dev.received).endswith(b"S\r\r")                  # the stop reached the controller
    assert s.budget.info.resolution_deg == 1.0 and "GS-232B" in s.budget.info.resolution_source


@pytest.mark.realtime
def test_rot2prog_at_600_baud_reads_back_as_the_link_allows(pty_device, tmp_path):
    model, dev, path = pty_device(Rot2ProgDevice, start_deg=(30.0, 10.0), pulses_per_degree=2)
    plan = read_setpoints(write_plan(tmp_path, START, (30.0, 10.0), (0.1, 0.0), 6, rate_hz=10.0))
    rot = open_rotator(f"rot2prog://{path}", mount=plan.mount)
    try:
        info = rot.describe()
        assert info.resolution_deg == 0.5 and "2 pulse(s) per degree" in info.resolution_source
        assert info.command_s == pytest.approx(13 * 10 / 600) and info.readback_s > 25 * 10 / 600
        cmd_s, rb_s = link_budget(info, 0.1, rot.min_interval_s, TrackOptions())
        # commands and read-backs together fill at most 80 % of the 600 baud link
        assert info.command_s / cmd_s + info.readback_s / rb_s <= 0.8 and rb_s >= 1.0 and cmd_s >= 0.3
        s = TrackSession(plan, rot, tmp_path / "r2p.csv", clock=RehearsalClock(float(plan_start(plan)) - 1.5),
                         options=TrackOptions(lead_s=1.0, margin_deg=0.5))
        res = s.run()
    finally:
        rot.close()
    rows = _rows(tmp_path / "r2p.csv")
    track = [r for r in rows if r["event"] == "track"]
    measured = [r for r in track if r["readback_utc"]]
    sent = [r for r in track if r["sent_utc"]]
    assert len(track) == plan.t_s.size and res.rows_readback_failed == 0
    assert res.rows_without_readback == res.rows_readback_skipped == len(track) - len(measured) > 0
    assert len(measured) == pytest.approx(plan.t_s.size * 0.1 / rb_s, abs=1)
    assert len(sent) == pytest.approx(plan.t_s.size * 0.1 / cmd_s, abs=1)
    assert "link budget: 600 baud" in s.budget.lines()[2]
    assert res.exit_code == EXIT_OK, res.summary()


def test_the_state_machine_phase_by_phase(tmp_path):
    plan = read_setpoints(write_plan(tmp_path, START, (30.0, 10.0), (0.5, 0.2), 10, rate_hz=2.0))
    t0 = plan_start(plan)
    clock = SimClock(t0 - 120.0)
    axes = plan.mount.axes
    model = RotatorModel([a.max_rate_deg_s for a in axes], [a.max_accel_deg_s2 for a in axes], start_deg=(0.0, 0.0),
                         clock=clock.now)
    s = TrackSession(plan, SimRotator(model, axes=axes, clock=clock.now), tmp_path / "p.csv", clock=clock,
                     options=TrackOptions(lead_s=30.0))
    assert s.phase is Phase.CHECKS
    checked = s.check()
    assert s.phase is Phase.WAIT and checked.preposition_utc_s == pytest.approx(t0 - 30.0)
    assert s.due_utc_s() == checked.preposition_utc_s and not model.commands          # nothing sent yet
    clock.t = s.due_utc_s()
    assert s.step() is Phase.PREPOSITION
    assert s.step() is Phase.ARRIVAL and len(model.commands) == 1
    phases = []
    while s.phase is Phase.ARRIVAL:
        clock.t = max(clock.t, s.due_utc_s())
        phases.append(s.step())
    assert phases[-1] is Phase.TRACKING and s.latest is not None
    assert s.due_utc_s() == pytest.approx(t0)                  # tracking starts at the first setpoint's time
    clock.t = s.due_utc_s()
    s.step()
    assert s.latest.t_s == pytest.approx(0.0) and s.latest.error_deg < 0.5
    s.request_stop("proxy: client sent S", EXIT_INTERRUPTED, park=True)
    assert s.step() is Phase.DONE
    assert s.result.exit_code == EXIT_INTERRUPTED and "park commanded" in s.result.reason
    assert [c[1] for c in model.commands[-2:]] == ["stop", "park"]


def test_a_stuck_rotator_fails_arrival_with_its_own_code(tmp_path):
    plan = read_setpoints(write_plan(tmp_path, START, (30.0, 10.0), (0.5, 0.2), 10, rate_hz=2.0))
    clock = SimClock(plan_start(plan) - 60.0)
    axes = plan.mount.axes
    model = RotatorModel([a.max_rate_deg_s for a in axes], [a.max_accel_deg_s2 for a in axes], start_deg=(0.0, 0.0),
                         clock=clock.now)
    model.faults.stalled_axes = {1}
    s = TrackSession(plan, SimRotator(model, axes=axes, clock=clock.now), tmp_path / "a.csv", clock=clock)
    res = s.run()
    assert res.exit_code == EXIT_NOT_ARRIVED and "did not arrive" in res.reason and "10.00 deg" in res.reason
    events = [r["event"] for r in _rows(tmp_path / "a.csv")]
    assert events[0] == "preposition" and events[-2:] == ["not-arrived", "stop"] and "track" not in events


class SlowFirstEasyComm(EasyCommIIDevice):
    """EasyComm II whose first ``AZ EL`` goes unanswered (a busy controller): Hamlib 202 times out
    after 200 ms and rotctld answers RPRT -5, once."""

    missed = 0

    def reply(self, line):
        if line == "AZ EL" and self.missed == 0:
            self.missed += 1
            return None
        return super().reply(line)


@pytest.mark.hamlib
@pytest.mark.realtime
def test_one_lost_reply_before_motion_is_retried_not_fatal(pty_device, tmp_path):
    model, dev, path = pty_device(SlowFirstEasyComm, start_deg=(30.0, 10.0))
    peer = Rotctld(202, path)
    plan = read_setpoints(write_plan(tmp_path, START, (30.0, 10.0), (0.1, 0.0), 6, rate_hz=1.0))
    r = RotctldRotator("127.0.0.1", peer.port, timeout_s=3.0, axes=plan.mount.axes)
    try:
        s = TrackSession(plan, r, tmp_path / "202.csv", clock=RehearsalClock(float(plan_start(plan)) - 60.0))
        checked = s.check()
    finally:
        r.close()
        peer.stop()
    assert dev.missed == 1 and checked.slew_s == 0.0
    assert s.result.retries == 1 and any("retry before motion" in n and "RPRT -5" in n for n in s.result.notes)
    assert not model.commands                                # a check: nothing was sent


@pytest.mark.realtime
def test_a_stop_for_not_following_names_the_last_measured_error_between_read_backs(pty_device, tmp_path):
    """Rot2Prog at 600 baud reads back every ~1.1 s (10 Hz rows): the follow window runs out on a
    row without a read-back; the message gives the last measured error, not 'nan'."""
    model, dev, path = pty_device(Rot2ProgDevice, start_deg=(30.0, 10.0), rate_deg_s=(0.3, 0.3),   # a slow head
                                  pulses_per_degree=2)
    plan = read_setpoints(write_plan(tmp_path, START, (30.0, 10.0), (1.0, 0.0), 12, rate_hz=10.0))
    s, res = _run_rot2prog(path, plan, tmp_path / "slow.csv")
    assert res.exit_code == 3, res.summary()
    assert "nan" not in res.reason, res.reason
    rows = _rows(tmp_path / "slow.csv")
    measured = [r for r in rows if r["event"] == "track" and r["measured_error_deg"]]
    last = measured[-1]
    assert f"measured error {float(last['measured_error_deg']):.2f} deg (read back at t={float(last['t_s']):.1f} s)" \
        in res.reason, res.reason
    assert [r["event"] for r in rows][-2:] == ["not-following", "stop"]


@pytest.mark.hamlib
@pytest.mark.realtime
@pytest.mark.slow
def test_behind_hamlib_901_a_blocking_command_is_not_falling_behind(pty_device, tmp_path):
    """Hamlib's Rot2Prog backend reads the controller's status before each set_pos (600 baud and
    its write delays: 0.6 s). The 10 Hz rows after a command are that late; before, that counted
    as falling behind (> 0.5 s) on every command, and the run re-joined to LOS without tracking."""
    model, dev, path = pty_device(Rot2ProgDevice, start_deg=(30.0, 10.0), pulses_per_degree=2)
    peer = Rotctld(901, path)
    plan = read_setpoints(write_plan(tmp_path, START, (30.0, 10.0), (0.1, 0.0), 12, rate_hz=10.0))
    r = RotctldRotator("127.0.0.1", peer.port, timeout_s=5.0, axes=plan.mount.axes)
    try:
        s = TrackSession(plan, r, tmp_path / "901.csv", clock=RehearsalClock(float(plan_start(plan)) - 4.0),
                         options=TrackOptions(lead_s=3.5, margin_deg=1.0))
        res = s.run()
        r.close()
    finally:
        peer.stop()
    assert not [n for n in res.notes if n.startswith("fell behind")], res.notes
    rows = _rows(tmp_path / "901.csv")
    track = [r for r in rows if r["event"] == "track"]
    assert len(track) == plan.t_s.size and "rejoin" not in [r["event"] for r in rows], res.notes
    assert res.rows_measured >= 3 and res.exit_code == EXIT_OK, res.summary()
    # the final line is the log's truth: the rows without a read-back are counted (before: "0 rows
    # without a read-back" with 14 of 224 rows measured), the ones the budget skipped named as such
    measured = [r for r in track if r["readback_utc"]]
    assert res.rows_measured == len(measured) and res.tracking_rows == len(track)
    assert res.rows_without_readback == len(track) - len(measured) == res.rows_readback_skipped
    assert res.rows_readback_failed == 0
    assert (f"{len(track) - len(measured)} rows without a read-back (of {len(track)} tracking rows, {len(measured)} "
            f"measured; {len(track) - len(measured)} not asked: the link budget reads back every "
            f"{s.budget.readback_interval_s:.2f} s; 0 asked and not answered)") in res.summary()
    # 'late' counts commands sent late, from the log's own times (before: "112 rows late", every
    # row after a blocking 0.6 s set_pos, although no command went out late)
    late = [r for r in rows if r["sent_utc"] and r["event"] in ("track", "command")
            and _utc(r["sent_utc"]) - _utc(r["time_utc"]) > max(0.05, s.budget.cycle_s / 2)]
    assert res.commands_late == len(late) <= 1, res.summary()      # the first, if arrival ran past its time
    assert "rows late" not in res.summary()
    assert "measured: the slowest of 3 read-backs" in s.budget.lines()[2]
    assert f"budget {s.budget.info.readback_s * 1e3:.1f} ms" in res.summary()


def _utc(text):
    import orbit
    return float(orbit.to_seconds([text])[0])


@pytest.mark.realtime
@pytest.mark.slow
def test_read_backs_slower_than_the_budget_widen_the_read_back_interval(pty_device, tmp_path):
    """The budget's read-back time is an estimate before motion (600 baud bytes plus an assumed
    50 ms reply latency: 466.7 ms); a controller that takes 0.8 s to answer is measured as the run
    goes and the read-back interval widened to what the link then carries, and the final line
    states the time measured beside the budget's."""
    model, dev, path = pty_device(Rot2ProgDevice, start_deg=(30.0, 10.0), pulses_per_degree=2)
    model.faults.reply_delay_s = 0.8
    plan = read_setpoints(write_plan(tmp_path, START, (30.0, 10.0), (0.1, 0.0), 12, rate_hz=10.0))
    rot = open_rotator(f"rot2prog://{path}", mount=plan.mount)
    try:                                  # (the checks' own two read-backs take 1.6 s)
        s = TrackSession(plan, rot, tmp_path / "slow-replies.csv", clock=RehearsalClock(float(plan_start(plan)) - 5.0),
                         options=TrackOptions(lead_s=2.5, margin_deg=0.5))
        res = s.run()
    finally:
        rot.close()
    assert s.budget.info.readback_s == pytest.approx(25 * 10 / 600 + 0.05)
    notes = [n for n in res.notes if n.startswith("read-backs take")]
    assert len(notes) == 1 and "the budget assumed 466.7 ms (computed: 25 bytes at 600 baud" in notes[0], res.notes
    assert "instead of every 1.10 s" in notes[0] and res.readback_interval_s > 1.1 + 1e-9
    assert res.readback_median_s >= 0.8 and "budget 466.7 ms" in res.summary()
    track = [r for r in _rows(tmp_path / "slow-replies.csv") if r["event"] == "track"]
    times = [float(r["t_s"]) for r in track if r["readback_utc"]]
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert gaps and min(gaps[2:] or gaps) >= res.readback_interval_s - 1e-6, gaps
    assert res.exit_code == EXIT_OK, res.summary()


@pytest.mark.realtime
def test_rot2prog_truncation_is_a_whole_step_in_the_error_budget(pty_device, tmp_path):
    """Rot2Prog (this driver and Hamlib 901) truncates to its step: a plan held at (30.49, 10.49)
    is commanded as (30.0, 10.0) at 2 pulses per degree, 0.69 deg off. A half-step budget (0.354)
    stopped that healthy rotator as 'not following'; the budget is a whole step per axis."""
    model, dev, path = pty_device(Rot2ProgDevice, start_deg=(30.0, 10.0), pulses_per_degree=2)
    plan = read_setpoints(write_plan(tmp_path, START, (30.49, 10.49), (0.0, 0.0), 6, rate_hz=2.0))
    s, res = _run_rot2prog(path, plan, tmp_path / "trunc.csv")
    assert s.budget.quantisation_deg == pytest.approx(0.5 * math.sqrt(2)) and "truncated" in s.budget.lines()[1]
    track = [r for r in _rows(tmp_path / "trunc.csv") if r["event"] == "track" and r["measured_error_deg"]]
    assert track and min(float(r["measured_error_deg"]) for r in track) > 0.6      # truly 0.69 deg off
    assert res.exit_code == EXIT_OK, res.summary()


@pytest.mark.realtime
def test_gs232b_at_9600_baud_and_10_hz_reads_back_between_commands(pty_device, tmp_path):
    """A command (10 ms) and a read-back (70 ms) at 9600 baud overfill a 0.1 s row's share: the
    loop defers read-backs off command rows. The budget used to command every row, so the read-back
    it promised 'every 0.20 s' never came and a whole pass ran without one (exit 6)."""
    model, dev, path = pty_device(GS232BDevice, start_deg=(30.0, 10.0))
    plan = read_setpoints(write_plan(tmp_path, START, (30.0, 10.0), (0.5, 0.0), 4, rate_hz=10.0))
    s, res = _run_on(open_rotator(f"gs232b://{path}", mount=plan.mount), plan, tmp_path / "gs.csv", margin_deg=1.0)
    b = s.budget
    assert b.command_interval_s == pytest.approx(0.2) and b.readback_interval_s >= 0.2 - 1e-9
    track = [r for r in _rows(tmp_path / "gs.csv") if r["event"] == "track"]
    measured = [r for r in track if r["readback_utc"]]
    assert len(measured) >= plan.t_s.size * 0.1 / b.readback_interval_s - 2, res.summary()
    assert not any(r["readback_utc"] and r["sent_utc"] for r in track)     # never both in one row
    assert res.exit_code == EXIT_OK, res.summary()


def _received(dev, quiet_s=0.3):
    """What the emulation has read, once nothing more has come for ``quiet_s`` (its reader thread
    may still be taking the last bytes off the pty)."""
    import time
    seen, since = -1, time.monotonic()
    while time.monotonic() - since < quiet_s:
        if len(dev.received) != seen:
            seen, since = len(dev.received), time.monotonic()
        time.sleep(0.02)
    return bytes(dev.received)


def _gs232b_interrupted(path, plan, log, **options):
    """A session of ``plan`` on the GS-232B at ``path``, Ctrl-C once a second of it is tracked."""
    def operator(t_rel, err, meas):
        if t_rel >= 1.0:
            raise KeyboardInterrupt
    rot = open_rotator(f"gs232b://{path}", mount=plan.mount)
    try:
        s = TrackSession(plan, rot, log, clock=RehearsalClock(float(plan_start(plan)) - 1.5),
                         options=TrackOptions(lead_s=1.0, margin_deg=2.0, **options), status=operator)
        return s, s.run()
    finally:
        rot.close()


@pytest.mark.realtime
def test_ctrl_c_on_a_gs232b_stops_and_does_not_invent_a_park(pty_device, tmp_path):
    """GS-232B has no park command: Ctrl-C used to 'park' it by commanding (0, 0) (W000 000, a
    297 deg slew at the end of the ISS pass) that nobody chose. By default it is now stopped only,
    and the line says so (and how to name a park position)."""
    model, dev, path = pty_device(GS232BDevice, start_deg=(297.0, 10.0))
    plan = read_setpoints(write_plan(tmp_path, START, (297.0, 10.0), (0.5, 0.0), 10, rate_hz=2.0))
    s, res = _gs232b_interrupted(path, plan, tmp_path / "stop.csv")
    assert res.exit_code == EXIT_INTERRUPTED, res.summary()
    assert "not parked: gs232b cannot park" in res.reason and "--park A,B" in res.reason, res.reason
    assert s.park_line() == ("on Ctrl-C, SIGTERM or SIGHUP: stop only: gs232b has no park of its own (--park A,B "
                             "names a park position)")
    assert _received(dev).endswith(b"S\r\r") and b"W000 000" not in bytes(dev.received)
    assert [r["event"] for r in _rows(tmp_path / "stop.csv")][-2:] == ["stop", "park-unavailable"]


@pytest.mark.realtime
def test_a_park_position_is_commanded_where_it_is_named_and_said(pty_device, tmp_path):
    model, dev, path = pty_device(GS232BDevice, start_deg=(297.0, 10.0))
    plan = read_setpoints(write_plan(tmp_path, START, (297.0, 10.0), (0.5, 0.0), 10, rate_hz=2.0))
    s, res = _gs232b_interrupted(path, plan, tmp_path / "park.csv", park_deg=(280.0, 45.0))
    assert res.exit_code == EXIT_INTERRUPTED, res.summary()
    assert "parking at (280.00, 45.00) deg (--park" in res.reason, res.reason
    assert s.park_line() == "on Ctrl-C, SIGTERM or SIGHUP: stop, then park at (280.00, 45.00) deg (--park)"
    assert _received(dev).endswith(b"S\r\rW280 045\r\r")
    rows = _rows(tmp_path / "park.csv")
    assert [r["event"] for r in rows][-2:] == ["stop", "park"]
    assert (float(rows[-1]["cmd_azimuth_deg"]), float(rows[-1]["cmd_elevation_deg"])) == (280.0, 45.0)


@pytest.mark.parametrize("park, message", [
    ((600.0, 10.0), "--park 600,10: azimuth 600 deg is outside the mount's travel -180..540 deg"),
    ((460.0, 10.0), "--park 460,10: azimuth 460 deg is outside the rotator's travel -180..450 deg (GS-232B known "
                    "travel (Hamlib 4.5.4 model 603), gs232b)"),
    ((10.0, 10.0, 5.0), "--park 10,10,5: expected 2 finite joint angles (azimuth, elevation)")])
@pytest.mark.realtime
def test_a_park_outside_the_travel_is_refused_before_anything_moves(pty_device, tmp_path, park, message):
    from hardware.checks import Refused
    model, dev, path = pty_device(GS232BDevice, start_deg=(297.0, 10.0))
    plan = read_setpoints(write_plan(tmp_path, START, (297.0, 10.0), (0.5, 0.0), 10, rate_hz=2.0))
    rot = open_rotator(f"gs232b://{path}", mount=plan.mount)
    try:
        s = TrackSession(plan, rot, tmp_path / "r.csv", clock=RehearsalClock(float(plan_start(plan)) - 1.5),
                         options=TrackOptions(lead_s=1.0, park_deg=park))
        with pytest.raises(Refused, match="nothing was sent") as exc:
            s.check()
    finally:
        rot.close()
    assert message in str(exc.value), str(exc.value)
    assert b"W" not in bytes(dev.received) and not model.commands            # nothing moved


@pytest.mark.realtime
def test_the_proxys_park_on_a_gs232b_is_not_available_and_sends_nothing(pty_device, tmp_path):
    """A client's K through the proxy to a GS-232B (no park command) answered RPRT 0 and slewed to
    (0, 0); now RPRT -11 (not available, as Hamlib's 603 backend answers) and nothing is sent."""
    import orbit
    from hardware.clocks import RealClock
    from hardware.proxy import Proxy, ProxyLog
    from hardware.rotctl_protocol import RIG_ENAVAIL, RotctlError
    from planner.limits import load_mount

    from proxy_rehearsal import STATION
    model, dev, path = pty_device(GS232BDevice, start_deg=(297.0, 10.0))
    mount = load_mount("azel-4dps")
    rot = open_rotator(f"gs232b://{path}", mount=mount)
    log = ProxyLog(tmp_path / "proxy.log", RealClock())
    proxy = Proxy(rot, mount, orbit.load_elements(orbit.bundled_elements_path()).satellites, STATION,
                  clock=RealClock(), log=log, track_dir=tmp_path)
    try:
        with pytest.raises(RotctlError) as exc:
            proxy.park()
        assert exc.value.code == RIG_ENAVAIL
    finally:
        proxy.shutdown()
        rot.close()
        log.close()
    assert b"W" not in _received(dev) and not model.commands
    assert "gs232b has no park command of its own" in (tmp_path / "proxy.log").read_text()


@pytest.mark.realtime
def test_ctrl_c_during_a_rows_command_leaves_the_final_lines_counts_the_logs(pty_device, tmp_path):
    """A Ctrl-C / SIGTERM / SIGHUP arriving while a tracking row's command is on the wire (the
    signal raises there) ends the run before that row is logged. Its read-back was already counted
    'not asked': behind rotctld -m 603, '12 rows without a read-back (of 17 tracking rows, 6
    measured; 12 not asked ...)' with 11 in the log. The final line counts the logged rows."""
    model, dev, path = pty_device(GS232BDevice, start_deg=(30.0, 10.0))
    plan = read_setpoints(write_plan(tmp_path, START, (30.0, 10.0), (0.5, 0.0), 4, rate_hz=10.0))
    rot = open_rotator(f"gs232b://{path}", mount=plan.mount)
    sends = {"n": 0}
    original = rot._send_position

    def send(q_deg):
        sends["n"] += 1
        if sends["n"] == 8:                # a few commands into the tracking rows
            raise KeyboardInterrupt
        return original(q_deg)
    rot._send_position = send
    _, res = _run_on(rot, plan, tmp_path / "int.csv", margin_deg=1.0)
    assert res.exit_code == EXIT_INTERRUPTED, res.summary()
    track = [r for r in _rows(tmp_path / "int.csv") if r["event"] == "track"]
    measured = [r for r in track if r["readback_utc"]]
    assert res.tracking_rows == len(track) and res.rows_measured == len(measured) > 0, res.summary()
    assert res.rows_without_readback == len(track) - len(measured), res.summary()
    assert res.rows_readback_skipped + res.rows_readback_failed == res.rows_without_readback, res.summary()
