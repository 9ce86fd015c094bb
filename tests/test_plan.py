"""Plans: the AZ/EL zenith case, real keyhole passes, optimality, solvers, files; every setpoint of
every plan is checked by tests/validator.py (independent of the planner's constraint code)."""

import re
import threading
import warnings
from dataclasses import replace

import numpy as np
import pytest

import orbit
from orbit.synthetic import CircularPass
from planner import LimitError, load_mount, mount_from_dict, read_setpoints
from planner.plan import PlanOptions, plan_pass
from planner.setpoints import mount_to_dict

from validator import check, check_pre_roll

warnings.filterwarnings("ignore", message="Solution may be inaccurate")


def _axis(lo, hi, rate=4.0, acc=10.0, jerk=40.0):
    return {"min_deg": lo, "max_deg": hi, "max_rate_deg_s": rate, "max_accel_deg_s2": acc, "max_jerk_deg_s3": jerk}


AZEL = mount_from_dict({"type": "azel", "axes": {"azimuth": _axis(-180, 540), "elevation": _axis(0, 90)}})
AZEL_FLIP = mount_from_dict({"type": "azel", "axes": {"azimuth": _axis(-180, 540), "elevation": _axis(0, 180)}})


def validated(plan):
    """Every row of the plan (pre-roll, pass, braking) and of each baseline, checked independently;
    the pre-roll starts at rest and the motion ends at rest."""
    check(mount_to_dict(plan.mount), plan.t_s, plan.q_deg, plan.rate_deg_s, plan.accel_deg_s2, plan.los_enu,
          plan.error_deg)
    if plan.shipped == "plan" and plan.options.running_start and plan.options.start_state is None:
        check_pre_roll(plan.t_s, plan.rate_deg_s, plan.accel_deg_s2, plan.los_enu)
    for b in plan.baselines.values():       # the baselines are real servos too: they obey the limits
        check(mount_to_dict(plan.mount), b.t_s, b.q_deg, b.rate_deg_s, b.accel_deg_s2, plan.pass_.los_derivatives(b.t_s)[0],
              b.error_deg)
    return plan


@pytest.fixture(scope="module")
def zenith():
    return CircularPass(500.0, 0.5, 10.0, 5.0)      # ground track 0.5 km from the station


@pytest.fixture(scope="module")
def zenith_plans(zenith):
    opts = PlanOptions(solver="convex")
    return {name: validated(plan_pass(zenith, m, opts))
            for name, m in (("azel", AZEL), ("flip", AZEL_FLIP), ("azxy", load_mount("fersat-azxy")))}


@pytest.mark.parametrize("solver", ["convex", "casadi"])
def test_the_search_beside_on_a_second_core_is_the_search_in_order(zenith, solver):
    """planner.candidates screens (and, convex, plans ahead) a candidate's other variants in a
    second thread, and plan_pass makes the first candidate's baselines beside them: the plan, its
    windows, notes and baselines are those of the search done in order, on a zenith pass whose
    AZ/EL and flip mounts have two and three variants to judge."""
    from planner import candidates
    seen = []
    real = candidates._attempt
    candidates._attempt = lambda *job: (seen.append(threading.current_thread().name), real(*job))[1]
    try:
        for m in (AZEL, AZEL_FLIP):
            seen.clear()
            a = plan_pass(zenith, m, PlanOptions(solver=solver), workers=1)
            assert all(name == "MainThread" for name in seen)
            seen.clear()
            b = plan_pass(zenith, m, PlanOptions(solver=solver), workers=2)
            assert any(name != "MainThread" for name in seen), seen       # it did run beside
            for f in ("t_s", "q_deg", "rate_deg_s", "accel_deg_s2", "error_deg"):
                assert np.array_equal(getattr(a, f), getattr(b, f)), f
            assert a.notes == b.notes and a.strategy == b.strategy and a.status == b.status
            assert a.baselines.keys() == b.baselines.keys()         # made beside the search with 2
            assert all(np.array_equal(a.baselines[k].q_deg, b.baselines[k].q_deg) for k in a.baselines)
            assert [(w.start_s, w.end_s, w.max_error_deg, w.shipped_because) for w in a.windows] == \
                [(w.start_s, w.end_s, w.max_error_deg, w.shipped_because) for w in b.windows]
    finally:
        candidates._attempt = real


def _plan_in_child(conn, pass_, mount):
    conn.send(float(plan_pass(pass_, mount, PlanOptions(solver="convex"), workers=2).metrics()["max_error_deg"]))


def test_a_forked_child_plans_beside_on_a_second_core_too(zenith):
    """A caller may plan in a forked process (a multiprocessing worker); a child forked after
    this process's search used its thread pool makes its own pool (the parent's threads do not
    exist there: handed to the old pool, the work never ran and the child hung)."""
    import multiprocessing as mp
    mine = plan_pass(zenith, AZEL, PlanOptions(solver="convex"), workers=2).metrics()["max_error_deg"]
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_plan_in_child, args=(child, zenith, AZEL))
    proc.start()
    try:
        assert parent.poll(60.0), "the forked child did not plan within 60 s"
        assert parent.recv() == mine
    finally:
        proc.kill()
        proc.join(5)


def test_zenith_pass_azel_plan_is_far_below_the_follower(zenith_plans):
    plan = zenith_plans["azel"]
    mine = plan.metrics()["max_error_deg"]
    follower = plan.baselines["follower"].metrics()["max_error_deg"]
    assert follower > 15.0                        # the keyhole: a 180 deg swing at 4 deg/s
    assert mine < 0.5 * follower
    assert all(mine <= b.metrics()["max_error_deg"] for b in plan.baselines.values())


def test_zenith_pass_with_flip_goes_over_the_top(zenith_plans):
    plan = zenith_plans["flip"]
    assert plan.strategy.swing == "over the top"
    assert plan.metrics()["max_error_deg"] < 0.1
    assert plan.q_deg[:, 1].max() > 90.0          # the elevation axis went past the zenith


def test_zenith_pass_on_azxy_is_near_zero(zenith_plans):
    plan = zenith_plans["azxy"]
    assert plan.metrics()["max_error_deg"] < 0.1
    assert np.all(plan.q_deg[:, 0] == plan.q_deg[0, 0])     # the turntable holds during the pass


@pytest.fixture(scope="module")
def iss_pass(catalogue):
    passes = orbit.find_passes(catalogue.select(["25544"]), orbit.PRESET_STATIONS["fer-zagreb"],
                               "2023-07-05T04:00", "2023-07-05T05:00", 0.0)
    return max(passes, key=lambda p: p.max_elevation_deg)      # 85.7 deg


