"""Time parameterisation with Ruckig (the only module that imports it).

* ``segment_setpoints``: jerk-limited setpoints at the controller rate on the optimised motion:
  each controller step is an offline Ruckig trajectory between consecutive setpoint states with
  ``minimum_duration`` equal to the step, and it must fit its slot (a longer time-optimal
  duration means the motion is not followable and raises ``LimitError``); the steps run in the
  compiled loop (``planner/_loops.cpp``, Ruckig's C++ library), ``_segment_steps_py`` (Ruckig's
  Python module) is their reference, bit for bit, and their stand-in when it is not built.
* ``servo_run``: ideal rate/acceleration/jerk-limited servos (Ruckig in online mode, one update
  per control cycle, one DOF per axis) that the baselines drive, as a real rotator would be
  driven, through a whole table of targets at once, one controller per mount (sweeps run many
  passes in one call); the loop is compiled (``planner/_loops.cpp``, on Ruckig's C++ library);
  ``ServoSimulator``: one mount's axes stepped cycle by cycle on Ruckig's Python module, the
  reference the compiled loop is tested against bit for bit (and its stand-in when not built).

Ruckig community edition: ``Ruckig(dofs)`` or ``Ruckig(dofs, cycle_s)``, never with waypoints
(that path calls a remote service). ``calculate``/``update`` return ``Result.Working`` (or
``Result.Finished``) on success.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Literal, Sequence, overload

import numpy as np
from numpy.typing import ArrayLike
from ruckig import InputParameter, OutputParameter, Result, Ruckig, RuckigError, Synchronization, Trajectory

from ._compiled import loops as _loops
from .errors import LimitError
from .limits import AxisLimits

_OK = (Result.Working, Result.Finished)
SERVO_SPAN_S = 1000.0     # the servo model aims at most this many seconds of full rate ahead
SOFT_MARGIN_DEG = 0.05   # the simulated servo keeps this far inside the travel

Vector = Sequence[float] | np.ndarray     # one value per axis


def _limits_into(inp: InputParameter, axes: Sequence[AxisLimits]) -> None:
    inp.max_velocity = [a.max_rate_deg_s for a in axes]
    inp.max_acceleration = [a.max_accel_deg_s2 for a in axes]
    inp.max_jerk = [a.max_jerk_deg_s3 for a in axes]


def segment_setpoints(knot_t_s: np.ndarray, knot_q: np.ndarray, knot_v: np.ndarray, knot_a: np.ndarray,
                      axes: tuple[AxisLimits, ...], sample_t_s: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions, rates and accelerations (each (M, n)) at ``sample_t_s`` inside the knot span.

    The knots are states of a triple integrator with constant jerk between them; the setpoint
    states at the controller instants lie on that motion. Every controller interval is then
    produced by Ruckig from one setpoint state to the next with ``minimum_duration`` equal to
    the interval: the result must be Working and its time-optimal duration must fit the slot,
    which proves the step is followable within the rate, acceleration and jerk limits. Knot
    states are clipped into the limits by at most 1e-9 relative (solver round-off); anything
    beyond raises LimitError naming the knot.
    """
    vmax = np.array([a.max_rate_deg_s for a in axes])
    amax = np.array([a.max_accel_deg_s2 for a in axes])
    for name, x, lim in (("rate", knot_v, vmax), ("acceleration", knot_a, amax)):
        over = np.abs(x) > lim * (1 + 1e-9)
        if over.any():
            k, i = np.argwhere(over)[0]
            raise LimitError(f"knot {k} at t={knot_t_s[k]:.3f} s: axis '{axes[i].name}' {name} {x[k, i]:.10g} "
                             f"exceeds {lim[i]:.10g}", axis=axes[i].name, sample=int(k), value_deg=float(x[k, i]))
    knot_v = np.clip(knot_v, -vmax, vmax)
    knot_a = np.clip(knot_a, -amax, amax)
    # the constant-jerk motion between knots, evaluated at the sample instants
    h = np.diff(knot_t_s)
    jerk = np.diff(knot_a, axis=0) / h[:, None]
    seg = np.clip(np.searchsorted(knot_t_s, sample_t_s, side="right") - 1, 0, knot_t_s.size - 2)
    tau = (sample_t_s - knot_t_s[seg])[:, None]
    q0, v0, a0, j = knot_q[seg], knot_v[seg], knot_a[seg], jerk[seg]
    out_q = q0 + v0 * tau + a0 * tau ** 2 / 2 + j * tau ** 3 / 6
    out_v = v0 + a0 * tau + j * tau ** 2 / 2
    out_a = a0 + j * tau
    out_v = np.where(np.abs(out_v) <= vmax * (1 + 1e-9), np.clip(out_v, -vmax, vmax), out_v)
    out_a = np.where(np.abs(out_a) <= amax * (1 + 1e-9), np.clip(out_a, -amax, amax), out_a)
    # Ruckig produces each controller step and confirms it fits its slot (compiled, or in Python)
    lims = [np.array([getattr(a, f) for a in axes], float) for f in ("max_rate_deg_s", "max_accel_deg_s2",
                                                                      "max_jerk_deg_s3")]
    t = np.ascontiguousarray(sample_t_s, float)
    out_q, out_v, out_a = (np.ascontiguousarray(x, float) for x in (out_q, out_v, out_a))
    fail = (_loops.segment(t, out_q, out_v, out_a, *lims) if _loops is not None else
            _segment_steps_py(t, out_q, out_v, out_a, axes))
    if fail is not None:
        k, kind, duration, result, message = fail
        if kind == 0:
            raise LimitError(f"step t={t[k]:.3f}..{t[k + 1]:.3f} s: the motion leaves the limits "
                             f"({message.strip()})", sample=int(k))
        raise LimitError(f"step t={t[k]:.3f}..{t[k + 1]:.3f} s needs {duration:.4f} s within the limits, its "
                         f"slot is {t[k + 1] - t[k]:.4f} s (Ruckig: {Result(result)})", sample=int(k))
    return out_q, out_v, out_a


