"""Sweeps: every pass in every cell, pass rows in Parquet and the cell CSV from them, resume
without redoing work, the same rows on a Dask LocalCluster and on a loopback ``dask scheduler``
+ ``dask worker`` pair, the config file, the figures; the fast evaluator against plan_pass and
the batched baselines against the one-by-one ones."""

import csv
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from studies import sweep
from studies.sweep import SweepConfig, heatmaps, load_config, read_passes, run_sweep, summary

CFG = SweepConfig(days=1.0, betas_deg=(0.0, 90.0), rates_deg_s=(3.0, 6.0), mounts=("azel", "xy"),
                  passes_per_unit=3)


def _same(a, b):
    assert [r["key"] for r in a] == [r["key"] for r in b]
    for ra, rb in zip(a, b):
        assert set(ra) == set(rb)
        for k in ra:
            if isinstance(ra[k], (str, bool)) or ra[k] is None:
                assert ra[k] == rb[k], k
            elif math.isnan(ra[k]):
                assert math.isnan(rb[k]), k
            else:
                assert ra[k] == pytest.approx(rb[k], rel=1e-12, abs=1e-15), k


def _pass_rows(folder):
    return read_passes(Path(folder) / "passes")


@pytest.fixture(scope="module")
def local_rows(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "sweep.csv"
    return out, run_sweep(CFG, out, workers=2, resume=False)


def test_every_pass_in_every_cell_with_parquet_rows(local_rows):
    out, rows = local_rows
    n_pass = len(sweep.scenario_passes(CFG))
    assert len(rows) == len(sweep.cells(CFG)) == 6
    prows = _pass_rows(out.parent)
    assert len(prows) == n_pass * 6                         # one row per (pass, cell)
    _same(read_passes(out.parent), prows)                   # the output folder reads as its passes/ folder
    with pytest.raises(FileNotFoundError, match="expected a sweep's output folder"):
        read_passes(out.parent / "no-such-sweep")
    assert set(sweep.PASS_FIELDS) <= set(prows[0])
    assert {r["satellite"] for r in prows} == {"FERSAT-like 500 km SSO"}
    for r in rows:
        assert r["passes"] == r["evaluated"] == n_pass >= 4 and 0 <= r["keyhole"] <= r["fits"] <= r["passes"]
        for s in sweep.STRATEGIES:
            assert 0.0 <= r[f"{s}_frac_within_tol"] <= 1.0
            assert r[f"{s}_frac_within_tol_se"] == 0.0       # every pass evaluated: no sampling error
        assert r["gpredict_frac_within_tol"] == 0.0           # 5 deg steps never hold 0.1 deg
        mine = [p for p in prows if p["key"] == r["key"]]
        # the CSV row is computed from the pass rows
        assert r["plan_worst_error_deg"] == max(p["plan_worst_error_deg"] for p in mine)
        assert r["follower_link_lost_s"] == pytest.approx(sum(p["follower_link_lost_s"] for p in mine), rel=1e-12)
        assert r["keyhole"] == sum(p["keyhole"] for p in mine)
        for p in mine:
            # the plan's error is the tube's minimax; the follower is one of the paths in the tube
            assert p["plan_worst_error_deg"] <= p["follower_worst_error_deg"] + 1e-9
            if not p["keyhole"]:
                assert p["plan_worst_error_deg"] == 0.0      # a running start follows the reference
    with open(out) as f:
        assert len(list(csv.DictReader(f))) == 6


def test_resume_redoes_nothing_and_finishes_an_interrupted_sweep(local_rows, tmp_path, monkeypatch):
    import shutil
    out, rows = local_rows
    calls = []
    real = sweep.evaluate_unit
    monkeypatch.setattr(sweep, "evaluate_unit", lambda u, cfg: calls.append(u.name) or real(u, cfg))
    again = run_sweep(CFG, out, workers=1)
    assert calls == [] and len(again) == 6
    _same(rows, again)
    # an interrupted sweep: two cells in the CSV, and one Parquet part of an unfinished group lost
    part = tmp_path / "part"
    shutil.copytree(out.parent, part)
    lines = (part / "sweep.csv").read_text().splitlines()
    (part / "sweep.csv").write_text("\n".join(lines[:3]) + "\n")
    lost = sorted((part / "passes").glob("xy_b90*.parquet"))[0]
    lost.unlink()
    done = run_sweep(CFG, part / "sweep.csv", workers=1)
    assert calls == [lost.stem] and len(done) == 6
    _same(sorted(rows, key=lambda r: r["key"]), sorted(done, key=lambda r: r["key"]))
    _same(_pass_rows(out.parent), _pass_rows(part))


def test_dask_local_cluster_gives_the_local_rows(local_rows, tmp_path):
    from distributed import LocalCluster
    out, rows = local_rows
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        dask_rows = run_sweep(CFG, tmp_path / "dask.csv", scheduler=cluster.scheduler_address)
    _same(rows, dask_rows)
    _same(_pass_rows(out.parent), _pass_rows(tmp_path))


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.realtime
@pytest.mark.slow
def test_dask_scheduler_and_worker_processes_give_the_local_rows(local_rows, tmp_path):
    """The multi-machine recipe of the README on one machine: ``dask scheduler`` and ``dask worker``
    as separate processes on the loopback."""
    from distributed import Client
    out, rows = local_rows
    port = _free_port()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(sweep.__file__).parents[1]),
                                                       os.environ.get("PYTHONPATH", "")]))
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    sched = subprocess.Popen(dask + ["--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        address = f"tcp://127.0.0.1:{port}"
        worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1",
                                   "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1"], env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 60
        while True:
            try:
                with Client(address, timeout=5) as c:
                    c.wait_for_workers(1, timeout=60)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        dask_rows = run_sweep(CFG, tmp_path / "sweep.csv", scheduler=address)
    finally:
        for proc in (worker, sched):
            if proc is not None:
                proc.terminate()
        for proc in (worker, sched):
            if proc is not None:
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
    _same(rows, dask_rows)
    _same(_pass_rows(out.parent), _pass_rows(tmp_path))


def test_scheduler_without_dask_says_to_install_the_extra(tmp_path, capsys, monkeypatch):
    import builtins

    from studies.sweep_cli import main
    real = builtins.__import__

    def no_dask(name, *a, **k):
        if name.split(".")[0] in ("distributed", "dask"):
            raise ImportError(f"No module named {name!r}")
        return real(name, *a, **k)
    monkeypatch.setattr(builtins, "__import__", no_dask)
    cfg_path = tmp_path / "grid.toml"
    cfg_path.write_text('days = 1\nmounts = ["azel"]\nrates_deg_s = [3]\n')
    assert main(["--config", str(cfg_path), "--out", str(tmp_path / "o"), "--scheduler", "tcp://127.0.0.1:1"]) == 1
    err = capsys.readouterr().err
    assert "keyhole-planner[dask]" in err and "Traceback" not in err


@pytest.mark.realtime
def test_scheduler_not_running_says_so_without_a_traceback(tmp_path, capsys):
    import socket

    import dask

    from studies.sweep_cli import main
    with socket.socket() as s:      # a loopback port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg_path = tmp_path / "grid.toml"
    cfg_path.write_text('days = 1\nmounts = ["azel"]\nrates_deg_s = [3]\n')
    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
        code = main(["--config", str(cfg_path), "--out", str(tmp_path / "o"), "--scheduler", f"tcp://127.0.0.1:{port}"])
    err = capsys.readouterr().err
    assert code == 1 and "no Dask scheduler answered" in err and "dask scheduler" in err, err
    assert "Traceback" not in err


@pytest.mark.parametrize("n_betas", [4, 36])
def test_heat_map_title_clears_the_panel_titles(local_rows, tmp_path, monkeypatch, n_betas):
    from matplotlib.figure import Figure
    _, rows = local_rows
    base = [r for r in rows if r["mount"] == "xy" and r["beta_deg"] == rows[-1]["beta_deg"]]
    grid = [dict(r, beta_deg=5.0 * i) for i in range(n_betas) for r in base]
    seen = []
    real_savefig = Figure.savefig

    def savefig(fig, *a, **k):
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        seen.append((fig._suptitle.get_window_extent(r), [ax.title.get_window_extent(r) for ax in fig.axes
                                                          if ax.get_title()]))
        return real_savefig(fig, *a, **k)
    monkeypatch.setattr(Figure, "savefig", savefig)
    sweep.heatmaps(grid, tmp_path)
    sup, titles = seen[0]
    assert titles and all(sup.y0 >= t.y1 for t in titles), (sup, titles)


def test_flip_capable_azel_and_sampling_as_an_option():
    cfg = SweepConfig(days=1.0, rates_deg_s=(4.0,), mounts=("azel-flip",), sample_passes_per_cell=3)
    (u,) = sweep.units(cfg, sweep.cells(cfg))
    assert len(u.passes) == 3
    rows = sweep.evaluate_unit(u, cfg)
    row = sweep.cell_row(u.cells[0], rows, cfg)
    assert row["evaluated"] == 3 < row["passes"]
    assert 0.0 < row["plan_frac_within_tol_se"] <= 0.5       # a sample says how uncertain it is
    assert row["plan_frac_within_tol"] >= row["satnogs_frac_within_tol"]


def test_config_file_figures_and_summary(local_rows, tmp_path):
    _, rows = local_rows
    cfg_path = tmp_path / "grid.toml"
    cfg_path.write_text('scenario = "fersat-sso"\ndays = 1\nmounts = ["xy"]\n'
                        'betas_deg = {start = 0, stop = 180, step = 5}\nrates_deg_s = [2, 3, 4, 5, 6, 8]\n')
    cfg = load_config(cfg_path)
    assert len(cfg.betas_deg) == 37 and len(sweep.cells(cfg)) == 37 * 6
    cfg_path.write_text('scenario = "fersat-sso"\nbeta = 3\n')
    with pytest.raises(ValueError, match="unknown keys \\['beta'\\]"):
        load_config(cfg_path)
    figs = heatmaps(rows, tmp_path)
    assert {f.name for f in figs} == {"sweep_xy_beta_rate.png", "sweep_decision.png"}
    assert all(f.stat().st_size > 20_000 for f in figs)
    assert "xy" in summary(rows) and "azel" in summary(rows)
    # cell edges halfway between uneven grid values: rate 3 between 2.5 and 3.5, beta 0 from -22.5
    assert list(sweep._edges([2.0, 3.0, 4.0, 6.0])) == [1.5, 2.5, 3.5, 5.0, 7.0]
    assert list(sweep._edges([0.0, 45.0, 90.0])) == [-22.5, 22.5, 67.5, 112.5]
    assert sweep.best_beta(rows, "xy") in (0.0, 90.0) and math.isnan(sweep.best_beta(rows, "azel"))


def test_resume_refuses_a_csv_of_another_configuration(local_rows, tmp_path, capsys):
    import shutil
    from dataclasses import replace

    from studies.sweep_cli import main
    out, rows = local_rows
    shutil.copytree(out.parent, tmp_path / "copy")
    copy = tmp_path / "copy" / "sweep.csv"
    before = copy.read_text()
    with pytest.raises(ValueError, match=r"days: 1\.0 there, 2\.0 now"):
        run_sweep(replace(CFG, days=2.0), copy, workers=1)
    assert copy.read_text() == before                      # nothing lost, nothing appended
    side = copy.with_suffix(".config.json")
    good = side.read_text()
    side.write_text("{not json")
    with pytest.raises(ValueError, match="sweep.config.json: not the JSON record"):
        run_sweep(CFG, copy, workers=1)
    side.write_text(good)
    # a grown grid resumes: only the new cells are evaluated
    grown = replace(CFG, mounts=("azel",), rates_deg_s=(3.0, 6.0, 8.0))
    rows2 = run_sweep(grown, copy, workers=1)
    assert [r["key"] for r in rows2] == [c.key for c in sweep.cells(grown)]
    _same([r for r in rows if r["mount"] == "azel"], rows2[:2])
    # a CSV of other columns is refused by the command with the file named, exit 1
    odd = tmp_path / "odd"
    odd.mkdir()
    (odd / "sweep.csv").write_text("key,mount\nx,azel\n")
    cfg_path = tmp_path / "grid.toml"
    cfg_path.write_text('days = 1\nmounts = ["azel"]\nrates_deg_s = [3]\n')
    assert main(["--config", str(cfg_path), "--out", str(odd), "--workers", "1"]) == 1
    assert f"{odd / 'sweep.csv'} has columns ['key', 'mount']" in capsys.readouterr().err
    assert (odd / "sweep.csv").read_text() == "key,mount\nx,azel\n"


def test_sampling_error_of_a_fraction():
    assert sweep._sampling_variance(10, 10, 3) == 0.0 and sweep._sampling_variance(0, 0, 0) == 0.0
    p = 6 / 7                                       # 5 of 5 sampled within: (5 + 1) / (5 + 2)
    assert sweep._sampling_variance(100, 5, 5) == pytest.approx(p * (1 - p) / 5 * 95 / 99, rel=1e-12)
    assert sweep._sampling_variance(7, 0, 0) == 0.25


def test_catalogue_scenario_reads_data_shipped_with_the_package():
    cfg = SweepConfig(scenario="catalogue-sso", n_satellites=2, days=0.3, mounts=("azel",), rates_deg_s=(4.0,))
    sats, station = sweep.SCENARIOS["catalogue-sso"](cfg)
    assert len(sats) == 2 and station == "fer-zagreb"
    assert all(s.norad_id and 96.0 < math.degrees(s.satrec.inclo) < 100.0 for s in sats)
    import tomllib
    pyproject = tomllib.loads((Path(sweep.__file__).parents[1] / "pyproject.toml").read_text())
    shipped = pyproject["tool"]["setuptools"]["package-data"]["studies"]
    assert any(Path("data/celestrak-sso-2023-07-04.tle").match(pat) for pat in shipped)
    assert (sweep.DATA / "celestrak-sso-2023-07-04.tle").is_file()


def test_fast_evaluator_agrees_with_plan_pass_and_the_baselines():
    """A small seeded sample (the benchmark prints >= 200): the batched baselines are those of
    baselines_for to 1e-3 deg; the fast plan never reports more than plan_pass by more than
    2 % + 0.005 deg, and on keyholes away from AOS and LOS (where the start does not matter) it
    agrees with it within that."""
    cfg = SweepConfig(days=3.0, mounts=("xy", "azel"), betas_deg=tuple(float(b) for b in range(0, 180, 5)),
                      rates_deg_s=(1.5, 2.0, 3.0, 4.0, 6.0))
    rows = sweep.agreement(cfg, 10, seed=9, keyhole_share=0.7)
    assert len(rows) == 10 and sum(r["keyhole"] for r in rows) == 7
    for r in rows:
        for s in sweep.BASELINES:
            assert r[f"{s}_diff_deg"] <= sweep.BASELINE_AGREEMENT_DEG, (s, r)
        allow = sweep.PLAN_AGREEMENT_REL * r["plan_pass_deg"] + sweep.PLAN_AGREEMENT_ABS_DEG
        assert r["fast_running_deg"] <= r["plan_pass_deg"] + allow, r
        inner = r["keyhole"] and r["keyhole_from_s"] > 60.0 and r["keyhole_to_s"] < r["duration_s"] - 60.0
        if inner:
            assert abs(r["fast_running_deg"] - r["plan_pass_deg"]) <= allow, r
    assert sum(r["keyhole"] and r["keyhole_from_s"] > 60.0 and r["keyhole_to_s"] < r["duration_s"] - 60.0
               for r in rows) >= 2


def test_plan_pass_reaches_the_fast_value_where_the_error_peaks_between_its_knots():
    """The benchmark's worst case (X/Y beta 55 deg, 2 deg/s, a keyhole in the last second before
    LOS): the fast evaluator reads 0.0023 deg, a relaxation (no plan does better). plan_pass at its
    default 1 s knots read 0.0276 deg (the error peaked between two knots, at 546.5 s, where the
    reference turns fastest); since issue 25 the window holding a worst error that peaks between
    knots is solved again at finer knots (windows._refine_between_knots, said in the notes), so the
    default plan is within 2 % + 0.005 deg of the fast value, as the plan at 0.5 s knots is."""
    from planner import fastplan
    from planner.plan import PlanOptions, plan_pass
    cfg = SweepConfig(days=9.0, mounts=("xy",), betas_deg=(55.0,), rates_deg_s=(2.0,))
    passes = sweep.scenario_passes(cfg)
    p = min(passes, key=lambda q: abs(q.aos_s - 742446821.6))
    assert abs(p.aos_s - 742446821.6) < 1.0
    cell = sweep.Cell("xy", 55.0, 2.0, 10.0)
    m = sweep._mount_for(sweep.make_mount(cell, 40.0), cell, p)
    ref = fastplan.reference_for(p, m, 2.0)
    fast = float(np.max(fastplan.evaluate([(ref, m.axes)], 0.1, baselines=())[0].errors_deg["plan"]))
    opts = PlanOptions(solver="convex", tolerance_deg=0.1, rate_hz=2.0)
    plan = plan_pass(p, m, opts)
    coarse = float(np.max(plan.error_deg[plan.in_pass]))
    assert any("solved again at" in n and "s knots" in n for n in plan.notes), plan.notes
    fine = sweep._plan_worst(p, m, sweep.replace(opts, knot_spacing_s=0.5))
    assert fast <= coarse + 1e-9 and fast <= fine + 1e-9             # the relaxation: no plan below it
    assert abs(fast - coarse) <= sweep._allowance(coarse)           # the default plan reaches it ...
    assert abs(fast - fine) <= sweep._allowance(fine)               # ... as finer knots do


def test_batched_servo_is_each_servo_on_its_own():
    """One servo_run call with one controller group per mount gives every mount what it gets
    alone (the baselines as plan.baselines_for runs them)."""
    from planner import fastplan
    from planner.baselines import follower, threshold_stepping
    passes = sweep.scenario_passes(CFG)
    items, alone = [], []
    for k, p in enumerate(passes[:4]):
        cell = sweep.Cell("xy" if k % 2 else "azel", 45.0 if k % 2 else math.nan, 2.0 + k, 10.0)
        m = sweep._mount_for(sweep.make_mount(cell, 40.0), cell, p)
        ref = fastplan.reference_for(p, m, 2.0)
        items.append((ref, m.axes))
        alone.append({"follower": follower(m, ref.t_s, ref.q_deg, ref.rate_deg_s, ref.los_enu).error_deg,
                      "gpredict": threshold_stepping(m, ref.t_s, ref.q_deg, ref.los_enu, 5.0, 1.0).error_deg})
    batched = fastplan.evaluate(items, 0.1, plan=False, baselines=("follower", "gpredict"))
    for a, b in zip(alone, batched):
        for name in a:
            np.testing.assert_allclose(b.errors_deg[name], a[name], rtol=0, atol=1e-12)
    # the plan's bisection is row by row too: a pass-cell batched with others (of other lengths,
    # mounts and rates) gets the envelope it gets alone
    plans = fastplan.evaluate(items, 0.1, baselines=())
    for item, together in zip(items, plans):
        np.testing.assert_array_equal(fastplan.evaluate([item], 0.1, baselines=())[0].errors_deg["plan"],
                                      together.errors_deg["plan"])
    # the closed-form beam of the batch is Mount.forward's
    for ref, _ in items:
        np.testing.assert_allclose(fastplan.beam_enu(ref.mount, ref.q_deg), ref.mount.forward(ref.q_deg), atol=1e-14)


def test_a_zenith_pass_gets_its_own_plan_envelope_in_any_batch_and_plan_pass_time_above_tolerance():
    """A FERSAT-like pass at 89.8 deg (2023-07-27 03:32) on AZ/EL at 6 deg/s. Batched with the
    other passes of 24 days, its backward sweep used to start at the batch's padded end, whose
    any-lag samples let the other azimuth swing in a step at a time: 14.5 s above the tolerance
    in a unit of 160 passes at six rates, 29 s in one of 64, 29.5 s by plan_pass. Now the same alone and in any
    batch, and within a sample (0.5 s) of plan_pass."""
    from planner import fastplan
    from planner.plan import PlanOptions, plan_pass
    cfg = SweepConfig(days=24.0, mounts=("azel",), rates_deg_s=(6.0,))
    passes = sweep.scenario_passes(cfg)
    k = min(range(len(passes)), key=lambda i: abs(passes[i].aos_s - 743700764.2))
    p = passes[k]
    assert abs(p.aos_s - 743700764.2) < 1.0 and p.max_elevation_deg > 89.5
    cell = sweep.Cell("azel", math.nan, 6.0, 10.0)
    m = sweep.make_mount(cell, 40.0)
    refs = [fastplan.reference_for(q, m, 2.0) for q in passes]
    slow = fastplan.with_limits(m, 1.5, 10.0, 40.0)     # longer keyholes: the batch pads pass k further
    items = [(ref, m.axes) for ref in refs] + [(ref, slow) for ref in refs]
    together = fastplan.evaluate(items, 0.1, baselines=())[k]
    alone = fastplan.evaluate([items[k]], 0.1, baselines=())[0]
    np.testing.assert_array_equal(alone.errors_deg["plan"], together.errors_deg["plan"])
    fast_s = alone.metrics(0.1)["plan"]["seconds_above_tol"]
    plan = plan_pass(p, m, PlanOptions(solver="convex", tolerance_deg=0.1, rate_hz=2.0))
    inside = (plan.t_s >= -1e-9) & (plan.t_s <= p.duration_s + 1e-9)
    planned_s = fastplan.Evaluation(plan.t_s[inside], {"plan": plan.error_deg[inside]}).metrics(0.1)["plan"][
        "seconds_above_tol"]
    assert fast_s > 20.0 and abs(fast_s - planned_s) <= 0.5, (fast_s, planned_s)


def test_servo_run_steps_as_ruckig_online_update_does_for_stepped_targets():
    """Targets stepped now and then (Gpredict's and SatNOGS's case), one controller group per DOF,
    each its own number of rows: the compiled loop gives, bit for bit, what Ruckig's own online
    update (the Python module) gives each DOF alone, and leaves the rows past a group's own alone."""
    from ruckig import InputParameter, OutputParameter, Result, Ruckig, Synchronization

    from planner.axes import AxisLimits
    from planner.timing import servo_run
    cycle, n, steps = 0.5, 3, 240
    rates = [2.0, 3.0, 1.5]
    rng = np.random.default_rng(3)
    tq = np.cumsum(np.where(rng.random((steps, n)) < 0.15, rng.normal(0.0, 4.0, (steps, n)), 0.0), axis=0)
    axes = tuple(AxisLimits(f"dof{i}", -1e4, 1e4, r, 10.0, 40.0) for i, r in enumerate(rates))
    lengths = [steps, steps - 40, steps]
    ran, _ = servo_run(axes, cycle, np.zeros(n), tq, np.zeros((steps, n)), starts=np.arange(n + 1), rows=lengths,
                       states=False)
    online = []
    for rate in rates:
        inp = InputParameter(1)
        inp.synchronization = Synchronization.No
        inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [rate], [10.0], [40.0]
        online.append((Ruckig(1, cycle), inp, OutputParameter(1)))
    moved = 0.0
    for k in range(1, steps):
        for i, (otg, inp, out) in enumerate(online):
            if k >= lengths[i]:
                continue
            inp.target_position, inp.target_velocity, inp.target_acceleration = [float(tq[k, i])], [0.0], [0.0]
            assert otg.update(inp, out) in (Result.Working, Result.Finished)
            out.pass_to_input(inp)
            assert ran[k, i] == out.new_position[0], (k, i)
        moved = max(moved, float(np.max(np.abs(ran[k, [0, 2]]))))
    assert moved > 10.0


def test_distance_from_rest_is_the_time_optimal_ramp():
    from planner.fastplan import distance_from_rest_deg
    t = np.linspace(0.0, 4.0, 40001)
    for v in (1.5, 6.0):                       # below and above a^2 / j = 2.5 deg/s
        d = distance_from_rest_deg(t, v, 10.0, 40.0)
        rate = np.gradient(d, t)
        accel = np.gradient(rate, t)
        assert d[0] == 0.0 and np.all(np.diff(d) >= 0)
        assert rate.max() == pytest.approx(v, rel=1e-6) and accel.max() <= 10.0 * (1 + 1e-3)
        # once at full rate, it cruises
        assert rate[-1] == pytest.approx(v, rel=1e-9)
    assert distance_from_rest_deg(np.array([0.1]), 6.0, 10.0, 40.0)[0] == pytest.approx(40.0 * 0.1 ** 3 / 6)


def test_the_compiled_sweep_and_stepping_rule_are_their_python_references_bit_for_bit():
    """fastplan._sweep (compiled) against _sweep_py on random lag problems, forward and backward,
    from rest or free, boxed or not, with per-item ends and kept bounds; and Gpredict's stepping
    rule (baselines.stepping_targets) against _stepping_index_py on random references."""
    from planner import _compiled, fastplan
    from planner.baselines import _stepping_index_py, stepping_targets
    assert _compiled.loops is not None, "planner._loops is not built: reinstall with pip install -e . (needs g++)"
    rng = np.random.default_rng(11)
    feasible_seen = set()
    for trial in range(40):
        b, n = int(rng.integers(1, 7)), int(rng.integers(2, 120))
        period = rng.choice([360.0, 180.0], b)
        dr = np.cumsum(rng.normal(0.0, 2.0, (b, n)), axis=1) * rng.random((b, 1))
        width = np.abs(rng.normal(1.0, 3.0, (b, n)))
        step = rng.uniform(0.2, 3.0, b)
        box = None
        if trial % 2:
            lo = -np.abs(rng.normal(60.0, 40.0, (b, n)))
            box = (lo, lo + np.abs(rng.normal(80.0, 60.0, (b, n))))
        ends = rng.integers(0, n, b) if trial % 3 == 0 else None
        for rest in (False, True):
            for backward in (False, True):
                args = (step, dr, width, period, rest, backward, True, box, ends if backward else None)
                got, want = fastplan._sweep(*args), fastplan._sweep_py(*args)
                np.testing.assert_array_equal(got[0], want[0])
                np.testing.assert_array_equal(got[1], want[1])
                np.testing.assert_array_equal(got[2], want[2])
                feasible_seen.update(got[0].tolist())
    assert feasible_seen == {True, False}               # both outcomes were exercised
    for trial in range(20):
        n_s, n_ax = int(rng.integers(1, 400)), int(rng.integers(1, 4))
        t = np.arange(n_s) * rng.choice([0.1, 0.5, 1.0])
        q = np.cumsum(rng.normal(0.0, 1.5, (n_s, n_ax)), axis=0)
        for threshold, cycle in ((5.0, 1.0), (4.0, 3.0), (0.1, 1.0)):
            np.testing.assert_array_equal(stepping_targets(q, t, threshold, cycle),
                                          q[_stepping_index_py(q, t, threshold, cycle)])


def test_a_run_shared_with_slower_rotators_is_what_each_gets_on_its_own(monkeypatch):
    """The follower's and the tuned Gpredict's run for the fastest rotator serves each slower one
    that its profiles never reached (the peak the compiled loop reports): on passes of 3 days,
    X/Y and AZ/EL at five rates, the shared results are those of runs of their own (sharing off),
    bit for bit, and some were shared."""
    from planner import fastplan
    passes = sweep.scenario_passes(CFG)[:8]
    items = []
    for k, p in enumerate(passes):
        cell = sweep.Cell("xy" if k % 2 else "azel", 45.0 if k % 2 else math.nan, 6.0, 10.0)
        m = sweep._mount_for(sweep.make_mount(cell, 40.0), cell, p)
        ref = fastplan.reference_for(p, m, 2.0)
        items += [(ref, fastplan.with_limits(m, rate, 10.0, 40.0)) for rate in (6.0, 4.0, 3.0, 2.0, 1.5)]
    ran = []
    real = fastplan._run_jobs
    monkeypatch.setattr(fastplan, "_run_jobs", lambda its, jobs, tol, *peaks: ran.extend(jobs) or real(its, jobs, tol, *peaks))
    names = ("follower", "gpredict-tuned")
    shared = fastplan.evaluate(items, 0.1, plan=False, baselines=names)
    runs_shared = len(ran)
    ran.clear()
    monkeypatch.setattr(fastplan, "SHARE_RTOL", 1e12)
    alone = fastplan.evaluate(items, 0.1, plan=False, baselines=names)
    assert len(ran) == 2 * len(items) and runs_shared < 0.8 * len(ran), (runs_shared, len(ran))
    for a, b in zip(alone, shared):
        for name in names:
            np.testing.assert_array_equal(a.errors_deg[name], b.errors_deg[name])


def _cell(beta, rate, plan, lost=0.0, budget=0.0):
    r = {"key": f"xy-{beta}-{rate}", "mount": "xy", "beta_deg": beta, "rate_deg_s": rate, "accel_deg_s2": 10.0,
         "passes": 10, "evaluated": 10, "fits": 10, "keyhole": 2, "evaluator": "fast",
         "link_budget_lost_per_pass_s": budget}
    for s in sweep.STRATEGIES:
        r.update({f"{s}_frac_within_tol": plan if s == "plan" else 0.3, f"{s}_frac_within_tol_se": 0.0,
                  f"{s}_worst_error_deg": 0.05, f"{s}_seconds_above_tol": 0.0, f"{s}_link_lost_s": 10 * lost,
                  f"{s}_link_lost_per_pass_s": lost + budget})
    return r


def test_the_console_and_the_decision_figure_name_the_same_best_beta(tmp_path, monkeypatch):
    """Issue 27: the console named the beta of the single best cell (90: 1.0 at 2 deg/s), the
    figure the best mean over the rates (95); both now use best_beta's one rule."""
    rows = [_cell(90.0, 2.0, 1.0), _cell(90.0, 4.0, 0.6), _cell(95.0, 2.0, 0.9), _cell(95.0, 4.0, 0.9)]
    assert sweep.best_beta(rows, "xy") == 95.0
    text = sweep.summary(rows)
    assert "best beta 95 deg" in text and "at beta 90" not in text
    drawn = []
    real = sweep._decision_rows
    monkeypatch.setattr(sweep, "_decision_rows", lambda rr, m, b: drawn.append(b) or real(rr, m, b))
    sweep.decision_figure(rows, tmp_path / "d.png")
    assert drawn[-1] == 95.0


def test_the_decision_figure_shows_the_pointings_link_loss_and_readable_heat_map_numbers(tmp_path, monkeypatch):
    from matplotlib.figure import Figure
    rows = [_cell(b, r, 0.8, lost=3.0, budget=450.0) for b in (0.0, 45.0, 90.0) for r in (2.0, 4.0)]
    assert sweep.pointing_link_lost(rows[0], "plan") == 3.0           # 453 s below the bit rate, 450 of the budget
    seen = {}
    real_savefig = Figure.savefig

    def savefig(fig, path, *a, **k):
        seen[Path(path).name] = fig
        return real_savefig(fig, path, *a, **k)
    monkeypatch.setattr(Figure, "savefig", savefig)
    sweep.heatmaps(rows, tmp_path, 0.1, rate_hz=2.0)
    heat, decision = seen["sweep_xy_beta_rate.png"], seen["sweep_decision.png"]
    numbers = [t for ax in heat.axes for t in ax.texts]
    assert numbers and min(t.get_fontsize() for t in numbers) >= 8.0       # 9 px digits at 120 dpi, not 4-6
    link_axes = [ax for ax in decision.axes if "pointing" in ax.get_title()]
    ys = [y for ax in link_axes for line in ax.get_lines() for y in line.get_ydata()]
    assert ys and max(ys) == 3.0                                             # the pointing's part, not 453 s
    notes = " ".join(t.get_text() for t in decision.texts)
    assert "450.0 s per pass" in notes and "2 Hz" in notes and "0.5 s" in notes   # the budget's and the follower's
    assert "2 Hz" in " ".join(t.get_text() for t in heat.texts)


def test_the_link_budgets_own_loss_is_below_every_strategys():
    cfg = SweepConfig(days=1.0, betas_deg=(90.0,), rates_deg_s=(4.0,), mounts=("xy",), sample_passes_per_cell=3)
    (u,) = sweep.units(cfg, sweep.cells(cfg))
    rows = [r for r in sweep.evaluate_unit(u, cfg) if r["fits"]]
    assert rows
    for r in rows:      # the beam on the satellite loses no more than any pointing does
        assert 0.0 <= r["link_budget_lost_s"] <= min(r[f"{s}_link_lost_s"] for s in sweep.STRATEGIES) + 1e-9
    cell = sweep.cell_row(u.cells[0], rows, cfg)
    assert cell["link_budget_lost_per_pass_s"] == pytest.approx(np.mean([r["link_budget_lost_s"] for r in rows]))