@pytest.fixture(scope="module")
def iss_plans(iss_pass):
    return {s: validated(plan_pass(iss_pass, AZEL, PlanOptions(solver=s))) for s in ("convex", "casadi")}


def test_real_keyhole_pass_convex_and_casadi_agree(iss_plans):
    c = iss_plans["convex"].metrics()["max_error_deg"]
    x = iss_plans["casadi"].metrics()["max_error_deg"]
    assert abs(c - x) <= 0.05 * x
    for plan in iss_plans.values():
        assert plan.needs_reshaping and plan.status == "ok"
        assert all(plan.metrics()["max_error_deg"] <= b.metrics()["max_error_deg"] for b in plan.baselines.values())


def test_optimum_is_stable_under_finer_knots_and_other_first_guesses(iss_pass, iss_plans):
    base = iss_plans["convex"].metrics()["max_error_deg"]
    finer = validated(plan_pass(iss_pass, AZEL, PlanOptions(solver="convex", knot_spacing_s=0.5)))
    assert abs(finer.metrics()["max_error_deg"] - base) < 0.02 * base
    for guesses in (("chase",), ("reference",)):
        other = plan_pass(iss_pass, AZEL, PlanOptions(solver="convex", initial_guesses=guesses))
        assert abs(other.metrics()["max_error_deg"] - base) < 0.02 * base


def test_xy_keyhole_at_the_horizon_is_planned_within_limits(catalogue):
    m = load_mount("cgc-type1-xy")       # X axis north-south: near-polar passes rise through its cone
    station = orbit.PRESET_STATIONS["fer-zagreb"]
    passes = orbit.find_passes(catalogue.select(["33591", "28654", "25338"]), station, "2023-07-04T12:00",
                               "2023-07-05T12:00", 0.0)
    from planner.passlist import needs_reshaping
    keyhole = [p for p in passes if not (p.starts_in_progress or p.ends_in_progress)
               and needs_reshaping(p, m, PlanOptions())]
    assert keyhole, "expected a NOAA pass through the X/Y silent cone"
    plan = validated(plan_pass(keyhole[0], m, PlanOptions(solver="convex")))
    assert plan.needs_reshaping
    assert plan.metrics()["max_error_deg"] <= plan.baselines["follower"].metrics()["max_error_deg"] + 1e-9


def test_casadi_failure_falls_back_to_the_convex_plan_with_its_status(monkeypatch, iss_pass):
    from planner import nlp
    from planner.reshape import WindowSolution

    def broken(self, p, warm):
        return WindowSolution(warm.q + 50.0, warm.v, warm.a, warm.j, 1e9, "failed: Maximum_Iterations_Exceeded",
                              "casadi", 400, 0.0)
    monkeypatch.setattr(nlp.CasadiReshaper, "solve", broken)
    plan = validated(plan_pass(iss_pass, AZEL, PlanOptions(solver="casadi")))
    assert plan.status == "ok"
    assert plan.windows
    assert all(w.solver == "convex" and "IPOPT failed: Maximum_Iterations" in w.shipped_because for w in plan.windows)


def test_setpoint_files_round_trip_and_a_bad_file_is_refused(tmp_path, iss_pass, iss_plans):
    from planner.job import PlanJob, write_outputs
    job = PlanJob(iss_plans["convex"], iss_pass, 1, ())
    csv_path, json_path, png = write_outputs(job, tmp_path)
    assert png.stat().st_size > 20_000 and json_path.exists()
    table = read_setpoints(csv_path)
    assert table.mount.type == "azel" and table.metadata["elements"]["norad_id"] == 25544
    u = iss_pass.los_enu(table.t_s)
    check(table.metadata["mount"], table.t_s, table.q_deg, table.rate_deg_s, table.accel_deg_s2, u,
          table.planned_error_deg, error_tol_deg=2e-6)
    lines = csv_path.read_text().splitlines()
    # an azimuth rate beyond the limit on row 101 (the header is row 1)
    cells = lines[100].split(",")
    cells[3] = "4.5"
    bad = tmp_path / "bad.setpoints.csv"
    bad.write_text("\n".join(lines[:100] + [",".join(cells)] + lines[101:]) + "\n")
    (tmp_path / "bad.plan.json").write_text(json_path.read_text())
    with pytest.raises(LimitError, match=r"row 101 .*azimuth.* rate beyond 4 deg/s"):
        read_setpoints(bad)
    # a slower mount refuses a file planned for a faster one, before anything moves
    slow = mount_from_dict({"type": "azel", "axes": {"azimuth": _axis(-180, 540, rate=2.0),
                                                     "elevation": _axis(0, 90, rate=2.0)}})
    with pytest.raises(LimitError, match="rate beyond 2 deg/s"):
        read_setpoints(csv_path, slow)


@pytest.mark.slow
def test_classification_at_many_rates_is_the_per_mount_classification(catalogue):
    """needs_reshaping_at_rates computes the demand once for all rates; it must give what a mount
    built with each rate gets from needs_reshaping, on real passes and every mount type."""
    from dataclasses import replace

    from planner.passlist import needs_reshaping
    from planner.plan import needs_reshaping_at_rates
    station = orbit.PRESET_STATIONS["fer-zagreb"]
    passes = [p for p in orbit.find_passes(catalogue.select(["25544", "33591", "28654", "43013"]), station,
                                           "2023-07-04T00:00", "2023-07-05T00:00", 0.0)
              if not (p.starts_in_progress or p.ends_in_progress)]
    rates = (1.0, 2.0, 3.0, 4.0, 6.0, 12.0)
    seen = set()
    for m in (AZEL, AZEL_FLIP, load_mount("cgc-type1-xy"), load_mount("fersat-azxy")):
        for p in passes[:12]:
            t = p.sample_times_s(1.0)
            got = needs_reshaping_at_rates(p, m, rates, los=(t, *p.los_derivatives(t)))
            assert got == needs_reshaping_at_rates(p, m, rates)
            want = [needs_reshaping(p, replace(m, axes=tuple(replace(ax, max_rate_deg_s=r) for ax in m.axes)),
                                    PlanOptions()) for r in rates]
            assert got == want, (m.name, p.satellite.name, p.aos)
            assert got == sorted(got, reverse=True)       # a faster rotator never needs more
            seen.update(got)
    assert seen == {True, False}                          # both answers occur among these passes


