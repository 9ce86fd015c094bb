"""The study scripts run from the library alone and write their figures."""

import numpy as np

from studies import fersat_figures, paper_2012_passes


def test_fersat_figures_write_pngs_and_agree_with_the_spec(tmp_path, capsys):
    assert fersat_figures.main(["--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for name in ("fig3b_sky_rate", "fig5_rate_vs_cpa", "fig6_pass", "fig7_pass"):
        assert (tmp_path / f"fersat_{name}.png").stat().st_size > 10_000
    assert "claim 'under 3 deg/s above 200 km': holds" in out
    # Fig 5's ordering: near the zenith AZ/EL needs more than X/Y at beta = 0, far away less
    cpa = np.array([20.0, 2300.0])
    curves = fersat_figures.fig5(cpa)
    assert curves["AZ/EL"][0] > 10 * curves["X/Y beta=0"][0]
    assert curves["AZ/EL"][1] < 0.1 * curves["X/Y beta=0"][1]


def test_paper_study_prints_table_2_side_by_side(tmp_path, capsys):
    assert paper_2012_passes.main(["--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "2012-04-02T09:09:20" in out and (tmp_path / "paper_2012_fig3_elevation.png").exists()


def test_coverage_diagrams_show_the_zenith_cone_and_the_x_axis_cone(tmp_path, capsys):
    from studies import coverage_diagrams
    assert coverage_diagrams.main(["--out", str(tmp_path), "--coarse"]) == 0
    assert (tmp_path / "coverage_diagrams.png").stat().st_size > 20_000
    headings, cpa, maps = coverage_diagrams.compute(500.0, coarse=True)
    # AZ/EL: only the passes nearest the zenith fail, whatever the heading
    azel = maps[("azel", 4.0)]
    assert (~azel[:, 0]).all() and azel[:, -1].all()
    # a faster rotator never covers less
    for kind in ("azel", "xy"):
        assert (maps[(kind, 4.0)] >= maps[(kind, 3.0)]).all()
