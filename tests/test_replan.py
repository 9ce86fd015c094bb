"""planner.replan: re-planning from a measured, moving state (issue 23). Every re-plan is checked
row by row by tests/validator.py (independent of the planner's constraint code) and must start at
the state itself: its time, position, rate and acceleration."""

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import orbit
from planner import LimitError, ReplanError, SolverError, load_mount, replan
from planner.plan import PlanOptions, StartState, plan_pass, plan_whole_from_state
from planner.replan import no_continuation
from planner.reshape import first_jerk_bounds, rate_control_point
from planner.setpoints import mount_to_dict

from validator import check

warnings.filterwarnings("ignore", message="Solution may be inaccurate")


@pytest.fixture(scope="module")
def iss():
    """The bundled ISS keyhole pass over FER Zagreb (max el 85.7 deg) and its convex plan on azel-4dps."""
    cat = orbit.load_elements(orbit.bundled_elements_path())
    passes = orbit.find_passes(cat.select(["25544"]), orbit.PRESET_STATIONS["fer-zagreb"], "2023-07-05T04:00",
                               "2023-07-05T05:00", 0.0)
    p = max(passes, key=lambda p: p.max_elevation_deg)
    return p, plan_pass(p, load_mount("azel-4dps"), PlanOptions(solver="convex"))


def checked(plan, state):
    """The re-plan starts at the state and every row passes the independent validator."""
    check(mount_to_dict(plan.mount), plan.t_s, plan.q_deg, plan.rate_deg_s, plan.accel_deg_s2, plan.los_enu,
          plan.error_deg)
    assert plan.t_s[0] == state.t_from_aos_s
    np.testing.assert_allclose(plan.q_deg[0], state.q_deg, atol=1e-9)
    np.testing.assert_allclose(plan.rate_deg_s[0], state.rate_deg_s, atol=1e-9)
    np.testing.assert_allclose(plan.accel_deg_s2[0], state.accel_deg_s2, atol=1e-9)
    assert plan.shipped == "plan" and plan.slew.duration_s == 0.0
    return plan


def _row(plan, t):
    return int(np.argmin(np.abs(plan.t_s - t)))


def test_the_first_intervals_jerk_bounds_are_exact():
    """Closed form against brute force: a jerk inside [lo, hi] keeps the rate v0 + a0 t + j t^2/2
    within +-vmax on a dense grid of [0, h]; one 1 % of the jerk limit outside does not."""
    rng = np.random.default_rng(7)
    tau_unit = np.linspace(0.0, 1.0, 4001)
    for _ in range(400):
        v0, a0, h = rng.uniform(-4, 4), rng.uniform(-10, 10), float(rng.choice([0.1, 0.2, 0.5, 1.0]))
        lo, hi = (float(x[0]) for x in first_jerk_bounds([v0], [a0], h, [4.0], [1e6]))
        tau = tau_unit * h
        rate = lambda j: v0 + a0 * tau + j * tau ** 2 / 2
        if lo <= hi:
            for j in (lo, hi, 0.5 * (lo + hi)):
                assert np.max(np.abs(rate(j))) <= 4.0 * (1 + 1e-8)
            for j in (lo - 0.01 * abs(lo) - 1e-3, hi + 0.01 * abs(hi) + 1e-3):
                assert np.max(np.abs(rate(j))) > 4.0
        else:       # no jerk keeps it inside: the rate leaves the limit whatever the jerk
            for j in np.linspace(-100, 100, 201):
                assert np.max(np.abs(rate(j))) > 4.0 - 1e-9


@settings(max_examples=60, deadline=None)
@given(v0=st.floats(-4.0, 4.0), a0=st.floats(-10.0, 10.0))
def test_a_continuation_exists_exactly_where_the_first_interval_admits_the_full_jerk(v0, a0):
    """no_continuation's proof (the rate peaks at v + a|a|/2jmax) agrees with the exact bounds:
    where it finds a continuation, turning the acceleration at the full jerk is inside them."""
    m = load_mount("azel-4dps")
    state = StartState(10.0, (100.0, 45.0), (v0, 0.0), (a0, 0.0))
    why = no_continuation(m, state)
    peak = v0 + a0 * abs(a0) / (2 * 40.0)
    assert (why is None) == (abs(peak) <= 4.0 * (1 + 1e-9))
    if why is None and a0 * v0 > 0.0:            # accelerating outward: turned at the full jerk
        lo, hi = (float(x[0]) for x in first_jerk_bounds([v0], [a0], 0.25, [4.0], [40.0]))
        assert lo - 1e-6 <= -math.copysign(40.0, a0) <= hi + 1e-6