def test_baselines_without_a_plan_are_the_plans_baselines(iss_pass, iss_plans, zenith, zenith_plans):
    """baselines_for runs the baselines on the best discrete strategy without the optimiser: where
    the plan kept that strategy, they are the plan's baselines exactly (and obey the limits)."""
    from planner.plan import baselines_for, choose_strategies
    compared = 0
    for p, m, plan in ((iss_pass, AZEL, iss_plans["convex"]), (zenith, AZEL, zenith_plans["azel"]),
                       (zenith, AZEL_FLIP, zenith_plans["flip"])):
        first = choose_strategies(p, m)[0][0]
        got = baselines_for(p, m, PlanOptions(solver="convex"))
        for b in got.values():
            check(mount_to_dict(plan.mount), b.t_s, b.q_deg, b.rate_deg_s, b.accel_deg_s2, plan.los_enu[plan.in_pass],
                  b.error_deg)
        if (plan.strategy.branch, plan.strategy.turns) != (first.branch, first.turns):
            continue
        assert got.keys() == plan.baselines.keys()
        for k in got:
            np.testing.assert_array_equal(got[k].error_deg, plan.baselines[k].error_deg)
            np.testing.assert_array_equal(got[k].q_deg, plan.baselines[k].q_deg)
        compared += 1
    assert compared >= 2


# ---- issue 16: running start, honest status, start state, other swing, beam offset -------------

def _xy_axis_mount():
    ax = _axis(-90, 90, jerk=50.0)
    return mount_from_dict({"type": "xy", "x_axis_azimuth_deg": 0.0, "axes": {"x": ax, "y": dict(ax)}})


@pytest.fixture(scope="module")
def xy_aos_pass(catalogue):
    """IRIDIUM 144 rises 0.6 deg from the X axis (north-south) over FER Zagreb: X needs far more
    than 4 deg/s in its first seconds."""
    passes = orbit.find_passes(catalogue.select(["43249"]), orbit.PRESET_STATIONS["fer-zagreb"],
                               "2023-07-04T16:45", "2023-07-04T17:10", 0.0)
    return passes[0]


def test_running_start_before_aos_beats_the_start_from_rest_on_an_xy_aos_keyhole(xy_aos_pass):
    m = _xy_axis_mount()
    rest = validated(plan_pass(xy_aos_pass, m, PlanOptions(solver="convex", objective="max", running_start=False)))
    run = validated(plan_pass(xy_aos_pass, m, PlanOptions(solver="convex", objective="max")))
    assert rest.t_s[0] == 0.0 and run.t_s[0] < 0.0 and run.t_s[-1] > xy_aos_pass.duration_s
    follower = run.baselines["follower"].metrics()
    assert run.metrics()["max_error_deg"] < 0.6 * rest.metrics()["max_error_deg"]
    assert run.metrics()["max_error_deg"] < 0.6 * follower["max_error_deg"]
    assert run.metrics()["time_above_tolerance_s"] < follower["time_above_tolerance_s"]
    # at AOS the X axis is already moving, from a pre-position the optimiser chose
    k0 = int(np.flatnonzero(run.in_pass)[0])
    assert abs(run.rate_deg_s[k0, 0]) > 1.0
    assert abs(run.q_deg[0, 0] - run.reference_q_deg[k0, 0]) > 1.0
    assert run.status == "ok" and run.shipped == "plan"


def test_pre_roll_rows_in_the_setpoint_file(tmp_path, xy_aos_pass):
    import json

    from planner.job import PlanJob, write_outputs
    plan = plan_pass(xy_aos_pass, _xy_axis_mount(), PlanOptions(solver="convex"))
    csv_path, json_path = write_outputs(PlanJob(plan, xy_aos_pass, 1, ()), tmp_path, figure=False)
    table = read_setpoints(csv_path)
    meta = json.loads(json_path.read_text())
    assert meta["motion_start_utc"] == table.time_utc[0] and meta["motion_end_utc"] == table.time_utc[-1]
    assert orbit.to_seconds(meta["motion_start_utc"])[0] < xy_aos_pass.aos_s
    pre = table.t_s < 0
    assert pre.sum() >= 10 and np.all(table.target_elevation_deg[pre] < 0.0)    # below the horizon
    u = xy_aos_pass.los_enu(table.t_s)
    check(table.metadata["mount"], table.t_s, table.q_deg, table.rate_deg_s, table.accel_deg_s2, u,
          table.planned_error_deg, error_tol_deg=2e-6)
    check_pre_roll(table.t_s, table.rate_deg_s, table.accel_deg_s2, u, rest_tol=1e-8)


def test_a_solver_failure_ships_a_baseline_and_says_so(monkeypatch, iss_pass, capsys, tmp_path):
    from planner import convex
    from planner.reshape import WindowSolution

    def broken(self, p, q_init, warm=None):
        return WindowSolution(np.empty(0), np.empty(0), np.empty(0), np.empty(0), np.inf,
                              "failed: SolverError (4 times)", "convex", 4, 0.0)
    monkeypatch.setattr(convex.ConvexReshaper, "solve", broken)
    plan = validated(plan_pass(iss_pass, AZEL, PlanOptions(solver="convex")))
    assert plan.status == "baseline-shipped: solver-failed"
    assert plan.shipped in plan.baselines and "the solver found no solution" in plan.status_reason
    np.testing.assert_array_equal(plan.q_deg, plan.baselines[plan.shipped].q_deg)
    import json

    from planner.cli import EXIT_BASELINE_SHIPPED, main
    assert main(["--json", "--out", str(tmp_path), "--solver", "convex"]) == EXIT_BASELINE_SHIPPED == 3
    s = json.loads(capsys.readouterr().out)
    assert s["status"] == "baseline-shipped: solver-failed" and s["shipped"] in s["baselines"]


def test_casadi_result_is_shipped_by_default_and_the_window_says_why(iss_plans):
    plan = iss_plans["casadi"]
    assert any(w.solver == "casadi" and w.shipped_because.startswith("casadi: IPOPT optimal (") for w in plan.windows)
    # the keyhole (with CasADi 3.8's IPOPT its minimax optimum ties the convex worst error but spends 0.2 s more
    # above the tolerance, so max-then-time ships the convex result and says so)
    keyhole = max(plan.windows, key=lambda w: w.max_error_deg)
    assert (keyhole.solver == "casadi" and keyhole.shipped_because.startswith("casadi: IPOPT optimal (")
            or keyhole.solver == "convex" and "worse on the time above the tolerance" in keyhole.shipped_because)
    assert plan.metrics()["time_above_tolerance_s"] <= iss_plans["convex"].metrics()["time_above_tolerance_s"] + 1e-9
    assert plan.options.objective == "max-then-time"
    for w in plan.windows:
        assert w.status == "ok" and w.shipped_because.startswith(w.solver)
        if w.solver == "convex":        # only when IPOPT fails or ends worse beyond its tolerance
            assert "IPOPT" in w.shipped_because and ("worse" in w.shipped_because or "optimal" not in w.shipped_because)