def _segment_steps_py(t: np.ndarray, out_q: np.ndarray, out_v: np.ndarray, out_a: np.ndarray,
                      axes: Sequence[AxisLimits]) -> tuple[int, int, float, int, str] | None:
    """The reference of the compiled ``_loops.segment``: each step from row k to row k + 1 an
    offline Ruckig trajectory with ``minimum_duration`` the interval (Ruckig's Python module), rows
    1.. overwritten with where it ends; None, or the first failing step as (k, kind, duration,
    result, message): kind 0, Ruckig raised; kind 1, its result or duration does not fit."""
    n = len(axes)
    otg = Ruckig(n)
    inp = InputParameter(n)
    _limits_into(inp, axes)
    traj = Trajectory(n)
    for k in range(t.size - 1):
        dt = float(t[k + 1] - t[k])
        inp.current_position, inp.current_velocity, inp.current_acceleration = (
            out_q[k].tolist(), out_v[k].tolist(), out_a[k].tolist())
        inp.target_position, inp.target_velocity, inp.target_acceleration = (
            out_q[k + 1].tolist(), out_v[k + 1].tolist(), out_a[k + 1].tolist())
        inp.minimum_duration = dt
        try:
            result = otg.calculate(inp, traj)
        except RuckigError as exc:
            return k, 0, 0.0, 0, str(exc)
        if result not in _OK or traj.duration > dt * (1 + 1e-6) + 1e-9:
            return k, 1, float(traj.duration), int(result.value), ""
        p, v, a = traj.at_time(dt)
        out_q[k + 1], out_v[k + 1], out_a[k + 1] = p, v, a
    return None


