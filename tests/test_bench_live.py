"""bench/bench_live.py's fault runs (issue 26) are a benchmark, not a test; this checks their
machinery: the independent poller reads Hamlib's dummy over its own connection, through the
blackholing forwarder and across a cut, and the report scores samples against the satellite and
against what track-pass said. Nothing here depends on how long anything takes: each wait is for an
event, with a deadline only so that a broken peer fails the test instead of hanging it."""

import math
import socket
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from benches import load_bench

from hamlib_peers import Rotctld

ROOT = Path(__file__).resolve().parents[1]
bench = load_bench("bench_live")       # (in sys.modules: its dataclasses look their module up)


def _wait_for(what, predicate, deadline_s=30.0):
    end = time.monotonic() + deadline_s
    while not predicate():
        if time.monotonic() > end:
            pytest.fail(f"{what}: not seen within {deadline_s:.0f} s")
        time.sleep(0.05)


@pytest.mark.hamlib
@pytest.mark.realtime
def test_the_fault_bench_poller_reads_the_dummy_through_a_cut_and_its_report_scores_claim_against_truth():
    warnings.simplefilter("ignore")
    rot = Rotctld(1)
    link = bench.BlackholeLink(rot.port)
    poller = None
    try:
        with socket.create_connection(("127.0.0.1", rot.port), timeout=2.0) as s:
            s.sendall(b"P 3 2\n")
            assert s.recv(64).strip() == b"RPRT 0"
        poller = bench.DishPoller(link.port).start()
        _wait_for("the dummy read back at (3, 2)",
                  lambda: any(abs(az - 3.0) < 1e-6 and abs(el - 2.0) < 1e-6 for _, az, el in poller.samples[-3:]))
        link.cut(math.inf)                        # the link up, nothing through: the reads fail
        _wait_for("a failed read during the cut", lambda: poller.failed >= 1)
        n = len(poller.samples)
        link.cut(0.0)                             # back: the poller reconnects and reads on
        _wait_for("a read after the cut", lambda: len(poller.samples) > n)
        assert poller.samples[-1][1:] == (3.0, 2.0)
    finally:
        if poller is not None:
            poller.stop()
        link.close()
        rot.stop()

    # the report, on the plan the bench flies (the ISS keyhole above 60 deg), with samples along it
    from hardware.recovery import table_from_plan
    from planner import cli as plan_cli
    from planner.job import run_plan
    job = run_plan(plan_cli.plan_request(plan_cli._parser().parse_args(list(bench.PLAN_FLAGS))))
    p, table = job.pass_, table_from_plan(job.plan)
    fault_t = p.tca_s - bench.FAULT_BEFORE_TCA_S - p.aos_s
    budget = ("track-pass: error budget: planned max 4.857 deg + quantisation 0.010 deg (stated) + margin 0.500 deg "
              "= tolerance 5.367 deg at worst\nrecovery at t=13.9 s: re-plan ..., back on the plan's own error at "
              "t=18.4 s (4.3 s)\n")

    def line(worst, reason="pass tracked"):
        return budget + f"track-pass: {reason}; measured worst error {worst:.3f} deg (AOS..LOS, against the satellite)"

    flown = bench.score_case("plan", table.t_s, table.q_deg, p, table, fault_t, 0, line(4.857),
                             bench.stated_tolerance_extra_deg(budget), 4.0)
    assert bench.stated_tolerance_extra_deg(budget) == pytest.approx(0.51)
    planned = float(np.max(job.plan.error_deg[job.plan.in_pass]))
    assert flown.planned_deg == pytest.approx(planned, abs=1e-3)
    assert flown.true_deg == pytest.approx(planned, abs=0.05) and flown.claimed_deg == 4.857
    assert flown.agree and flown.back_s == 0.0 and flown.true_above_s == 0.0
    assert flown.coverage == pytest.approx(1.0, abs=0.02)
    assert flown.landing_s == pytest.approx(18.4 - fault_t)

    q = table.q_deg.copy()                    # the dish at (0, 0) for 3 s from the fault, then on the plan again
    away = (table.t_s >= fault_t) & (table.t_s < fault_t + 3.0)
    q[away] = 0.0
    lied = bench.score_case("restart", table.t_s, q, p, table, fault_t, 0, line(0.145), 0.51, 4.0)
    assert lied.true_deg > 45.0 and not lied.worst_agrees and not lied.exit_agrees and not lied.agree
    assert 3.0 - 0.1 <= lied.back_s <= 3.0 + 0.1 and lied.true_above_s == pytest.approx(3.0, abs=0.15)
    told = bench.score_case("restart", table.t_s, q, p, table, fault_t, 6, line(lied.true_deg, "not tracked"),
                            0.51, 4.0)
    assert told.agree
    assert "restart" in bench.fault_table([flown, lied, told]).splitlines()[3]
    gone = table.t_s < fault_t                # rotctld down from the fault to LOS: the poller reads nothing
    lost = bench.score_case("outage", table.t_s[gone], table.q_deg[gone], p, table, fault_t, 4,
                            line(4.0, "connection lost"), 0.51, 4.0)
    assert lost.coverage < 0.95 and lost.exit_agrees