def test_casadi_ships_unless_it_fails_or_ends_worse_beyond_its_tolerance(iss_plans):
    from dataclasses import replace as rep

    from planner.windows import CASADI_REL_TOL, casadi_ships
    prob, sol = max(iss_plans["convex"].window_solutions, key=lambda ps: ps[1].max_error_deg)
    prob = rep(prob, objective="max")
    err = sol.max_error_deg
    worst = int(np.argmax(np.where(prob.scored, prob.errors_deg(sol.q), -1.0)))

    def nudged(k_deg):     # the solution with its worst knot moved off by about k_deg more error
        q = sol.q.copy()
        for dq in np.linspace(0, 5 * k_deg, 2001)[1:]:
            q[worst] = sol.q[worst] + dq
            if prob.errors_deg(q)[worst] - err >= k_deg:
                break
        return rep(sol, q=q, status="optimal", solver="casadi")
    assert casadi_ships(rep(sol, status="optimal"), sol, prob)[0]            # a tie ships CasADi's result
    assert casadi_ships(nudged(0.2 * CASADI_REL_TOL * err), sol, prob)[0]   # within IPOPT's tolerance: CasADi
    ok, why = casadi_ships(nudged(20 * CASADI_REL_TOL * err + 0.01 * prob.tolerance_deg), sol, prob)
    assert not ok and why.startswith("convex: IPOPT's optimum (worst error") and "beyond IPOPT's tolerance" in why
    ok, why = casadi_ships(rep(sol, status="max-iterations"), sol, prob)
    assert not ok and why == "convex: IPOPT max-iterations"
    # the mean square of a window far inside the tolerance (the pre-roll): 1e-5 relative, not 1e-5 deg^2
    small, tiny = min(iss_plans["convex"].window_solutions, key=lambda ps: ps[1].max_error_deg)
    small = rep(small, objective="loss")
    b = small.objective_value(tiny.q)
    assert b < 1e-5                                       # below the old absolute floor
    k = int(np.argmax(np.where(small.scored, small.errors_deg(tiny.q), -1.0)))
    for rel, ships in ((0.2 * CASADI_REL_TOL, True), (50 * CASADI_REL_TOL, False)):
        q, lo, hi = tiny.q.copy(), 0.0, 1.0          # the knot moved until the mean square is b (1 + rel)
        for _ in range(60):
            q[k] = tiny.q[k] + (lo + hi) / 2
            lo, hi = ((lo + hi) / 2, hi) if small.objective_value(q) < b * (1 + rel) else (lo, (lo + hi) / 2)
        q[k] = tiny.q[k] + hi
        assert b * (1 + rel) <= small.objective_value(q) < b * (1 + 2 * rel)
        ok, why = casadi_ships(rep(tiny, q=q, status="optimal", solver="casadi"), tiny, small)
        assert ok == ships, (rel, why)


def test_under_max_then_time_casadi_ships_only_without_more_time_above_the_tolerance(iss_plans):
    from dataclasses import replace as rep

    from planner.windows import _time_above, lexicographic_ships
    plan = iss_plans["convex"]
    prob, sol = max(plan.window_solutions, key=lambda ps: ps[1].max_error_deg)
    opts = plan.options
    t_sol = _time_above(prob, sol, opts.tolerance_deg, opts.rate_hz)
    assert lexicographic_ships(rep(sol, solver="casadi"), t_sol, prob, opts, "casadi: tie") == (True, "casadi: tie")
    worse = rep(sol, q=sol.q + 0.15, solver="casadi")          # every axis 0.15 deg off: more time above 0.1 deg
    t_worse = _time_above(prob, worse, opts.tolerance_deg, opts.rate_hz)
    assert t_worse > t_sol
    ok, why = lexicographic_ships(worse, t_sol, prob, opts, "casadi: IPOPT optimal")
    assert not ok and why == (f"convex: IPOPT's optimum is worse on the time above the tolerance ({t_worse:.1f} s in "
                              f"the window, convex {t_sol:.1f} s; max-then-time ranks the time second)")


def test_a_casadi_tie_on_the_worst_error_does_not_ship_more_time_above_the_tolerance(catalogue):
    """STARLINK-4646 over FER Zagreb, 2023-07-04 06:13 (a zenith pass), AZ/EL at 4 deg/s: IPOPT's
    minimax optimum of the keyhole window tied the convex worst error (0.225718 against 0.225714
    deg) and was shipped, with 13.8 s above the tolerance where the convex plan has 11.4 s."""
    p = orbit.find_passes(catalogue.select(["53737"]), orbit.PRESET_STATIONS["fer-zagreb"], "2023-07-04T06:00",
                          "2023-07-04T06:40", 0.0)[0]
    m = load_mount("azel-4dps")
    convex, casadi = (validated(plan_pass(p, m, PlanOptions(solver=s))) for s in ("convex", "casadi"))
    a, b = convex.metrics(), casadi.metrics()
    assert b["max_error_deg"] <= a["max_error_deg"] * 1.01
    assert b["time_above_tolerance_s"] <= a["time_above_tolerance_s"] + 1e-9
    assert any("ranks the time second" in w.shipped_because for w in casadi.windows)


def test_plan_from_a_given_start_state(iss_pass):
    from planner.plan import StartState
    ref = plan_pass(iss_pass, AZEL, PlanOptions(solver="convex"))
    k0 = int(np.flatnonzero(ref.in_pass)[0])
    q_aos = ref.reference_q_deg[k0]
    state = StartState(-8.0, (q_aos[0] + 20.0, 5.0), (-1.0, 0.5))          # moving, 20 deg away
    plan = validated(plan_pass(iss_pass, AZEL, PlanOptions(solver="convex", start_state=state)))
    assert plan.t_s[0] == -8.0
    np.testing.assert_allclose(plan.q_deg[0], state.q_deg, atol=1e-9)
    np.testing.assert_allclose(plan.rate_deg_s[0], state.rate_deg_s, atol=1e-9)
    assert plan.slew.duration_s == 0.0
    assert abs(plan.metrics()["max_error_deg"] - ref.metrics()["max_error_deg"]) < 0.02 * ref.metrics()["max_error_deg"]
    with pytest.raises(ValueError, match="3 joint angles"):
        plan_pass(iss_pass, AZEL, PlanOptions(start_state=StartState(0.0, (1.0, 2.0, 3.0))))
    with pytest.raises(LimitError, match="'azimuth' rate 9 is outside -4..4"):
        plan_pass(iss_pass, AZEL, PlanOptions(start_state=StartState(0.0, (100.0, 5.0), (9.0, 0.0))))


