"""Sweeps: local pool, resume without redoing cells, the same rows on a Dask LocalCluster, the
config file, heat maps."""

import csv
import math

import pytest

from studies import sweep
from studies.sweep import SweepConfig, heatmaps, load_config, run_sweep, summary

CFG = SweepConfig(days=1.0, betas_deg=(0.0, 90.0), rates_deg_s=(3.0, 6.0), mounts=("azel", "xy"),
                  max_plans_per_cell=3)


def _same(a, b):
    assert [r["key"] for r in a] == [r["key"] for r in b]
    for ra, rb in zip(a, b):
        for k in ra:
            if isinstance(ra[k], str):
                assert ra[k] == rb[k], k
            elif math.isnan(ra[k]):
                assert math.isnan(rb[k]), k
            else:
                assert ra[k] == pytest.approx(rb[k], rel=1e-12, abs=1e-15), k


@pytest.fixture(scope="module")
def local_rows(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "sweep.csv"
    return out, run_sweep(CFG, out, workers=2, resume=False)


def test_local_pool_fills_every_cell(local_rows):
    out, rows = local_rows
    assert len(rows) == len(sweep.cells(CFG)) == 6
    for r in rows:
        assert r["passes"] >= 4 and 0 <= r["keyhole"] <= r["passes"] and r["planned"] >= 2
        assert r["planned"] <= r["followed"] <= r["passes"] - r["unfit"]
        for s in sweep.STRATEGIES[:3]:
            assert 0.0 <= r[f"{s}_frac_within_tol"] <= 1.0
        assert math.isnan(r["satnogs-flip_frac_within_tol"])       # not a flip-capable mount
        for s in sweep.STRATEGIES[:3]:
            se = r[f"{s}_frac_within_tol_se"]
            assert 0.0 <= se <= 0.5
        # the follower is run on every planned pass (and more): the plan, never worse on a pass,
        # cannot have the larger worst error
        assert r["plan_worst_error_deg"] <= r["follower_worst_error_deg"] + 1e-9
        assert r["gpredict_frac_within_tol"] == 0.0          # 5 deg steps never hold 0.1 deg
        exact = r["planned"] == r["passes"] - r["unfit"]       # every pass planned: no sampling error
        assert (r["plan_frac_within_tol_se"] == 0.0) == exact, r
        assert (r["follower_frac_within_tol_se"] == 0.0) == (r["followed"] == r["passes"] - r["unfit"]), r
    with open(out) as f:
        assert len(list(csv.DictReader(f))) == 6


def test_resume_redoes_nothing_and_finishes_an_interrupted_sweep(local_rows, tmp_path, monkeypatch):
    out, rows = local_rows
    calls = []
    real = sweep.evaluate_group
    monkeypatch.setattr(sweep, "evaluate_group", lambda g, cfg: calls.extend(c.key for c in g) or real(g, cfg))
    again = run_sweep(CFG, out, workers=1)
    assert calls == [] and len(again) == 6
    _same(rows, again)
    # an interrupted sweep: the first two rows only
    part = tmp_path / "part.csv"
    lines = out.read_text().splitlines()
    part.write_text("\n".join(lines[:3]) + "\n")
    done = run_sweep(CFG, part, workers=1)
    assert len(calls) == 4 and len(done) == 6
    _same(sorted(rows, key=lambda r: r["key"]), sorted(done, key=lambda r: r["key"]))


def test_dask_local_cluster_gives_the_local_rows(local_rows, tmp_path):
    from distributed import LocalCluster
    _, rows = local_rows
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        dask_rows = run_sweep(CFG, tmp_path / "dask.csv", scheduler=cluster.scheduler_address)
    _same(rows, dask_rows)


def test_flip_capable_azel_carries_the_satnogs_rule():
    cfg = SweepConfig(days=1.0, rates_deg_s=(4.0,), mounts=("azel-flip",), max_plans_per_cell=2)
    (row,) = [sweep.evaluate_cell(c, cfg) for c in sweep.cells(cfg)]
    assert row["planned"] >= 2
    assert 0.0 <= row["satnogs-flip_frac_within_tol"] <= 1.0
    assert row["satnogs-flip_frac_within_tol"] <= row["plan_frac_within_tol"] + 1e-12


def test_config_file_heatmaps_and_summary(local_rows, tmp_path):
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
    assert {f.name for f in figs} == {"sweep_xy_beta_rate.png", "sweep_rate.png"}
    assert "xy" in summary(rows) and "azel" in summary(rows)


def test_resume_refuses_a_csv_of_another_configuration(local_rows, tmp_path, capsys):
    from dataclasses import replace
    from studies.sweep_cli import main
    out, rows = local_rows
    copy = tmp_path / "sweep.csv"
    copy.write_text(out.read_text())
    (tmp_path / "sweep.config.json").write_text(out.with_suffix(".config.json").read_text())
    before = copy.read_text()
    with pytest.raises(ValueError, match=r"days: 1\.0 there, 2\.0 now"):
        run_sweep(replace(CFG, days=2.0), copy, workers=1)
    assert copy.read_text() == before                      # nothing lost, nothing appended
    side = tmp_path / "sweep.config.json"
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