def servo_run(axes_cols: tuple[AxisLimits, ...], cycle_s: float, q0: ArrayLike, targets_q: np.ndarray,
              targets_v: np.ndarray | None = None, *, starts: ArrayLike | None = None, rows: ArrayLike | None = None,
              v0: ArrayLike | None = None, a0: ArrayLike | None = None, states: bool = True,
              peaks: ArrayLike | None = None) -> tuple[np.ndarray, ...]:
    """Ideal jerk-limited servos through a table of targets: Ruckig's online update once per cycle,
    ``Synchronization.No`` (each axis chases its own target), with the target rules of
    ``ServoSimulator._rules``, one controller per group of columns. Bit for bit what
    ``ServoSimulator.step`` gives row by row (tests/test_plan.py, tests/test_sweep.py), in the
    compiled loop ``planner._loops`` (Ruckig's C++ library, as the ruckig wheel ships it).

    ``axes_cols`` gives each column's limits, ``targets_q`` (N, n) and ``targets_v`` (N, n, or None:
    position targets only) the targets, row 0 being the start state ``q0`` (and ``v0``, ``a0``,
    default rest). ``starts`` (G + 1,) are the groups' first columns (default: one group) and
    ``rows`` (G,) how many rows each runs (default all; rows past a group's own are left unset).
    Returns (q, v, a), each (N, n); with ``states=False``, (q, fastest) instead: each column's
    largest |rate| over its rows and, for the groups ``peaks`` (G,) flags (default all), anywhere
    on the profiles Ruckig planned for it (also the parts later cycles replaced); inf without the
    compiled loop (not known there)."""
    targets_q = np.ascontiguousarray(targets_q, float)
    N, n = targets_q.shape
    if len(axes_cols) != n or np.size(q0) != n:
        raise ValueError(f"servo_run: {n} target columns, {len(axes_cols)} axes and {np.size(q0)} start angles; "
                         "expected one axis and one start angle per column")
    starts = np.array([0, n], np.int64) if starts is None else np.ascontiguousarray(starts, np.int64)
    rows = np.full(starts.size - 1, N, np.int64) if rows is None else np.ascontiguousarray(rows, np.int64)
    q0 = np.asarray(q0, float)
    v0 = np.zeros(n) if v0 is None else np.asarray(v0, float)
    a0 = np.zeros(n) if a0 is None else np.asarray(a0, float)
    tv = None if targets_v is None else np.ascontiguousarray(targets_v, float)
    q = np.empty((N, n))
    v = np.empty((N, n)) if states else None
    a = np.empty((N, n)) if states else None
    fastest = None if states else np.empty(n)
    lo = np.array([x.min_deg + SOFT_MARGIN_DEG for x in axes_cols])
    hi = np.array([x.max_deg - SOFT_MARGIN_DEG for x in axes_cols])
    vmax, amax, jmax = (np.array([getattr(x, k) for x in axes_cols], float)
                        for k in ("max_rate_deg_s", "max_accel_deg_s2", "max_jerk_deg_s3"))
    if _loops is not None:
        _loops.run(targets_q, tv, lo, hi, vmax, amax, jmax, q0, v0, a0, starts, rows, float(cycle_s), SERVO_SPAN_S,
                   q, v, a, fastest, None if peaks is None else np.ascontiguousarray(peaks, np.int64))
    else:                       # not built: the same motion from ServoSimulator.step, row by row
        for g, m in enumerate(rows.tolist()):
            c = slice(int(starts[g]), int(starts[g + 1]))
            servo = ServoSimulator(tuple(axes_cols[c]), cycle_s, q0[c], v0[c], a0[c])
            out = [servo.state] + [tuple(map(np.asarray, servo.step(targets_q[k, c], None if tv is None else tv[k, c])))
                                   for k in range(1, m)]
            qg, vg, ag = (np.array(x) for x in zip(*out))
            q[:m, c] = qg
            if states:
                assert v is not None and a is not None
                v[:m, c], a[:m, c] = vg, ag
            else:
                assert fastest is not None
                fastest[c] = np.inf
    if states:
        assert v is not None and a is not None
        return q, v, a
    assert fastest is not None
    return q, fastest