def test_a_start_state_after_the_keyhole_plans_the_turn_the_mount_is_on(iss_pass):
    """Mid-pass, 10 s after the culmination (the azimuth has crossed 180 deg since AOS): the
    candidates' whole turns count from the start state's instant, like the plan's own path, and
    the turn the mount is on comes first. Both turns of the same pointing fit the travel
    (-180..540); at rest on the line of sight, moving at 2 deg/s there, a 10 deg/s^2 axis falls
    behind by about v^2 / 2a = 0.2 deg: far below a degree, while a turn away is 90 s of slew.
    (Counted from AOS, the turn was off by one: the plan started 360 deg from the mount and its
    start window was infeasible, so a baseline from AOS was shipped.)"""
    from planner.plan import StartState
    from planner.strategy import choose_strategies
    t0 = float(iss_pass.tca_s - iss_pass.aos_s) + 10.0
    la = iss_pass.look(np.array([t0]))
    az, el = float(la.azimuth_deg[0]) % 360.0, float(la.elevation_deg[0])
    for start_az, turns in ((az, (0, 0)), (az + 360.0, (1, 0))):
        opts = PlanOptions(solver="convex", start_state=StartState(t0, (start_az, el)))
        assert choose_strategies(iss_pass, AZEL, opts)[0][0].turns == turns
        plan = validated(plan_pass(iss_pass, AZEL, opts))
        assert plan.shipped == "plan" and plan.t_s[0] == t0
        np.testing.assert_allclose(plan.q_deg[0], (start_az, el), atol=1e-9)
        # on the turn the mount is on: 10 s on, the satellite's azimuth counted from start_az is within
        # a quarter turn of the plan's (a turn away would be 360 deg off; the plan leads the satellite
        # by tens of degrees there: the plan at hand it rejoins swung early, for the least worst error)
        az10 = start_az + (float(iss_pass.look(np.array([t0 + 10.0])).azimuth_deg[0]) - az + 180.0) % 360.0 - 180.0
        assert abs(float(np.interp(t0 + 10.0, plan.t_s, plan.q_deg[:, 0])) - az10) < 90.0
        assert plan.metrics()["max_error_deg"] < 1.0


def test_other_swing_shifts_the_whole_path_by_a_turn_to_fit_the_travel():
    from planner.mounts import JointPath
    from planner.strategy import _other_swing
    m = mount_from_dict({"type": "azel", "axes": {"azimuth": _axis(-180, 540), "elevation": _axis(0, 90)}})
    az = np.r_[np.full(20, 520.0), np.linspace(520.0, 350.0, 11), np.full(20, 350.0)]
    path = JointPath(np.column_stack([az, np.full(az.size, 60.0)]), "normal", (1, 0))
    over = np.zeros(az.size, bool)
    over[20:31] = True
    other = _other_swing(path, m, over)          # the tail alone (+360: up to 710) leaves the travel
    assert other is not None
    q = other.q_deg[:, 0]
    assert q.min() >= -180 and q.max() <= 540
    assert q[30] - q[20] == pytest.approx(360.0 - 170.0)     # swung +190 instead of -170


def test_plans_from_other_first_guesses_and_on_a_beam_offset_mount_pass_the_validator(zenith):
    offset = mount_from_dict({"type": "azel", "beam_offset_deg": 1.5, "beam_offset_direction_deg": 0.0,
                              "axes": {"azimuth": _axis(-180, 540), "elevation": _axis(0, 90)}})
    plan = validated(plan_pass(zenith, offset, PlanOptions(solver="convex", objective="max")))
    assert plan.mount.beam_offset_deg == 1.5 and plan.status == "ok"
    xy = mount_from_dict({"type": "xy", "x_axis_azimuth_deg": 30.0, "beam_offset_deg": 2.0,
                          "beam_offset_direction_deg": 90.0, "axes": {"x": _axis(-90, 90), "y": _axis(-90, 90)}})
    u = zenith.los_derivatives(np.linspace(0, zenith.duration_s, 7))[0]
    q = xy.inverse(u)
    check(mount_to_dict(xy), np.arange(7) * 1e3, q, np.zeros_like(q), np.zeros_like(q), u, np.zeros(7),
          error_tol_deg=1e-6)       # the validator's own kinematics agree with the mount's, sideways offset too
    chase = validated(plan_pass(zenith, AZEL, PlanOptions(solver="convex", objective="max",
                                                           initial_guesses=("chase",))))
    both = validated(plan_pass(zenith, AZEL, PlanOptions(solver="convex", objective="max",
                                                          initial_guesses=("reference", "chase"))))
    assert both.metrics()["max_error_deg"] <= chase.metrics()["max_error_deg"] * 1.02


def test_iteration_limits_and_limit_failures_are_reported_under_their_own_names(monkeypatch, iss_pass):
    from planner import convex, windows
    real = convex.ConvexReshaper.solve

    def capped(self, p, q_init, warm=None):
        return replace(real(self, p, q_init, warm), status="max-iterations")
    monkeypatch.setattr(convex.ConvexReshaper, "solve", capped)
    plan = validated(plan_pass(iss_pass, AZEL, PlanOptions(solver="convex")))
    assert plan.status == "iteration-limit" and plan.shipped == "plan"
    assert all(w.status == "iteration-limit" for w in plan.windows) and "iteration-limit" in plan.status_reason
    monkeypatch.setattr(convex.ConvexReshaper, "solve", real)

    def never_fits(*args, **kwargs):
        raise LimitError("step t=1.0..1.1 s needs 0.2 s within the limits, its slot is 0.1 s")
    monkeypatch.setattr(windows, "segment_setpoints", never_fits)
    plan = validated(plan_pass(iss_pass, AZEL, PlanOptions(solver="convex")))
    assert plan.status == "baseline-shipped: limit-failed" and plan.shipped in plan.baselines
    assert "no solution whose setpoints fit the limits" in plan.status_reason
    assert "solver" not in plan.status            # a limit failure is not called a solver failure