def test_a_state_at_the_rate_limit_accelerating_outward_is_planned(iss):
    """Failure (1) of the issue: at the rate limit with an outward acceleration, the Bernstein hull
    of the first interval (|-3.98716 - 0.1 x 0.18497| = 4.0057 > 4 at 0.2 s knots) refused every
    start; a jerk-limited continuation exists (the rate peaks at 3.9876 deg/s)."""
    p, plan = iss
    k = _row(plan, 330.0)
    v = np.array(plan.rate_deg_s[k])
    i = int(np.argmax(np.abs(v)))                    # the fast axis of the keyhole swing
    s = math.copysign(1.0, v[i])
    v[i], a = s * 3.98716, np.zeros(2)
    a[i] = s * 0.18497
    assert abs(rate_control_point(v[i], a[i], 0.2)) > 4.0     # what the hull asked: infeasible
    state = StartState(float(plan.t_s[k]), plan.q_deg[k], tuple(v), tuple(a))
    assert no_continuation(plan.mount, state) is None
    r = checked(replan(plan, state), state)
    assert r.metrics()["max_error_deg"] < plan.metrics()["max_error_deg"] + 0.5


def test_a_state_riding_the_rate_limit_behind_the_plan_is_planned_at_the_full_limits(iss, monkeypatch):
    """A dish 8 deg behind the plan in the keyhole, its azimuth at exactly 4 deg/s: Clarabel's
    solution rides the limit 1e-11 beyond it, the setpoints clip the rate (not the position the
    excess carried) and Ruckig's step check finds no profile that fits the slot (0.1003 s in
    0.1000 s), so the window was solved again at 0.9995 (or 0.99) of the limits, a worse error.
    With the limits kept 1e-7 clear of round-off (WindowProblem.room) every one is planned at the
    full limits in one window, never worse than without the room."""
    import importlib
    rp = importlib.import_module("planner.replan")
    p, plan = iss
    for t in (310.0, 317.5, 327.5):
        k = _row(plan, t)
        s = math.copysign(1.0, plan.rate_deg_s[k, 0])
        state = StartState(float(plan.t_s[k]), (plan.q_deg[k, 0] - 8.0 * s, plan.q_deg[k, 1]),
                           (4.0 * s, plan.rate_deg_s[k, 1]), (0.0, plan.accel_deg_s2[k, 1]))
        r = checked(replan(plan, state), state)
        assert any("knots, 1 of the limits)" in n for n in r.notes), r.notes[-1]
        with monkeypatch.context() as mp:
            mp.setattr(rp, "LIMIT_ROOM", 0.0)
            tight = replan(plan, state)
        assert r.metrics()["max_error_deg"] <= tight.metrics()["max_error_deg"] + 1e-4


def test_a_state_beyond_reach_is_refused_with_its_proof(iss):
    """At 3.99 deg/s accelerating outward at 9 deg/s^2 the rate reaches 3.99 + 81/80 deg/s before
    the 40 deg/s^3 jerk can turn it: no motion inside the limits continues; refused, naming it."""
    p, plan = iss
    state = StartState(300.0, (150.0, 60.0), (3.99, 0.0), (9.0, 0.0))
    with pytest.raises(LimitError, match=r"axis 'azimuth' at 3\.99 deg/s accelerating at 9 deg/s\^2 reaches 5\.0025"):
        replan(plan, state)


def test_the_window_is_sized_from_the_states_lag(iss):
    """Failure (2): at rest 25 deg behind the plan in the keyhole (a stall), the window must cover
    the time to catch the moving plan (Ruckig's time-optimal join from the state), not the time
    to reach the reference's rate from rest."""
    p, plan = iss
    k = _row(plan, 325.0)
    state = StartState(float(plan.t_s[k]), tuple(np.asarray(plan.q_deg[k]) - (25.0, 0.0)))
    r = checked(replan(plan, state), state)
    w = r.windows[0]
    assert w.start_s == state.t_from_aos_s
    assert w.end_s - w.start_s >= 25.0 / 4.0    # 25 deg at 4 deg/s: more than 6 s of catching up
    # and where the window ends, the re-plan is on the plan at hand, row for row
    after = r.t_s > w.end_s + 1e-9
    k_after = np.searchsorted(plan.t_s, r.t_s[after][0] - 1e-9)
    np.testing.assert_array_equal(r.q_deg[after], plan.q_deg[k_after:])


