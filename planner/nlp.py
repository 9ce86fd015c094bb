"""Exact path: the reshaping model on the nonlinear forward kinematics with CasADi Opti + IPOPT
(the only module that imports casadi), warm-started from the convex result.

Objectives as in ``planner.reshape``: 'max' (a bound s on every squared chord), 'loss', and 'time'
(every squared chord under the cap, and an excess e_k >= 0 with (tol + e_k)^2 >= chord_k^2, the
smooth form of e_k >= chord_k - tol; minimise the summed excess), and 'count' (every squared chord
under the cap; minimise the smooth count h * sum 1/2 (1 + tanh((chord_k^2 - tol^2) / (2 tol width))),
a step of width ``step_width_deg`` at the tolerance). Status: 'optimal', or
'max-iterations' (IPOPT's iteration limit), or 'failed: <IPOPT return status>'.

Same variables, dynamics and bounds as ``planner.convex``; the cones hold the exact chord,
``|b(q_k) - los_k|^2 <= s``, and the objective is ``s`` (in deg^2, the same
minimiser as the largest error) plus the same tie-breakers. A solver failure is reported in the status, and the caller keeps the better of
the warm start and whatever IPOPT returned only if it is feasible.
"""

from __future__ import annotations

import math
import time
from typing import Sequence

import casadi as ca
import numpy as np

from .mounts import Mount
from .reshape import JERK_WEIGHT, TIE_BREAK, WindowProblem, WindowSolution, rate_control_point

_D = 180.0 / math.pi