def test_pre_roll_length_follows_the_jerk_limited_ramp_when_the_acceleration_limit_is_never_reached():
    from planner.axes import time_to_rate_s
    from planner.windows import roll_s
    # 4 deg/s, 10 deg/s^2, 0.001 deg/s^3: 10 deg/s^2 is never reached on the way to 4 deg/s;
    # the ramp takes 2 sqrt(4 / 0.001) = 126.5 s, not 4/10 + 10/0.001 = 10000.4 s
    assert float(time_to_rate_s(4.0, 10.0, 0.001)) == pytest.approx(2 * np.sqrt(4000.0))
    assert float(time_to_rate_s(4.0, 10.0, 40.0)) == pytest.approx(0.4 + 0.25)   # the limit is reached
    m = mount_from_dict({"type": "azel", "axes": {
        "azimuth": dict(_axis(-180, 540), max_jerk_deg_s3=0.001), "elevation": dict(_axis(0, 90), max_jerk_deg_s3=0.001)}})
    assert roll_s(m, 1.0) == np.ceil(4 * np.sqrt(4000.0))


def test_a_knot_beyond_a_limit_is_named_with_enough_digits_to_show_the_excess():
    from planner.axes import AxisLimits
    from planner.timing import segment_setpoints
    axes = (AxisLimits("azimuth", -180, 540, 4.0, 10.0, 40.0),)
    tk = np.array([0.0, 1.0])
    with pytest.raises(LimitError, match=r"rate 4\.0000001 exceeds 4\b"):
        segment_setpoints(tk, np.array([[0.0], [4.0]]), np.array([[4.0000001], [4.0]]), np.zeros((2, 1)), axes,
                          np.array([0.0, 0.5, 1.0]))


def test_the_servo_model_heads_at_full_rate_for_a_target_hours_away_on_a_very_slow_axis():
    from planner.axes import AxisLimits
    from planner.timing import ServoSimulator
    axes = (AxisLimits("azimuth", -180, 540, 0.01, 10.0, 40.0), AxisLimits("elevation", 0, 90, 0.01, 10.0, 40.0))
    servo = ServoSimulator(axes, 0.1, [0.0, 0.0])
    for _ in range(20):        # 297 deg away: 29,700 s at 0.01 deg/s (Ruckig alone refuses: Result -101)
        q, v, a = servo.step([297.0, 45.0], [0.0, 0.0])
    assert v[0] == pytest.approx(0.01) and v[1] == pytest.approx(0.01) and 0 < q[0] < 0.02


def test_the_servo_run_is_step_by_step_bit_for_bit_near_limits_and_far_from_its_target():
    """``ServoSimulator.run`` (the compiled loop) against ``step`` row by row: a follower chasing a target that swings from one end of
    the travel to the other, a position-only target held and moved, and a very
    slow axis hours from its target (the span rule). The swing reaches into the soft margin
    (0.05 deg) at both ends, where the target is clipped and the axis brakes."""
    from planner.axes import AxisLimits
    from planner.timing import ServoSimulator
    axes = (AxisLimits("x", -90, 90, 4.0, 10.0, 50.0), AxisLimits("y", -90, 90, 0.01, 10.0, 40.0))
    t = np.arange(0.0, 240.0, 0.1)
    tq = np.column_stack([89.99 * np.sin(2 * np.pi * t / 240.0), np.where(t < 30, 80.0, -80.0)])
    tv = np.column_stack([89.99 * 2 * np.pi / 240.0 * np.cos(2 * np.pi * t / 240.0), np.zeros_like(t)])
    held = np.repeat(np.round(tq[::50], 0), 50, axis=0)[:t.size]
    for targets_q, targets_v in ((tq, tv), (held, None)):
        ran = ServoSimulator(axes, 0.1, [0.0, 0.0]).run(targets_q, targets_v)
        one = ServoSimulator(axes, 0.1, [0.0, 0.0])
        rows = [one.state] + [one.step(targets_q[k], None if targets_v is None else targets_v[k])
                              for k in range(1, t.size)]
        for got, want in zip(ran, zip(*rows)):
            np.testing.assert_array_equal(got, np.array(want))
        assert np.max(ran[0][:, 0]) > 89.9 and np.min(ran[0][:, 0]) < -89.9     # it went to both limits
        assert np.all(np.abs(ran[0][:, 0]) <= 90.0)                 # inside the travel (about the soft limit)


def test_the_baselines_in_one_servo_run_are_each_servo_stepped_alone_bit_for_bit():
    """The baselines of a keyhole pass (follower and Gpredict, both branches) in one call of the
    compiled loop, one controller group each: each gets, bit for bit, what ServoSimulator.step
    (Ruckig's Python module, cycle by cycle) gives it alone, and what run_servos gives it."""
    from planner.baselines import follower_job, run_servos, stepping_job
    from planner.strategy import pass_grid
    from planner.timing import ServoSimulator, servo_run
    p = CircularPass(500.0, 0.5, 10.0, 20.0)       # a zenith pass above 20 deg: short, with a keyhole
    m = AZEL_FLIP
    t, u, ud, udd = pass_grid(p, PlanOptions())
    jobs = []
    for branch in ("normal", "flip"):
        path = m.joint_path(u, branch)
        v, _ = m.rates(path.q_deg, ud, udd)
        jobs += [follower_job(path.q_deg, v, u, branch), stepping_job(t, path.q_deg, u, 5.0, 1.0, branch)]
    n = m.n_axes
    tq = np.concatenate([j.targets_q for j in jobs], axis=1)
    tv = np.concatenate([np.zeros_like(j.targets_q) if j.targets_v is None else j.targets_v for j in jobs], axis=1)
    q, v, a = servo_run(m.axes * len(jobs), 0.1, np.concatenate([j.q_ref[0] for j in jobs]), tq, tv,
                        starts=np.arange(0, n * len(jobs) + 1, n))
    for i, (job, got) in enumerate(zip(jobs, run_servos(m, t, jobs))):
        one = ServoSimulator(m.axes, 0.1, job.q_ref[0])
        rows = [one.state] + [one.step(job.targets_q[k], None if job.targets_v is None else job.targets_v[k])
                              for k in range(1, t.size)]
        for x, want in zip((q, v, a), zip(*rows)):
            np.testing.assert_array_equal(x[:, i * n:(i + 1) * n], np.array(want))
        np.testing.assert_array_equal(got.q_deg, q[:, i * n:(i + 1) * n])
        assert got.error_deg.max() > 0.1          # a keyhole pass: the baselines are far off somewhere