def test_from_the_plans_own_state_the_rest_of_the_plan_is_reproduced(iss):
    """Exactly on a row: the plan is kept from there. Read by a 0.01 deg encoder (the position
    rounded): a real re-solve, whose worst error over the rest of the pass is the plan's within
    0.01 deg, and the plan's own rows after its window."""
    p, plan = iss
    for t in (150.0, 318.0, 336.0):
        k = _row(plan, t)
        exact = StartState(float(plan.t_s[k]), plan.q_deg[k], plan.rate_deg_s[k], plan.accel_deg_s2[k])
        r = checked(replan(plan, exact), exact)
        np.testing.assert_array_equal(r.q_deg, plan.q_deg[k:])
        read = StartState(float(plan.t_s[k]), np.round(plan.q_deg[k], 2), plan.rate_deg_s[k], plan.accel_deg_s2[k])
        r = checked(replan(plan, read), read)
        assert r.t_s.size == plan.t_s.size - k and np.allclose(r.t_s, plan.t_s[k:])
        rest = plan.in_pass[k:]
        assert abs(np.max(r.error_deg[rest]) - np.max(plan.error_deg[k:][rest])) < 0.01
        after = r.t_s > r.windows[0].end_s + 1e-9          # after the window: the plan's own rows
        np.testing.assert_array_equal(r.q_deg[after], plan.q_deg[k:][after])


def test_a_state_between_rows_starts_there_and_continues_on_the_plans_grid(iss):
    p, plan = iss
    k = _row(plan, 200.0)
    t0 = float(plan.t_s[k]) + 0.037
    state = StartState(t0, np.asarray(plan.q_deg[k]) + (0.5, -0.2), plan.rate_deg_s[k])
    r = checked(replan(plan, state), state)
    np.testing.assert_allclose(r.t_s[1:], plan.t_s[k + 1:], atol=1e-12)


def test_a_failed_replan_raises_and_never_ships_a_path_from_elsewhere(iss, monkeypatch):
    """Every solver failure: replan raises ReplanError (a SolverError), and plan_pass from a state
    too: no baseline from AOS, no path starting at another time."""
    import planner.windows as windows
    p, plan = iss
    k = _row(plan, 320.0)
    state = StartState(float(plan.t_s[k]), tuple(np.asarray(plan.q_deg[k]) - (3.0, 1.0)))

    def failing(problem, *args, **kwargs):
        raise SolverError("solver stubbed to fail", status="failed")
    import sys
    monkeypatch.setattr(sys.modules["planner.replan"], "_solve_window", failing)   # (planner.replan: the function)
    with pytest.raises(ReplanError, match="no re-plan from the start state at 3"):
        replan(plan, state)
    with pytest.raises(ReplanError):
        plan_pass(p, plan.mount, PlanOptions(solver="convex", start_state=state))
    monkeypatch.setattr(windows, "_solve_window", failing)
    with pytest.raises(SolverError, match="no plan from the start state"):
        plan_whole_from_state(p, plan.mount, PlanOptions(solver="convex", start_state=state))


def test_kept_rows_are_checked_once_a_plan_and_a_bad_one_is_never_shipped(iss):
    """The re-plan checks its window's rows and the seam, and the plan at hand's rows once a plan
    (replan._rows_valid); a plan at hand with a row beyond a limit after the window is refused as
    before, by the whole re-plan's check, never shipped."""
    import dataclasses
    import importlib
    rp = importlib.import_module("planner.replan")
    p, plan = iss
    k = _row(plan, 320.0)
    state = StartState(float(plan.t_s[k]), tuple(np.asarray(plan.q_deg[k]) - (3.0, 1.0)))
    r = checked(replan(plan, state), state)
    assert rp._rows_valid(plan) and rp._rows_valid(r)       # the re-plan's own rows: checked, marked
    s2 = StartState(float(r.t_s[40]), r.q_deg[40] + 0.5, r.rate_deg_s[40], r.accel_deg_s2[40])
    checked(replan(r, s2), s2)                               # (the re-plan as the plan at hand)
    bad_rate = plan.rate_deg_s.copy()
    late = _row(plan, 500.0)
    bad_rate[late, 0] = 4.5                                  # beyond the 4 deg/s limit, well after the window
    bad = dataclasses.replace(plan, rate_deg_s=bad_rate)
    assert not rp._rows_valid(bad)
    with pytest.raises(LimitError, match="rate beyond 4 deg/s"):
        replan(bad, state)