class ServoSimulator:
    """One mount's axes as an ideal jerk-limited servo: Ruckig's own online ``update`` once per
    cycle, ``Synchronization.No``, with the target rules below in plain floats per axis. ``step``
    is the reference of the compiled loop (``servo_run``, which ``run`` calls): the same rules in
    the same arithmetic, on the same Ruckig."""

    def __init__(self, axes: tuple[AxisLimits, ...], cycle_s: float, q0: Vector, v0: Vector | None = None,
                 a0: Vector | None = None) -> None:
        n = len(axes)
        self.n = n
        self._otg = Ruckig(n, cycle_s)
        self._inp = InputParameter(n)
        self._out = OutputParameter(n)
        _limits_into(self._inp, axes)
        self._inp.synchronization = Synchronization.No    # each axis chases its target on its own
        self._inp.current_position = list(map(float, q0))
        self._inp.current_velocity = [0.0] * n if v0 is None else list(map(float, v0))
        self._inp.current_acceleration = [0.0] * n if a0 is None else list(map(float, a0))
        self._vmax = [a.max_rate_deg_s for a in axes]
        self._amax = [a.max_accel_deg_s2 for a in axes]
        self._jmax = [a.max_jerk_deg_s3 for a in axes]
        self._lo = [a.min_deg + SOFT_MARGIN_DEG for a in axes]
        self._hi = [a.max_deg - SOFT_MARGIN_DEG for a in axes]
        self._cycle_s = float(cycle_s)
        self._zeros = [0.0] * n
        self._axes = tuple(axes)

    def _rules(self, i: int, target_q: float, target_v: float | None, qi: float, vi: float,
               ai: float) -> tuple[float, float]:
        """Axis i's targets for the cycle. Like a real controller with soft limits: the target is
        clipped into the travel less a margin (SOFT_MARGIN_DEG); a target further than
        SERVO_SPAN_S at full rate is approached through a nearer one on the way (the motion is the
        same, full rate toward it: Ruckig refuses profiles longer than about 7,600 s, Result -101,
        which a 0.01 deg/s axis needs for 76 deg); a target rate that cannot be reached before the
        target position is lowered (else the time-optimal profile would back away first for a
        run-up); and the axis brakes for a limit when its current motion would reach it within a
        cycle. ``planner/_loops.cpp`` (``run_group``) holds the same rules in C++, the same
        arithmetic in the same order: change both (tests/test_plan.py compares them bit for bit)."""
        lo, hi = self._lo[i], self._hi[i]
        amax, jmax, vmax = self._amax[i], self._jmax[i], self._vmax[i]
        span = vmax * SERVO_SPAN_S
        tq = min(max(min(max(float(target_q), lo), hi), qi - span), qi + span)
        tv = 0.0 if target_v is None else min(max(float(target_v), -vmax), vmax)
        if tv != 0.0:
            room = (hi - tq) if tv > 0 else (tq - lo)
            stop_room = max(room - amax * amax / (jmax * jmax) * abs(tv), 0.0)
            tv = math.copysign(min(abs(tv), 0.5 * math.sqrt(2.0 * amax * stop_room)), tv)
            if (tv > 0) == (tq > qi):
                d = abs(tq - qi)
                reach = 0.7 * min(math.sqrt(2.0 * amax * d), math.pow(d * d * jmax, 1.0 / 3.0))
                tv = math.copysign(min(abs(tv), max(reach, abs(vi))), tv)
        if vi != 0.0:
            brake = 1.2 * (vi * vi / (2 * amax) + abs(vi) * amax / jmax + ai * ai / jmax) + abs(vi) * self._cycle_s
            to_limit = (hi - qi) if vi > 0 else (qi - lo)
            if brake >= to_limit and (vi > 0) == (tq > qi):
                tq, tv = (hi if vi > 0 else lo), 0.0
        return tq, tv

    def _update(self, tq_out: list[float], tv_out: list[float]) -> tuple[list[float], list[float], list[float]]:
        inp = self._inp
        inp.target_position = tq_out
        inp.target_velocity = tv_out
        inp.target_acceleration = self._zeros
        try:
            result = self._otg.update(inp, self._out)
        except ValueError as exc:          # a Ruckig error code the binding has no Result for
            raise RuntimeError(f"Ruckig servo update failed: {exc}") from None
        if result not in _OK:
            raise RuntimeError(f"Ruckig servo update failed: {result}")
        self._out.pass_to_input(inp)
        return self._out.new_position, self._out.new_velocity, self._out.new_acceleration

    def step(self, target_q: Sequence[float] | np.ndarray,
             target_v: Sequence[float] | np.ndarray | None = None) -> tuple[list[float], list[float], list[float]]:
        """Advance one cycle toward (target_q, target_v); returns the new (q, v, a) as lists."""
        inp = self._inp
        q, v, a = inp.current_position, inp.current_velocity, inp.current_acceleration
        tq_out: list[float] = []
        tv_out: list[float] = []
        for i in range(self.n):
            tq, tv = self._rules(i, target_q[i], None if target_v is None else target_v[i], q[i], v[i], a[i])
            tq_out.append(tq)
            tv_out.append(tv)
        return self._update(tq_out, tv_out)

    def run(self, targets_q: np.ndarray, targets_v: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """``step`` toward every row of ``targets_q`` (and ``targets_v``) after the first (the start
        state); returns q, v, a, each (N, n), row 0 the start: ``servo_run`` (the compiled loop) from
        this servo's state, bit for bit what ``step`` gives row by row. The servo is left as it was."""
        q0, v0, a0 = self.state
        return servo_run(self._axes, self._cycle_s, q0, targets_q, targets_v, v0=v0, a0=a0)

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.array(self._inp.current_position), np.array(self._inp.current_velocity),
                np.array(self._inp.current_acceleration))