def test_the_setpoint_steps_are_compiled_and_are_their_python_reference(monkeypatch):
    """timing.segment_setpoints's Ruckig steps run in the compiled loop (planner/_loops.cpp); the
    reference (Ruckig's Python module, step by step) gives the same setpoints bit for bit on random
    constant-jerk knot motions near and beyond the limits, the same error where Ruckig raises, and
    the same failing step, duration and result where a step needs more than its slot."""
    from planner import timing
    from planner.errors import LimitError
    assert timing._loops is not None and hasattr(timing._loops, "segment")
    m = load_mount("azel-4dps")
    amax = np.array([x.max_accel_deg_s2 for x in m.axes])
    vmax = np.array([x.max_rate_deg_s for x in m.axes])
    rng = np.random.default_rng(3)
    kinds = []
    for _ in range(80):
        K = 30
        j = rng.uniform(-1, 1, (K, 2)) * np.array([x.max_jerk_deg_s3 for x in m.axes]) * rng.uniform(0.2, 1.3)
        a, v, q = np.zeros((K + 1, 2)), np.zeros((K + 1, 2)), np.zeros((K + 1, 2))
        q[0] = [10.0, 40.0]
        for k in range(K):
            a[k + 1] = a[k] + j[k]
            v[k + 1] = v[k] + a[k] + j[k] / 2
            q[k + 1] = q[k] + v[k] + a[k] / 2 + j[k] / 6
        sc = max(1.0, np.max(np.abs(a) / amax), np.max(np.abs(v) / vmax)) * rng.uniform(0.98, 1.5)
        a, v, q = a / sc, v / sc, q[0] + (q - q[0]) / sc
        got = []
        for compiled in (True, False):
            if not compiled:
                monkeypatch.setattr(timing, "_loops", None)
            try:
                got.append(timing.segment_setpoints(np.arange(K + 1.0), q, v, a, m.axes, np.arange(10 * K + 1) / 10.0))
            except LimitError as exc:
                got.append(str(exc))
            monkeypatch.undo()
        if isinstance(got[0], str):
            kinds.append("ruckig" if "leaves the limits" in got[0] else "knot")
            assert got[0] == got[1]
        else:
            kinds.append("fits")
            assert all(np.array_equal(x, y) for x, y in zip(got[0], got[1]))
    assert kinds.count("fits") > 50 and "knot" in kinds, kinds
    # a step Ruckig refuses (the target at full rate, still braking: it was above the rate before)
    t = np.array([0.0, 0.1])
    q, v, a = np.array([[10.0, 40.0], [10.4, 40.0]]), np.array([[3.9, 0], [4.0, 0]]), np.array([[1.0, 0], [-1.0, 0]])
    lims = [np.array([getattr(x, f) for x in m.axes]) for f in ("max_rate_deg_s", "max_accel_deg_s2", "max_jerk_deg_s3")]
    fail = timing._loops.segment(t, q.copy(), v.copy(), a.copy(), *lims)
    assert fail[:2] == (0, 0) and "will inevitably have reached a velocity" in fail[4]
    assert fail == timing._segment_steps_py(t, q.copy(), v.copy(), a.copy(), m.axes)
    # the same through segment_setpoints, on knots of a constant jerk (-20 deg/s^3) that it samples
    q, v, a = (np.array([[10.0, 40.0], [10.0 + 0.3995 + 0.005 - 20 * 0.001 / 6, 40.0]]),
               np.array([[3.995, 0.0], [3.995, 0.0]]), np.array([[1.0, 0.0], [-1.0, 0.0]]))
    with pytest.raises(LimitError, match=r"step t=0.000..0.100 s: the motion leaves the limits \(\[ruckig\] DoF 0"):
        timing.segment_setpoints(t, q, v, a, m.axes, t)
    # a step that needs more than its slot: 1 deg from rest to rest in 0.1 s
    t = np.array([0.0, 0.1, 0.2])
    q = np.array([[10.0, 40.0], [11.0, 40.0], [11.0, 40.0]])
    fail = timing._loops.segment(t, q.copy(), np.zeros((3, 2)), np.zeros((3, 2)), *lims)
    assert fail[:2] == (0, 1) and fail[2] > 0.5
    assert fail == timing._segment_steps_py(t, q.copy(), np.zeros((3, 2)), np.zeros((3, 2)), m.axes)


def test_the_servo_loop_is_compiled_and_its_stand_in_is_the_same_motion(monkeypatch):
    """The installed package carries the compiled loop (setup.py builds it; without it the
    baselines and sweeps run several times slower on ServoSimulator.step); the stand-in used when
    it is missing gives the same motion; a failed Ruckig update names its result, group and row."""
    from planner import timing
    from planner.axes import AxisLimits
    assert timing._loops is not None, "planner._loops is not built: reinstall with pip install -e . (needs g++)"
    axes = (AxisLimits("x", -90, 90, 4.0, 10.0, 50.0), AxisLimits("y", 0, 90, 2.0, 10.0, 40.0))
    t = np.arange(0.0, 60.0, 0.5)
    tq = np.column_stack([80.0 * np.sin(t / 10.0), 45.0 + 40.0 * np.cos(t / 7.0)])
    tv = np.column_stack([8.0 * np.cos(t / 10.0), -40.0 / 7.0 * np.sin(t / 7.0)])
    compiled = timing.servo_run(axes * 2, 0.5, np.concatenate([tq[0], tq[0]]), np.hstack([tq, tq]),
                                np.hstack([tv, np.zeros_like(tv)]), starts=[0, 2, 4], rows=[t.size, 80])
    monkeypatch.setattr(timing, "_loops", None)
    stand_in = timing.servo_run(axes * 2, 0.5, np.concatenate([tq[0], tq[0]]), np.hstack([tq, tq]),
                                np.hstack([tv, np.zeros_like(tv)]), starts=[0, 2, 4], rows=[t.size, 80])
    for x, y in zip(compiled, stand_in):
        np.testing.assert_array_equal(x[:, :2], y[:, :2])
        np.testing.assert_array_equal(x[:80, 2:], y[:80, 2:])
    assert np.ptp(compiled[0][:, 0]) > 100.0          # it moved
    monkeypatch.undo()
    bad = tv.copy()
    bad[5, 1] = np.nan
    with pytest.raises(RuntimeError, match=r"ErrorInvalidInput .*result -100\) in group 0 at row 5"):
        timing.servo_run(axes, 0.5, tq[0], tq, bad)