def test_a_state_a_turn_away_is_planned_on_its_own_turn(iss):
    """A rotator back a whole turn from the plan (azimuth +360): the nearest candidate by slew, its
    turns counted from the state, not a 360 deg slew back to the plan."""
    p, plan = iss
    for t in (150.0, 340.0):            # before the keyhole, and in it (at rest there: seconds behind)
        k = _row(plan, t)
        same = StartState(float(plan.t_s[k]), tuple(plan.q_deg[k]))
        q = np.asarray(plan.q_deg[k]) + (360.0, 0.0)
        if q[0] > plan.mount.axes[0].max_deg:
            q[0] -= 720.0
        state = StartState(float(plan.t_s[k]), tuple(q))
        r = checked(replan(plan, state), state)
        assert any("off the plan's branch" in n for n in r.notes)
        soon = r.t_s <= t + 30.0
        # on its own turn: 30 s on, the satellite's azimuth counted from the state's is within a
        # quarter turn of the plan's (heading back to the plan's turn would put it 360 deg away)
        look = p.look(np.array([float(plan.t_s[k]), t + 30.0])).azimuth_deg
        az30 = q[0] + (float(look[1]) - float(look[0]) + 180.0) % 360.0 - 180.0
        assert abs(float(np.interp(t + 30.0, r.t_s, r.q_deg[:, 0])) - az30) < 90.0
        mine, on_turn = r.metrics()["max_error_deg"], checked(replan(plan, same), same).metrics()["max_error_deg"]
        if t < 300.0:
            # 150 s before the keyhole: on the satellite at once (0.034 deg); from that turn only the
            # other swing fits the travel (11.14 deg there, the plan's 4.86: a slew of a turn back
            # sweeps the beam round the sky for 90 s)
            assert np.max(r.error_deg[soon]) < 0.1
        else:       # in the keyhole: as from the plan's own turn (5.04 against 4.94 deg)
            assert mine < on_turn + 0.5


def test_mount_clip_raises_beyond_its_edge_tolerance():
    m = load_mount("azel-4dps")
    q = np.array([[10.0, 90.004], [20.0, 45.0]])
    assert m._clip(q)[0, 1] == 90.0                           # within 0.01 deg: clipped in
    with pytest.raises(LimitError, match=r"axis 'azimuth' sample 1 at 541\.000 deg is outside -180\.\.540"):
        m._clip(np.array([[10.0, 45.0], [541.0, 45.0]]))


def test_a_replan_with_casadi_holds_the_same_exact_bounds(iss):
    """With solver='casadi' the window's last stage is IPOPT's, under the same exact first- and
    last-interval bounds: from the rate limit accelerating outward, validated, and no worse than the
    convex re-plan beyond IPOPT's tolerance."""
    p, plan = iss
    k = _row(plan, 330.0)
    v, a = np.array(plan.rate_deg_s[k]), np.zeros(2)
    i = int(np.argmax(np.abs(v)))
    v[i] = math.copysign(3.98716, v[i])
    a[i] = math.copysign(0.18497, v[i])
    state = StartState(float(plan.t_s[k]), plan.q_deg[k], tuple(v), tuple(a))
    convex = checked(replan(plan, state), state)
    exact = checked(replan(plan, state, PlanOptions(solver="casadi", objective="max")), state)
    assert exact.windows[0].solver in ("casadi", "convex")
    assert exact.metrics()["max_error_deg"] <= convex.metrics()["max_error_deg"] + 1e-3


def test_an_azxy_turntable_read_a_hair_off_turns_the_plan_with_it(iss):
    """AZ/X/Y: a turntable read 0.004 deg from the plan's (a 0.01 deg encoder) is the plan's, turned
    with it: the whole re-plan keeps the turntable where the state has it (it was planned whole from
    the state, 0.2 s), its pointing errors taken again."""
    p, _ = iss
    m = load_mount("fersat-azxy")
    plan = plan_pass(p, m, PlanOptions(solver="convex"))
    k = _row(plan, 200.0)
    q = np.asarray(plan.q_deg[k]).copy()
    q[0] += 0.004
    state = StartState(float(plan.t_s[k]), tuple(q), plan.rate_deg_s[k], plan.accel_deg_s2[k])
    r = checked(replan(plan, state), state)
    assert np.all(r.q_deg[:, 0] == q[0])
    assert not any("planned whole" in n for n in r.notes)
    assert r.metrics()["max_error_deg"] < plan.metrics()["max_error_deg"] + 0.01