_JOIN_HORIZON_CAP_S = 86400.0          # a join longer than a day is no join


# a plan's (q, v, a) at a plan time
PlanState = Callable[[float], tuple[Vector, Vector, Vector]]


def _join_onto_plan(otg: Any, inp: Any, traj: Any) -> None:
    """Ruckig's time-optimal join (``inp`` set up) into ``traj``; LimitError, saying why, when there is none."""
    try:
        result = otg.calculate(inp, traj)
    except RuckigError as exc:
        raise LimitError(f"no jerk-limited join onto the plan: {str(exc).strip()}") from None
    if result not in _OK:
        raise LimitError(f"no jerk-limited join onto the plan (Ruckig: {result})")


@overload

def join(axes: tuple[AxisLimits, ...], start_q: Vector, plan_state: PlanState, t_now: float, cycle_s: float, *,
         iterations: int = 4, start_v: Vector | None = None, start_a: Vector | None = None,
         horizon_only: Literal[False] = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...
@overload
def join(axes: tuple[AxisLimits, ...], start_q: Vector, plan_state: PlanState, t_now: float, cycle_s: float, *,
         iterations: int = 4, start_v: Vector | None = None, start_a: Vector | None = None,
         horizon_only: Literal[True]) -> float: ...
def join(axes: tuple[AxisLimits, ...], start_q: Vector, plan_state: PlanState, t_now: float, cycle_s: float, *,
         iterations: int = 4, start_v: Vector | None = None, start_a: Vector | None = None,
         horizon_only: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | float:
    """A jerk-limited join from ``start_q`` (at rest, or moving at ``start_v``, ``start_a``) onto a
    moving plan.

    ``plan_state(t)`` gives the plan's (q, v, a) at plan time t. The join lands on the plan at
    t_now + T: the plan's state at that very instant, reached in T by Ruckig (``minimum_duration``).
    T is found by fixed-point iteration on Ruckig's time-optimal duration, and, when that has not
    converged (a plan that runs away near the join's own top rate, as a take-over near the zenith
    does), by a search outward then bisection for a T whose state Ruckig reaches within T.
    Returns (t, q, v, a) samples every ``cycle_s`` from t_now to the landing time; with
    ``horizon_only``, the landing's time from t_now alone (seconds).
    """
    n = len(axes)
    otg = Ruckig(n)
    inp = InputParameter(n)
    _limits_into(inp, axes)
    traj = Trajectory(n)
    inp.current_position = list(map(float, start_q))
    inp.current_velocity = [0.0] * n if start_v is None else list(map(float, start_v))
    inp.current_acceleration = [0.0] * n if start_a is None else list(map(float, start_a))
    vmax = np.array(inp.max_velocity)
    amax = np.array(inp.max_acceleration)

    def target(horizon: float) -> None:
        q, v, a = plan_state(t_now + horizon)
        inp.target_position = list(map(float, q))
        inp.target_velocity = np.clip(v, -vmax, vmax).tolist()
        inp.target_acceleration = np.clip(a, -amax, amax).tolist()

    def duration(horizon: float) -> float:
        """Ruckig's time-optimal duration onto the plan's state at t_now + horizon."""
        target(horizon)
        _join_onto_plan(otg, inp, traj)
        return traj.duration

    horizon = cycle_s
    d = duration(horizon)
    for _ in range(iterations):
        if d <= horizon:
            break
        horizon = d + 0.25 * cycle_s          # approached from above: a landing the join reaches in time
        d = duration(horizon)
    if d > horizon:
        lo, step = horizon, max(1.0, cycle_s)
        while True:
            hi = lo + step
            if duration(hi) <= hi:
                break
            if hi > _JOIN_HORIZON_CAP_S:
                raise LimitError(f"no jerk-limited join onto the plan lands within {_JOIN_HORIZON_CAP_S:.0f} s "
                                 f"from {tuple(round(float(x), 2) for x in start_q)} deg")
            lo, step = hi, 2.0 * step
        while hi - lo > 0.5 * cycle_s:
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if duration(mid) <= mid else (mid, hi)
        horizon = hi
    if horizon_only:
        return horizon
    target(horizon)
    inp.minimum_duration = horizon
    otg.calculate(inp, traj)
    ts = np.arange(0.0, traj.duration + 1e-9, cycle_s)
    out = np.array([np.concatenate(traj.at_time(float(t))) for t in ts]).reshape(ts.size, 3, n)
    return t_now + ts, out[:, 0], out[:, 1], out[:, 2]


def join_path(axes: tuple[AxisLimits, ...], start: np.ndarray, landing: np.ndarray, horizon_s: float,
              at_s: np.ndarray) -> np.ndarray:
    """The positions (M, n) at the offsets ``at_s`` (seconds from the start, inside 0..horizon_s) of
    the jerk-limited motion from ``start`` ((3, n): q, v, a) that lands on ``landing`` ((3, n)) in
    exactly ``horizon_s`` (Ruckig, ``minimum_duration``): the path ``join`` finds, taken again at
    the instants asked for once its landing time is known."""
    n = len(axes)
    otg = Ruckig(n)
    inp = InputParameter(n)
    _limits_into(inp, axes)
    traj = Trajectory(n)
    vmax, amax = np.array(inp.max_velocity), np.array(inp.max_acceleration)
    inp.current_position, inp.current_velocity, inp.current_acceleration = (list(map(float, x)) for x in start)
    inp.target_position = list(map(float, landing[0]))
    inp.target_velocity = np.clip(landing[1], -vmax, vmax).tolist()
    inp.target_acceleration = np.clip(landing[2], -amax, amax).tolist()
    inp.minimum_duration = float(horizon_s)
    _join_onto_plan(otg, inp, traj)
    d = traj.duration
    return np.array([traj.at_time(float(min(max(t, 0.0), d)))[0] for t in np.asarray(at_s, float)]).reshape(-1, n)


def stopping_positions(axes: tuple[AxisLimits, ...], q: Vector, v: Vector, a: Vector) -> np.ndarray:
    """Where each axis comes to rest from (q, v, a) braking as hard as its limits allow (Ruckig's
    velocity interface to zero rate and acceleration, per axis on its own): the travel a moving
    state needs before it can be held."""
    from ruckig import ControlInterface
    n = len(axes)
    otg = Ruckig(n)
    inp = InputParameter(n)
    _limits_into(inp, axes)
    inp.control_interface = ControlInterface.Velocity
    inp.synchronization = Synchronization.No
    inp.current_position = list(map(float, q))
    inp.current_velocity = list(map(float, v))
    inp.current_acceleration = list(map(float, a))
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    traj = Trajectory(n)
    try:
        result = otg.calculate(inp, traj)
    except RuckigError as exc:
        raise LimitError(f"no braking profile from rate {tuple(v)}, acceleration {tuple(a)}: "
                         f"{str(exc).strip()}") from None
    if result not in _OK:
        raise LimitError(f"no braking profile from rate {tuple(v)}, acceleration {tuple(a)} (Ruckig: {result})")
    return np.array([traj.at_time(float(d))[0][i] for i, d in enumerate(traj.independent_min_durations)])
