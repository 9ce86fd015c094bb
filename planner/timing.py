"""Time parameterisation with Ruckig (the only module that imports it).

* ``segment_setpoints``: jerk-limited setpoints at the controller rate on the optimised motion:
  each controller step is an offline Ruckig trajectory between consecutive setpoint states with
  ``minimum_duration`` equal to the step, and it must fit its slot (a longer time-optimal
  duration means the motion is not followable and raises ``LimitError``).
* ``ServoBatch``: ideal rate/acceleration/jerk-limited servos (Ruckig in online mode, one
  update per control cycle, one DOF per axis) that the baselines drive, as a real rotator would
  be driven (sweeps batch many passes); ``ServoSimulator``: one mount's axes on Ruckig's own
  online update, bit for bit what a batch group gives (the baselines of a plan).

Ruckig community edition: ``Ruckig(dofs)`` or ``Ruckig(dofs, cycle_s)``, never with waypoints
(that path calls a remote service). ``calculate``/``update`` return ``Result.Working`` (or
``Result.Finished``) on success.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig, RuckigError, Synchronization, Trajectory

from .errors import LimitError
from .limits import AxisLimits

_OK = (Result.Working, Result.Finished)
SERVO_SPAN_S = 1000.0     # the servo model aims at most this many seconds of full rate ahead
SOFT_MARGIN_DEG = 0.05   # the simulated servo keeps this far inside the travel


def _limits_into(inp, axes: tuple[AxisLimits, ...]):
    inp.max_velocity = [a.max_rate_deg_s for a in axes]
    inp.max_acceleration = [a.max_accel_deg_s2 for a in axes]
    inp.max_jerk = [a.max_jerk_deg_s3 for a in axes]


def segment_setpoints(knot_t_s: np.ndarray, knot_q: np.ndarray, knot_v: np.ndarray, knot_a: np.ndarray,
                      axes: tuple[AxisLimits, ...], sample_t_s: np.ndarray):
    """Positions, rates and accelerations (each (M, n)) at ``sample_t_s`` inside the knot span.

    The knots are states of a triple integrator with constant jerk between them; the setpoint
    states at the controller instants lie on that motion. Every controller interval is then
    produced by Ruckig from one setpoint state to the next with ``minimum_duration`` equal to
    the interval: the result must be Working and its time-optimal duration must fit the slot,
    which proves the step is followable within the rate, acceleration and jerk limits. Knot
    states are clipped into the limits by at most 1e-9 relative (solver round-off); anything
    beyond raises LimitError naming the knot.
    """
    n = len(axes)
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
    # Ruckig produces each controller step and confirms it fits its slot
    otg = Ruckig(n)
    inp = InputParameter(n)
    _limits_into(inp, axes)
    traj = Trajectory(n)
    for k in range(sample_t_s.size - 1):
        dt = float(sample_t_s[k + 1] - sample_t_s[k])
        inp.current_position, inp.current_velocity, inp.current_acceleration = (
            out_q[k].tolist(), out_v[k].tolist(), out_a[k].tolist())
        inp.target_position, inp.target_velocity, inp.target_acceleration = (
            out_q[k + 1].tolist(), out_v[k + 1].tolist(), out_a[k + 1].tolist())
        inp.minimum_duration = dt
        try:
            result = otg.calculate(inp, traj)
        except RuckigError as exc:
            raise LimitError(f"step t={sample_t_s[k]:.3f}..{sample_t_s[k + 1]:.3f} s: the motion leaves the "
                             f"limits ({str(exc).strip()})", sample=int(k)) from None
        if result not in _OK or traj.duration > dt * (1 + 1e-6) + 1e-9:
            raise LimitError(f"step t={sample_t_s[k]:.3f}..{sample_t_s[k + 1]:.3f} s needs {traj.duration:.4f} s "
                             f"within the limits, its slot is {dt:.4f} s (Ruckig: {result})", sample=int(k))
        p, v, a = traj.at_time(dt)
        out_q[k + 1], out_v[k + 1], out_a[k + 1] = p, v, a
    return out_q, out_v, out_a


class ServoBatch:
    """Ideal jerk-limited servos, one per degree of freedom, stepped together every ``cycle_s``
    toward commanded target states: Ruckig's online update, with ``Synchronization.No`` (each DOF
    chases its own target), for many mounts at once.

    ``groups`` (n,) names the controller each DOF belongs to (one mount's axes: default, all
    DOFs one group). A group re-plans exactly when Ruckig's online ``update`` would for it alone:
    when any of its targets changed since the last cycle; otherwise it goes on along the
    trajectory planned last, sampled at the time elapsed since (the same sums of ``cycle_s``).
    So a batch of many mounts gives each one, bit for bit, what it gets on its own.

    Limits are per DOF: arrays (n,) of travel, rate, acceleration and jerk. The step rules are
    vectorised over the DOFs (see ``step``)."""

    def __init__(self, min_deg, max_deg, rate_deg_s, accel_deg_s2, jerk_deg_s3, cycle_s: float, q0, v0=None,
                 a0=None, groups=None):
        self._lo, self._hi = (np.asarray(x, float).copy() for x in (min_deg, max_deg))
        self._vmax, self._amax, self._jmax = (np.asarray(x, float).copy() for x in (rate_deg_s, accel_deg_s2,
                                                                                  jerk_deg_s3))
        n = self._lo.size
        self.n = n
        self._groups = np.zeros(n, np.int64) if groups is None else np.unique(np.asarray(groups), return_inverse=True)[1]
        self._n_groups = int(self._groups.max()) + 1 if n else 0
        self._q = np.asarray(q0, float).copy()
        self._v = np.zeros(n) if v0 is None else np.asarray(v0, float).copy()
        self._a = np.zeros(n) if a0 is None else np.asarray(a0, float).copy()
        self._cycle_s = float(cycle_s)
        self._last = None                  # the targets of the last cycle (tq, tv)
        self._owner = np.full(n, -1)       # the plan each DOF follows
        self._plans = {}                   # id: [trajectory, dof indices, time elapsed]
        self._next_id = 0
        self._solvers = {}

    def _solver(self, m: int):
        if m not in self._solvers:
            inp = InputParameter(m)
            inp.synchronization = Synchronization.No
            self._solvers[m] = (Ruckig(m, self._cycle_s), inp)
        return self._solvers[m]

    def step(self, target_q, target_v=None):
        """Advance one cycle toward (target_q, target_v); returns the new (q, v, a), arrays (n,).

        Like a real controller with soft limits, targets are clipped into the travel less a
        margin (SOFT_MARGIN_DEG); a target rate that cannot be reached before the target
        position is lowered (else the time-optimal profile would back away first for a run-up);
        and the axis brakes for a limit when its current motion would reach it within a cycle.
        """
        q, v, a = self._q, self._v, self._a
        lo, hi = self._lo + SOFT_MARGIN_DEG, self._hi - SOFT_MARGIN_DEG
        amax, jmax, vmax = self._amax, self._jmax, self._vmax
        tq = np.minimum(np.maximum(np.asarray(target_q, float), lo), hi)
        # a target further than SERVO_SPAN_S at full rate is approached through a nearer one on the
        # way (the motion is the same: full rate toward it); Ruckig refuses profiles longer than
        # about 7,600 s (Result -101), which a 0.01 deg/s axis needs for 76 deg
        span = vmax * SERVO_SPAN_S
        tq = np.minimum(np.maximum(tq, q - span), q + span)
        if target_v is None:
            tv = np.zeros(self.n)
        else:
            tv = np.minimum(np.maximum(np.asarray(target_v, float), -vmax), vmax)
            moving = tv != 0.0
            if moving.any():
                room = np.where(tv > 0, hi - tq, tq - lo)
                stop_room = np.maximum(room - amax * amax / (jmax * jmax) * np.abs(tv), 0.0)
                tv = np.where(moving, np.copysign(np.minimum(np.abs(tv), 0.5 * np.sqrt(2.0 * amax * stop_room)), tv),
                              tv)
                ahead = np.flatnonzero(moving & ((tv > 0) == (tq > q)))
                if ahead.size:
                    d = np.abs(tq[ahead] - q[ahead])
                    # the C library's cube root (numpy's power differs in the last bit, and an
                    # online servo is sensitive enough to make that visible at 1e-3 deg)
                    cube = np.fromiter(map(math.pow, (d * d * jmax[ahead]).tolist(), itertools.repeat(1.0 / 3.0)),
                                       float, ahead.size)
                    reach = 0.7 * np.minimum(np.sqrt(2.0 * amax[ahead] * d), cube)
                    tv[ahead] = np.copysign(np.minimum(np.abs(tv[ahead]), np.maximum(reach, np.abs(v[ahead]))),
                                            tv[ahead])
        brake = 1.2 * (v * v / (2 * amax) + np.abs(v) * amax / jmax + a * a / jmax) + np.abs(v) * self._cycle_s
        to_limit = np.where(v > 0, hi - q, q - lo)
        stop = (v != 0.0) & (brake >= to_limit) & ((v > 0) == (tq > q))
        if stop.any():
            tq = np.where(stop, np.where(v > 0, hi, lo), tq)
            tv = np.where(stop, 0.0, tv)
        # which groups re-plan: those whose targets changed (Ruckig's online update compares its
        # input with the last one, whose current state it has advanced itself)
        if self._last is None:
            replan = np.ones(self.n, bool)
        else:
            changed = (tq != self._last[0]) | (tv != self._last[1])
            replan = np.bincount(self._groups, weights=changed, minlength=self._n_groups)[self._groups] > 0
        self._last = (tq, tv)
        # groups told a rate (followers) re-plan every cycle, the others rarely: planned apart, so
        # a long-lived plan does not carry the short-lived ones along
        tracking = np.bincount(self._groups, weights=tv != 0.0, minlength=self._n_groups)[self._groups] > 0
        for idx in (np.flatnonzero(replan & tracking), np.flatnonzero(replan & ~tracking)):
            if idx.size:
                self._plan(idx, q, v, a, tq, tv)
        q, v, a = q.copy(), v.copy(), a.copy()
        coast = self._owner == -2
        if getattr(self, "_pending", None):
            self._final_states(coast)
        if coast.any():         # past the end of their plan: Ruckig's constant-acceleration run-out
            c = self._coast
            c["time"][coast] += self._cycle_s
            td = c["time"][coast] - c["end"][coast]
            pf, vf, af = c["p"][coast], c["v"][coast], c["a"][coast]
            q[coast] = pf + td * (vf + td * (af / 2 + td * 0.0 / 6))
            v[coast] = vf + td * (af + td * 0.0 / 2)
            a[coast] = af + td * 0.0
        for pid in list(self._plans):
            plan = self._plans[pid]
            mine = self._owner[plan[1]] == pid
            if not mine.any():
                del self._plans[pid]
                continue
            plan[2] += self._cycle_s
            state = np.array(plan[0].at_time(plan[2]))          # (3, m): q, v, a
            dof = plan[1][mine]
            p_, v_, a_ = state[:, mine]
            q[dof], v[dof], a[dof] = p_, v_, a_
            # at rest exactly: its profile has ended (a time-optimal profile has no rest inside),
            # and Ruckig would sample that final state again and again until its group re-plans
            still = (v_ == 0.0) & (a_ == 0.0)
            if still.any():
                self._owner[dof[still]] = -1
            if plan[2] >= plan[3]:
                # every profile of the plan has ended: from now on Ruckig extrapolates each DOF from
                # its final state at constant acceleration; a DOF at rest there is held, the others
                # run out in closed form (the same arithmetic), and the plan is let go
                moving = ~still
                self._owner[dof[~moving]] = -1
                if moving.any():
                    self._run_out(plan, np.flatnonzero(mine)[moving], dof[moving])
                del self._plans[pid]
        self._q, self._v, self._a = q, v, a
        return q, v, a

    def _plan(self, idx, q, v, a, tq, tv):
        otg, inp = self._solver(idx.size)
        inp.current_position, inp.current_velocity, inp.current_acceleration = (
            q[idx].tolist(), v[idx].tolist(), a[idx].tolist())
        inp.target_position, inp.target_velocity = tq[idx].tolist(), tv[idx].tolist()
        inp.target_acceleration = [0.0] * idx.size
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = (
            self._vmax[idx].tolist(), self._amax[idx].tolist(), self._jmax[idx].tolist())
        traj = Trajectory(idx.size)
        try:
            result = otg.calculate(inp, traj)
        except ValueError as exc:          # a Ruckig error code the binding has no Result for
            raise RuntimeError(f"Ruckig servo update failed: {exc}") from None
        if result not in _OK:
            raise RuntimeError(f"Ruckig servo update failed: {result}")
        self._plans[self._next_id] = [traj, idx, 0.0, traj.duration]
        self._owner[idx] = self._next_id
        self._next_id += 1

    def _run_out(self, plan, local, dof):
        """DOFs ``dof`` (``local`` in the plan) have ended their profiles while moving: they run out
        at constant acceleration from their final states. Those states are read from the profiles
        only if a DOF still runs out at the next cycle (``_final_states``): most of them (the
        followers) re-plan first. (A DOF here is moving past its end, so not at rest there.)"""
        if not hasattr(self, "_coast"):
            self._coast = {k: np.zeros(self.n) for k in ("p", "v", "a", "end", "time")}
            self._pending_of = np.full(self.n, -1)
            self._pending = {}
            self._tokens = 0
        c = self._coast
        # each DOF's own end (Synchronization.No: its brake plus its profile, Ruckig's sum)
        c["end"][dof] = np.asarray(plan[0].independent_min_durations, float)[local]
        c["time"][dof] = plan[2]
        self._owner[dof] = -2
        self._tokens += 1
        token = self._tokens
        self._pending[token] = (plan[0], local, dof)
        self._pending_of[dof] = token

    def _final_states(self, coast):
        """The final states (of the last phase, from which Ruckig extrapolates) of the DOFs that
        run out now and have not been read yet."""
        c = self._coast
        for token, (traj, local, dof) in self._pending.items():
            sel = coast[dof] & (self._pending_of[dof] == token)
            if sel.any():
                profiles = traj.profiles[-1]
                c["p"][dof[sel]], c["v"][dof[sel]], c["a"][dof[sel]] = np.array(
                    [(pr.p[-1], pr.v[-1], pr.a[-1]) for pr in map(profiles.__getitem__, local[sel].tolist())]).T
                self._pending_of[dof[sel]] = -1
        self._pending.clear()

    @property
    def state(self):
        return self._q.copy(), self._v.copy(), self._a.copy()


class ServoSimulator:
    """One mount's axes as an ideal jerk-limited servo: Ruckig's own online ``update`` once per
    cycle, ``Synchronization.No``, with the target rules of ``ServoBatch.step`` in plain floats per
    axis (the same arithmetic in the same order). It gives, bit for bit, what a ``ServoBatch``
    group gives the mount (tests/test_plan.py, tests/test_sweep.py), about ten times faster for
    one mount: the baselines of a plan run on it."""

    def __init__(self, axes: tuple[AxisLimits, ...], cycle_s: float, q0, v0=None, a0=None):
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

    def _rules(self, i: int, target_q: float, target_v: float | None, qi: float, vi: float, ai: float):
        """Axis i's targets for the cycle (the rules of ``ServoBatch.step``: soft travel, a nearer
        target on the way, the rate lowered where it cannot be reached, braking for a limit)."""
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

    def _update(self, tq_out, tv_out):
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

    def step(self, target_q, target_v=None):
        """Advance one cycle toward (target_q, target_v); returns the new (q, v, a) as lists."""
        inp = self._inp
        q, v, a = inp.current_position, inp.current_velocity, inp.current_acceleration
        tq_out, tv_out = [], []
        for i in range(self.n):
            tq, tv = self._rules(i, target_q[i], None if target_v is None else target_v[i], q[i], v[i], a[i])
            tq_out.append(tq)
            tv_out.append(tv)
        return self._update(tq_out, tv_out)

    def run(self, targets_q: np.ndarray, targets_v: np.ndarray | None = None):
        """``step`` toward every row of ``targets_q`` (and ``targets_v``) after the first (the start
        state); returns q, v, a, each (N, n), row 0 the start. The same motion as ``step`` row by
        row, bit for bit (tests/test_plan.py), and faster (a plan's baselines 0.252 -> 0.217 s): what
        does not depend on the servo's state is computed for all rows at once (the soft travel; the target rate clipped
        and lowered for its stopping room, exact while the target is within the span, as it is but
        for axes hours from their target), a limit is braked for only near it, and a position-only
        target held while the servo rests on it is not stepped (Ruckig would return the same
        state)."""
        n = self.n
        lo, hi = np.array(self._lo), np.array(self._hi)
        vmax, amax, jmax = np.array(self._vmax), np.array(self._amax), np.array(self._jmax)
        clipped = np.minimum(np.maximum(targets_q, lo), hi)
        near = clipped.tolist()
        if targets_v is None:
            tv_near = told = None
            held = [False] + np.all(targets_q[1:] == targets_q[:-1], axis=1).tolist()
        else:
            tv0 = np.minimum(np.maximum(targets_v, -vmax), vmax)
            room = np.where(tv0 > 0, hi - clipped, clipped - lo)
            stop_room = np.maximum(room - amax * amax / (jmax * jmax) * np.abs(tv0), 0.0)
            tv_near = np.copysign(np.minimum(np.abs(tv0), 0.5 * np.sqrt(2.0 * amax * stop_room)), tv0).tolist()
            told = (tv0 != 0.0).tolist()
            held = [False] * len(near)
        # braking for a limit can only start within this of it (the brake distance at 5 % over the
        # rate and acceleration limits); farther, and within those, the check is skipped
        vlim, alim = 1.05 * vmax, 1.05 * amax
        far = (1.2 * (vlim * vlim / (2 * amax) + vlim * amax / jmax + alim * alim / jmax) + vlim * self._cycle_s).tolist()
        vlim, alim, spans = vlim.tolist(), alim.tolist(), (vmax * SERVO_SPAN_S).tolist()
        lo_l, hi_l, amax_l, jmax_l = lo.tolist(), hi.tolist(), amax.tolist(), jmax.tolist()
        inp = self._inp
        qs, vs, acs = [inp.current_position], [inp.current_velocity], [inp.current_acceleration]
        resting = False
        sqrt, power, copysign = math.sqrt, math.pow, math.copysign
        third = 1.0 / 3.0
        for k in range(1, len(near)):
            if resting and held[k]:
                qs.append(qs[-1])
                vs.append(vs[-1])
                acs.append(acs[-1])
                continue
            q, v, a = qs[-1], vs[-1], acs[-1]
            row, tv_row = near[k], None if tv_near is None else tv_near[k]
            tq_out, tv_out = [], []
            for i in range(n):
                qi, vi, ai, tq = q[i], v[i], a[i], row[i]
                span = spans[i]
                if not qi - span <= tq <= qi + span:
                    tq, tv = self._rules(i, targets_q[k, i], None if targets_v is None else targets_v[k, i], qi, vi, ai)
                else:
                    tv = 0.0 if tv_row is None else tv_row[i]
                    if tv_row is not None and told[k][i] and (tv > 0) == (tq > qi):
                        d = abs(tq - qi)
                        reach = 0.7 * min(sqrt(2.0 * amax_l[i] * d), power(d * d * jmax_l[i], third))
                        tv = copysign(min(abs(tv), max(reach, abs(vi))), tv)
                    if vi != 0.0 and (hi_l[i] - qi <= far[i] or qi - lo_l[i] <= far[i] or abs(vi) > vlim[i]
                                      or abs(ai) > alim[i]):
                        amx, jmx = amax_l[i], jmax_l[i]
                        brake = 1.2 * (vi * vi / (2 * amx) + abs(vi) * amx / jmx + ai * ai / jmx) + abs(vi) * self._cycle_s
                        to_limit = (hi_l[i] - qi) if vi > 0 else (qi - lo_l[i])
                        if brake >= to_limit and (vi > 0) == (tq > qi):
                            tq, tv = (hi_l[i] if vi > 0 else lo_l[i]), 0.0
                tq_out.append(tq)
                tv_out.append(tv)
            qk, vk, ak = self._update(tq_out, tv_out)
            resting = targets_v is None and qk == q and not any(vk) and not any(ak)
            qs.append(qk)
            vs.append(vk)
            acs.append(ak)
        return np.array(qs), np.array(vs), np.array(acs)

    @property
    def state(self):
        return (np.array(self._inp.current_position), np.array(self._inp.current_velocity),
                np.array(self._inp.current_acceleration))


_JOIN_HORIZON_CAP_S = 86400.0          # a join longer than a day is no join


def join(axes: tuple[AxisLimits, ...], start_q, plan_state, t_now: float, cycle_s: float, *, iterations: int = 4):
    """A jerk-limited join from rest at ``start_q`` onto a moving plan.

    ``plan_state(t)`` gives the plan's (q, v, a) at plan time t. The join lands on the plan at
    t_now + T: the plan's state at that very instant, reached in T by Ruckig (``minimum_duration``).
    T is found by fixed-point iteration on Ruckig's time-optimal duration, and, when that has not
    converged (a plan that runs away near the join's own top rate, as a take-over near the zenith
    does), by a search outward then bisection for a T whose state Ruckig reaches within T.
    Returns (t, q, v, a) samples every ``cycle_s`` from t_now to the landing time.
    """
    n = len(axes)
    otg = Ruckig(n)
    inp = InputParameter(n)
    _limits_into(inp, axes)
    traj = Trajectory(n)
    inp.current_position = list(map(float, start_q))
    inp.current_velocity = [0.0] * n
    inp.current_acceleration = [0.0] * n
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
        try:
            result = otg.calculate(inp, traj)
        except RuckigError as exc:
            raise LimitError(f"no jerk-limited join onto the plan: {str(exc).strip()}") from None
        if result not in _OK:
            raise LimitError(f"no jerk-limited join onto the plan (Ruckig: {result})")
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
    target(horizon)
    inp.minimum_duration = horizon
    otg.calculate(inp, traj)
    ts = np.arange(0.0, traj.duration + 1e-9, cycle_s)
    out = np.array([np.concatenate(traj.at_time(float(t))) for t in ts]).reshape(ts.size, 3, n)
    return t_now + ts, out[:, 0], out[:, 1], out[:, 2]