def _cvxpy_subproblem(c, jac, qbar, delta, lim, start, end, h, free_start_q, end_kind, objective, cap, tol, wx):
    """The SCP subproblem of planner.convex written in cvxpy (the modelling layer it used to be
    built with): the oracle of its direct Clarabel build."""
    import cvxpy as cp

    from planner.convex import SLACK_WEIGHT
    from planner.reshape import JERK_WEIGHT, TIE_BREAK, rate_control_point
    N, n = qbar.shape
    K = N - 1
    q, v, a, j, t = cp.Variable((N, n)), cp.Variable((N, n)), cp.Variable((N, n)), cp.Variable((K, n)), cp.Variable()
    s = cp.Variable((N, n), nonneg=True)
    e = c + sum(cp.multiply(jac[:, :, i], cp.hstack([q[:, i:i + 1]] * 3)) for i in range(n))
    cons = [q[1:] == q[:-1] + h * v[:-1] + (h * h / 2) * a[:-1] + (h ** 3 / 6) * j,
            v[1:] == v[:-1] + h * a[:-1] + (h * h / 2) * j, a[1:] == a[:-1] + h * j,
            q >= lim["qmin"], q <= lim["qmax"], cp.abs(v) <= lim["vmax"], cp.abs(a) <= lim["amax"],
            cp.abs(j) <= lim["jmax"], cp.abs(rate_control_point(v[:-1], a[:-1], h)) <= lim["vmax"],
            q[:-1] + (h / 2) * v[:-1] + (h * h / 8) * a[:-1] + (h ** 3 / 48) * j >= lim["qmin"],
            q[:-1] + (h / 2) * v[:-1] + (h * h / 8) * a[:-1] + (h ** 3 / 48) * j <= lim["qmax"],
            v[0] == start[1], a[0] == start[2], cp.abs(q - qbar) <= delta + s]
    if not free_start_q:
        cons.append(q[0] == start[0])
    if end_kind == "fixed":
        cons += [q[K] == end[0], v[K] == end[1], a[K] == end[2]]
    elif end_kind == "rest":
        cons += [v[K] == 0, a[K] == 0]
    tie, smooth = cp.sum_squares(e) / N, JERK_WEIGHT * cp.sum_squares(j) / K
    if objective == "max":
        cons.append(cp.norm(e, 2, axis=1) <= t)
        obj = t + TIE_BREAK * tie + smooth
    elif objective == "time":
        x = cp.Variable(N, nonneg=True)
        cons += [cp.norm(e, 2, axis=1) <= cap, cp.norm(e, 2, axis=1) - tol <= x]
        obj = cp.sum(cp.multiply(wx, x)) / N + TIE_BREAK * tie + smooth
    else:
        obj = tie + smooth
    prob = cp.Problem(cp.Minimize(obj + SLACK_WEIGHT * cp.sum(s) / N), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError:
        # the second try planner.convex makes too (_Direct.retry_settings): more equilibration, a
        # larger static regularisation; what is compared is the model, not Clarabel's first try
        prob.solve(solver=cp.CLARABEL, equilibrate_max_iter=50, static_regularization_constant=1e-7)
    return prob.status, q.value, j.value


@pytest.mark.parametrize("objective,end_kind,free_start", [("max", "rest", True), ("max", "fixed", False),
                                                           ("time", "fixed", False), ("loss", "free", True)])
def test_the_direct_clarabel_subproblem_is_the_cvxpy_model(iss_plans, objective, end_kind, free_start):
    """planner.convex builds its conic programme for Clarabel by hand; one SCP subproblem of a real
    keyhole window (linearised about a perturbed guess) has the solution the cvxpy model has."""
    from dataclasses import replace as rep

    from planner.convex import ConvexReshaper, _chord_deg
    prob, sol = max(iss_plans["convex"].window_solutions, key=lambda ps: ps[1].max_error_deg)
    start = prob.start.copy()
    start[0] = np.nan if free_start else prob.full_q(sol.q)[0]
    end = None if end_kind == "free" else prob.end.copy()
    if end_kind == "rest":
        end[0], end[1], end[2] = np.nan, 0.0, 0.0
    cap = sol.max_error_deg * 1.05
    prob = rep(prob, start=start, end=end, objective=objective, error_cap_deg=cap if objective == "time" else np.inf)
    mv = prob.moving
    qbar = sol.q + 0.3 * np.sin(np.arange(sol.q.shape[0]))[:, None]
    cst, jac = ConvexReshaper._linearise(prob, qbar)
    lim = prob.limits()
    st = np.nan_to_num(prob.start[:, mv])
    en = np.nan_to_num(prob.end[:, mv]) if prob.end is not None else np.zeros((3, len(mv)))
    wx = np.linspace(0.5, 2.0, prob.t_s.size)
    args = (cst, jac, qbar, 5.0, lim, st, en, _chord_deg(cap), _chord_deg(prob.tolerance_deg), wx)
    status, q, v, a, j = ConvexReshaper()._compiled(prob).solve(*args)
    ref_status, ref_q, ref_j = _cvxpy_subproblem(cst, jac, qbar, 5.0, lim, st, en, prob.h_s, prob.free_start_q,
                                                 prob.end_kind, objective, _chord_deg(cap),
                                                 _chord_deg(prob.tolerance_deg), wx)
    assert {status, ref_status} <= {"optimal", "optimal_inaccurate"}, (status, ref_status)   # SCP takes either

    def value(q, j):     # the subproblem's objective at a solution (the optimum may be flat in q: compare values)
        from planner.convex import SLACK_WEIGHT
        from planner.reshape import JERK_WEIGHT, TIE_BREAK
        e = np.linalg.norm(cst + np.einsum("kri,ki->kr", jac, q), axis=1)
        n_k = q.shape[0]
        tie = np.sum(e ** 2) / n_k
        rest = JERK_WEIGHT * np.sum(j ** 2) / (n_k - 1) + SLACK_WEIGHT * np.sum(np.maximum(np.abs(q - qbar) - 5.0, 0)) / n_k
        if objective == "max":
            return np.max(e) + TIE_BREAK * tie + rest
        if objective == "time":
            return np.sum(wx * np.maximum(e - _chord_deg(prob.tolerance_deg), 0)) / n_k + TIE_BREAK * tie + rest
        return tie + rest
    assert abs(value(q, j) - value(ref_q, ref_j)) <= 1e-5 * abs(value(ref_q, ref_j)) + 1e-7
    assert not np.allclose(q, qbar, atol=1e-3)        # the step moved: the comparison is not of two no-ops


def test_a_park_outside_the_travel_is_refused_naming_the_axis(iss_pass):
    """PlanOptions.park_deg (where the slew starts) is checked against the travel like a start
    state, before any planning; it used to be timed as a slew from where the mount cannot be."""
    for park, said in (((0.0, 95.0), "park_deg: axis 'elevation' 95 is outside 0..90"),
                       ((float("nan"), 0.0), "park_deg: axis 'azimuth' nan is outside -180..540")):
        with pytest.raises(LimitError, match=re.escape(said)):
            plan_pass(iss_pass, AZEL, PlanOptions(park_deg=park))
    onoff = load_mount("g5500-gs232b")
    with pytest.raises(LimitError, match="park_deg: axis 'elevation' -5 is outside"):
        plan_pass(iss_pass, onoff, PlanOptions(park_deg=(0.0, -5.0)))
