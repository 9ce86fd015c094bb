"""Convex path: sequential convex programming with cvxpy + Clarabel (the only cvxpy module).

Each iteration linearises the beam direction about the current knots, b(q) ~ b(q0) + J (q - q0),
and solves a second-order cone programme: the reshaping model of ``planner.reshape`` (linear
dynamics, box limits, boundary states) with the chords ``|b - los|`` in cones and a trust region
``|q - q0| <= delta`` (softened by a heavily penalised slack, so every iterate is feasible even
from an infeasible first guess). A step is kept when the true (nonlinear) objective improves;
the trust region grows on good steps and shrinks on bad ones. The problem is compiled once per
shape (knots, axes, end condition, objective) with cvxpy Parameters and re-solved.
"""

from __future__ import annotations

import math
import time
import warnings

import cvxpy as cp
import numpy as np

from .reshape import JERK_WEIGHT, TIE_BREAK, WindowProblem, WindowSolution

_D = 180.0 / math.pi
SLACK_WEIGHT = 10.0   # per degree of trust-region slack, averaged over the knots


class _Compiled:
    def __init__(self, n_knots: int, n: int, h: float, free_end: bool, objective: str):
        K = n_knots - 1
        self.q = q = cp.Variable((n_knots, n))
        self.v = v = cp.Variable((n_knots, n))
        self.a = a = cp.Variable((n_knots, n))
        self.j = j = cp.Variable((K, n))
        self.t = t = cp.Variable()
        s = cp.Variable((n_knots, n), nonneg=True)
        self.c = cp.Parameter((n_knots, 3))
        self.J = [cp.Parameter((n_knots, 3)) for _ in range(n)]
        self.qbar = cp.Parameter((n_knots, n))
        self.delta = cp.Parameter(nonneg=True)
        self.start = cp.Parameter((3, n))
        self.end = cp.Parameter((3, n))
        self.lim = {k: cp.Parameter((n_knots, n)) for k in ("qmin", "qmax", "vmax", "amax")}
        self.jmax = cp.Parameter((K, n), nonneg=True)
        e = self.c
        for i in range(n):
            e = e + cp.multiply(self.J[i], cp.hstack([q[:, i:i + 1]] * 3))
        cons = [
            q[1:] == q[:-1] + h * v[:-1] + (h * h / 2) * a[:-1] + (h ** 3 / 6) * j,
            v[1:] == v[:-1] + h * a[:-1] + (h * h / 2) * j,
            a[1:] == a[:-1] + h * j,
            q >= self.lim["qmin"], q <= self.lim["qmax"],
            cp.abs(v) <= self.lim["vmax"], cp.abs(a) <= self.lim["amax"], cp.abs(j) <= self.jmax,
            cp.abs(v[:-1] + (h / 2) * a[:-1] + (h * h / 8) * j) <= self.lim["vmax"][:-1],
            q[:-1] + (h / 2) * v[:-1] + (h * h / 8) * a[:-1] + (h ** 3 / 48) * j >= self.lim["qmin"][:-1],
            q[:-1] + (h / 2) * v[:-1] + (h * h / 8) * a[:-1] + (h ** 3 / 48) * j <= self.lim["qmax"][:-1],
            q[0] == self.start[0], v[0] == self.start[1], a[0] == self.start[2],
            cp.abs(q - self.qbar) <= self.delta + s,
        ]
        if not free_end:
            cons += [q[K] == self.end[0], v[K] == self.end[1], a[K] == self.end[2]]
        tie = cp.sum_squares(e) / n_knots
        smooth = JERK_WEIGHT * cp.sum_squares(j) / max(K, 1)
        if objective == "max":
            cons.append(cp.norm(e, 2, axis=1) <= t)
            obj = t + TIE_BREAK * tie + smooth
        else:
            obj = tie + smooth + 0.0 * t
            cons.append(t >= 0)
        obj = obj + SLACK_WEIGHT * cp.sum(s) / n_knots
        self.problem = cp.Problem(cp.Minimize(obj), cons)
        self.e = e