def test_a_settled_first_solve_is_the_full_scps_result_within_its_convergence_test(iss, monkeypatch):
    """The re-plan's SCP stops after one solve when its first step is at most settle_step_deg and
    the linearised errors are the true ones at its end. On the windows of states read by an encoder
    and on the follower's path (first steps of thousandths to a tenth of a degree), the first build's
    SCP (a second solve always, tuning LEGACY) on the very same windows improves on the settled
    result by less than its own convergence test (0.1 % or 1e-4 deg), and the settled ones took one
    solve."""
    import importlib
    rp = importlib.import_module("planner.replan")
    from planner.reshape import WindowProblem
    p, plan = iss
    seen = []
    orig = rp._solve_window

    def both(problem: WindowProblem, guess, opts, convex):
        sol = orig(problem, guess, opts, convex)
        if convex is rp._convex(rp.DEFAULT_TUNING):
            full = orig(problem, guess, opts, rp._convex(rp.LEGACY))
            seen.append((sol, full))
        return sol
    monkeypatch.setattr(rp, "_solve_window", both)
    fol = plan.baselines["follower"]
    for t in (150.0, 200.0, 318.0, 330.0, 336.0):
        k = _row(plan, t)
        replan(plan, StartState(float(plan.t_s[k]), np.round(plan.q_deg[k], 2), plan.rate_deg_s[k],
                                plan.accel_deg_s2[k]))
        j = _row(fol, t)
        replan(plan, StartState(float(fol.t_s[j]), fol.q_deg[j], fol.rate_deg_s[j], fol.accel_deg_s2[j]))
    assert len(seen) >= 8
    settled = [(s, f) for s, f in seen if s.iterations == 1]
    assert settled, "no window settled after one solve"
    for sol, full in seen:
        assert sol.max_error_deg <= full.max_error_deg * (1 + 1e-3) + 1e-4
        assert sol.iterations <= full.iterations


def test_a_graded_window_on_uniform_knots_is_the_uniform_window(iss):
    """The convex solver's per-interval spacing (WindowProblem.graded) on knots that happen to be
    uniform builds the same programme as the uniform one: the same solution within Clarabel's
    tolerance (it is equilibrated further, ConvexReshaper's retry settings, so not bit for bit)."""
    from dataclasses import replace as _replace

    from planner.convex import ConvexReshaper
    from planner.replan import _Track
    from planner.reshape import WindowProblem
    p, plan = iss
    m = plan.mount
    tk = 320.0 + 0.5 * np.arange(33)
    track = _Track(plan)
    start, end = track.at([tk[0]])[:, 0], track.at([tk[-1]])[:, 0]
    start[0] -= (3.0, 0.5)                         # a dish behind the plan
    uniform = WindowProblem(m, tk, track.los(tk, p), start, end, "max", 1.0, None, 0.1, exact_start=True)
    graded = _replace(uniform, graded=True)
    guess = track.at(tk)[0]
    a, b = ConvexReshaper(tol=1e-3, abs_tol_deg=1e-4).solve(uniform, guess), \
        ConvexReshaper(tol=1e-3, abs_tol_deg=1e-4).solve(graded, guess)
    assert a.status == b.status == "converged"
    assert abs(a.max_error_deg - b.max_error_deg) <= 1e-5      # (the minimax's knots are not unique)
    # the programmes themselves: the same rows, entry for entry
    from planner.convex import _Direct
    d_u, d_g = _Direct(tk.size, 2, 0.5, False, "fixed", "max"), _Direct(tk.size, 2, (0.5,) * (tk.size - 1), False,
                                                                       "fixed", "max")
    for x, y in zip(d_u._static, d_g._static):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="no single knot spacing"):
        graded.h_s
    np.testing.assert_allclose(graded.h_k, 0.5)


def test_a_long_window_is_graded_and_as_good_as_its_uniform_knots(iss):
    """A dish at rest 60 deg behind the plan in the keyhole (a long stall): the
    window's knots are graded (fine from the state and through the rejoin, 1.5 s while catching up,
    2 s on the plan after it), fewer than the uniform 0.5 s knots, and the re-plan's worst error
    from the state is the uniform window's within 2 % + 0.01 deg (issue 23's yardstick); every row
    passes the independent validator."""
    from dataclasses import replace as _replace

    from planner.replan import DEFAULT_TUNING
    p, plan = iss
    k = _row(plan, 318.0)
    state = StartState(float(plan.t_s[k]), tuple(np.asarray(plan.q_deg[k]) - (60.0, 0.0)))
    graded = checked(replan(plan, state), state)
    uniform = checked(replan(plan, state, tuning=_replace(DEFAULT_TUNING, graded=False)), state)
    wg, wu = graded.windows[0], uniform.windows[0]
    assert wg.end_s - wg.start_s > 24.0                  # a long window (replan.LONG_WINDOW_S)
    assert wg.knots < wu.knots
    from_state = lambda r: float(np.max(r.error_deg[r.in_pass & (r.t_s >= state.t_from_aos_s)]))
    assert from_state(graded) <= 1.02 * from_state(uniform) + 0.01