class CasadiReshaper:
    name = "casadi"

    def __init__(self, max_iterations: int = 400, tol: float = 1e-8, expand: bool = False):
        self.max_iterations = max_iterations
        self.tol = tol
        # expand the graph to SX before IPOPT: faster evaluations, a costlier set-up. A plan's
        # windows (17-233 knots, 20-40 iterations) are faster without it: set-up 49 -> 27 ms on
        # a 57-knot window, the 15 bench plans' CasADi median 1.16 -> 1.06 s side by side, the
        # same plans (one 1e-14 deg apart). The long yardsticks (planner.besttime, the bench's
        # reference optimum: 10 Hz knots, hundreds of iterations) keep it.
        self.expand = expand

    def solve(self, p: WindowProblem, warm: WindowSolution) -> WindowSolution:
        t0 = time.perf_counter()
        n_knots, mv = p.t_s.size, p.moving
        n, K, h = len(mv), p.t_s.size - 1, p.h_s
        lim = p.limits()
        opti = ca.Opti()
        q = opti.variable(n_knots, n)
        v = opti.variable(n_knots, n)
        a = opti.variable(n_knots, n)
        j = opti.variable(K, n)
        s = opti.variable()
        opti.subject_to(s >= 0)
        opti.subject_to(q[1:, :] == q[:-1, :] + h * v[:-1, :] + (h * h / 2) * a[:-1, :] + (h ** 3 / 6) * j)
        opti.subject_to(v[1:, :] == v[:-1, :] + h * a[:-1, :] + (h * h / 2) * j)
        opti.subject_to(a[1:, :] == a[:-1, :] + h * j)
        vmid = rate_control_point(v[:-1, :], a[:-1, :], h)
        qmid = q[:-1, :] + (h / 2) * v[:-1, :] + (h * h / 8) * a[:-1, :] + (h ** 3 / 48) * j
        k0 = 1 if "j0" in lim else 0       # exact start: the first interval's rate through its jerk bounds
        for i in range(n):
            opti.subject_to(opti.bounded(lim["qmin"][i], q[:, i], lim["qmax"][i]))
            opti.subject_to(opti.bounded(lim["qmin"][i], qmid[:, i], lim["qmax"][i]))
            k1 = K if "jK" in lim else K + 1        # the joined end likewise (fixed: its own rate there)
            if "vmid" in lim:       # a scan reserved (WindowProblem.reserve): limits per knot and interval
                vb, mb = lim["vmax"][k0:k1, i], lim["vmid"][k0:k1 - 1, i]
                ab, jb = lim["amax"][k0:k1, i], lim["jmax"][k0:k1 - 1, i]
            else:
                vb, mb, ab, jb = (lim[key][i] for key in ("vmax", "vmax", "amax", "jmax"))
            opti.subject_to(opti.bounded(-vb, v[k0:k1, i], vb))
            opti.subject_to(opti.bounded(-mb, vmid[k0:k1 - 1, i], mb))
            opti.subject_to(opti.bounded(-ab, a[k0:k1, i], ab))
            opti.subject_to(opti.bounded(-jb, j[k0:k1 - 1, i], jb))
            if k0:
                opti.subject_to(opti.bounded(float(lim["j0"][0, i]), j[0, i], float(lim["j0"][1, i])))
            if k1 == K:
                opti.subject_to(opti.bounded(float(lim["jK"][0, i]), j[K - 1, i], float(lim["jK"][1, i])))
        if not p.free_start_q:
            opti.subject_to(q[0, :] == p.start[0, mv][None, :])
        opti.subject_to(v[0, :] == p.start[1, mv][None, :])
        opti.subject_to(a[0, :] == p.start[2, mv][None, :])
        if p.end is not None and p.end_kind == "fixed":
            opti.subject_to(q[K, :] == p.end[0, mv][None, :])
        if p.end is not None and p.end_kind in ("fixed", "rest"):
            opti.subject_to(v[K, :] == np.nan_to_num(p.end[1, mv])[None, :])
            opti.subject_to(a[K, :] == np.nan_to_num(p.end[2, mv])[None, :])
        scored = np.flatnonzero(p.scored_mask)
        d2 = _chord2(p.mount, mv, np.nan_to_num(p.start[0]), scored.size)(q[scored.tolist(), :].T,
                                                                        ca.DM(p.los_enu[scored].T))
        cap2 = (2.0 * math.sin(math.radians(min(p.error_cap_deg, 180.0)) / 2.0)) ** 2
        tol = 2.0 * math.sin(math.radians(p.tolerance_deg) / 2.0)
        excess: ca.MX | None = None
        steps: ca.MX | None = None
        if p.objective == "max":
            opti.subject_to(d2 <= s)
        elif p.objective == "count":
            # a smooth count of the samples above the tolerance (tanh step of width step_width_deg)
            width = math.radians(p.step_width_deg)
            opti.subject_to(_D ** 2 * d2 <= _D ** 2 * cap2)    # in deg^2: IPOPT's tolerance is absolute
            steps = 0.5 * (1 + ca.tanh((d2 - tol ** 2) / (2 * tol * width)))
        elif p.objective == "time":
            # excess >= chord - tol, written smooth: (tol + excess)^2 >= chord^2, excess >= 0
            excess = opti.variable(scored.size)
            opti.subject_to(d2 <= cap2)
            opti.subject_to((tol + excess.T) ** 2 >= d2)
        if excess is not None:
            opti.subject_to(excess >= 0)
        mean_sq = ca.sum2(d2) * (_D ** 2) / n_knots
        smooth = JERK_WEIGHT * ca.sumsqr(j) / max(K, 1)
        if p.objective == "max":
            # the largest squared chord (deg^2): the same minimiser as the largest error, and smooth
            obj = _D ** 2 * s + TIE_BREAK * mean_sq + smooth
        elif p.objective == "time":
            assert excess is not None          # (made above for this objective)
            wx = ca.DM(np.asarray(p.knot_excess_weights, float)[scored])
            obj = _D * ca.dot(wx, excess) / n_knots + TIE_BREAK * mean_sq + smooth + 0.0 * s
        elif p.objective == "count":
            assert steps is not None
            obj = h * ca.sum2(steps) + TIE_BREAK * mean_sq + smooth + 0.0 * s
        else:
            obj = mean_sq + smooth
        opti.minimize(obj)
        opti.set_initial(q, warm.q)
        opti.set_initial(v, warm.v)
        opti.set_initial(a, warm.a)
        opti.set_initial(j, warm.j)
        warm_d2 = np.sum((p.mount.forward(p.full_q(warm.q)) - p.los_enu) ** 2, axis=1)[p.scored_mask]
        opti.set_initial(s, float(np.max(warm_d2)))
        if excess is not None:
            opti.set_initial(excess, np.maximum(np.sqrt(warm_d2) - tol, 0.0))
        opti.solver("ipopt", {"print_time": False, "expand": self.expand},
                    {"print_level": 0, "max_iter": self.max_iterations, "tol": self.tol, "sb": "yes"})
        try:
            sol = opti.solve()
            status = "optimal"
            getter = sol.value
        except RuntimeError:
            ret = opti.return_status()
            status = "max-iterations" if ret == "Maximum_Iterations_Exceeded" else f"failed: {ret}"
            getter = opti.debug.value
        qv = np.atleast_2d(np.array(getter(q))).reshape(n_knots, n)
        vv = np.array(getter(v)).reshape(n_knots, n)
        av = np.array(getter(a)).reshape(n_knots, n)
        jv = np.array(getter(j)).reshape(K, n)
        stats = opti.stats()
        iters = int(stats.get("iter_count", 0))
        err = float(np.max(p.scored_errors_deg(qv)))
        return WindowSolution(qv, vv, av, jv, err, status, self.name, iters, time.perf_counter() - t0)


def _chord2(mount: Mount, moving: Sequence[int], fixed_deg: np.ndarray, n_cols: int) -> ca.Function:
    """The squared chord |b(q) - los|^2 of one knot as a CasADi function of the moving joints
    (degrees) and the line of sight, mapped over ``n_cols`` knots (columns): one expression graph
    for the kinematics instead of one per knot."""
    qm = ca.SX.sym("q", len(moving))
    los = ca.SX.sym("los", 3)
    qk: list[float | ca.SX] = [math.radians(float(x)) for x in fixed_deg]
    for col, i in enumerate(moving):
        qk[i] = qm[col] * (math.pi / 180.0)
    b = mount.forward_scalar(qk, ca.sin, ca.cos)
    d2 = sum((b[r] - los[r]) ** 2 for r in range(3))
    return ca.Function("chord2", [qm, los], [d2]).map(n_cols)