class ConvexReshaper:
    """SCP solver for WindowProblems; compiled problems are cached by shape."""

    name = "convex"

    def __init__(self, max_iterations: int = 40, delta0_deg: float = 20.0, tol: float = 1e-4):
        self.max_iterations = max_iterations
        self.delta0_deg = delta0_deg
        self.tol = tol
        self._cache: dict[tuple, _Compiled] = {}

    def _compiled(self, p: WindowProblem) -> _Compiled:
        key = (p.t_s.size, len(p.moving), round(p.h_s, 9), p.end is None, p.objective)
        if key not in self._cache:
            self._cache[key] = _Compiled(p.t_s.size, len(p.moving), p.h_s, p.end is None, p.objective)
        return self._cache[key]

    def _linearise(self, c: _Compiled, p: WindowProblem, qbar: np.ndarray):
        full = p.full_q(qbar)
        b = p.mount.forward(full)
        jac = p.mount.jacobian(full)[:, :, p.moving] * (math.pi / 180.0)   # per degree
        c.qbar.value = qbar
        c.c.value = _D * (b - p.los_enu - np.einsum("nij,nj->ni", jac, qbar))
        for i in range(len(p.moving)):
            c.J[i].value = _D * jac[:, :, i]

    def solve(self, p: WindowProblem, q_init: np.ndarray) -> WindowSolution:
        t0 = time.perf_counter()
        c = self._compiled(p)
        n_knots, mv = p.t_s.size, p.moving
        lim = p.limits()
        for k in ("qmin", "qmax", "vmax", "amax"):
            c.lim[k].value = np.broadcast_to(lim[k], (n_knots, len(mv))).copy()
        c.jmax.value = np.broadcast_to(lim["jmax"], (n_knots - 1, len(mv))).copy()
        c.start.value = p.start[:, mv]
        c.end.value = p.end[:, mv] if p.end is not None else np.zeros((3, len(mv)))
        qbar = np.array(q_init, float)
        delta = self.delta0_deg
        best = None
        best_val = math.inf
        status = "max-iterations"
        it = 0
        failures = 0
        for it in range(1, self.max_iterations + 1):
            self._linearise(c, p, qbar)
            c.delta.value = delta
            try:
                with warnings.catch_warnings():   # "inaccurate" is judged below on the true objective
                    warnings.simplefilter("ignore", UserWarning)
                    c.problem.solve(solver=cp.CLARABEL, warm_start=False)   # reproducible whatever ran before
                ok = c.problem.status in ("optimal", "optimal_inaccurate") and c.q.value is not None
                why = c.problem.status
            except cp.error.SolverError as exc:
                ok, why = False, str(exc).split(".")[0]
            if not ok:
                failures += 1
                if failures > 3:
                    status = f"failed: {why} ({failures} times)" if best is None else f"stopped: {why}"
                    break
                delta *= 0.3            # a smaller step linearises better; try again
                continue
            q_new = c.q.value
            val = p.objective_value(q_new)
            if best is None or val < best_val - 1e-12:
                improvement = (best_val - val) / max(best_val, 1e-9) if best is not None else math.inf
                best = (q_new.copy(), c.v.value.copy(), c.a.value.copy(), c.j.value.copy())
                best_val = val
                qbar = q_new
                delta = min(delta * 1.5, 90.0)
                if improvement < self.tol and it > 2:
                    status = "converged"
                    break
            else:
                delta *= 0.4
                if delta < 1e-3:
                    status = "converged"
                    break
        if best is None:
            return WindowSolution(np.empty(0), np.empty(0), np.empty(0), np.empty(0), math.inf, status,
                                  self.name, it, time.perf_counter() - t0)
        q, v, a, j = best
        return WindowSolution(q, v, a, j, float(np.max(p.errors_deg(q))), status, self.name, it,
                              time.perf_counter() - t0)
