"""Convex path: sequential convex programming with Clarabel.

Each iteration linearises the beam direction about the current knots, b(q) ~ b(q0) + J (q - q0),
and solves a second-order cone programme: the reshaping model of ``planner.reshape`` (linear
dynamics, box limits, boundary states) with the chords ``|b - los|`` in cones and a trust region
``|q - q0| <= delta`` (softened by a heavily penalised slack, so every iterate is feasible even
from an infeasible first guess). A step is kept when the true (nonlinear) objective improves;
the trust region grows on good steps and shrinks on bad ones. The conic programme is built for
Clarabel directly, its pattern once per shape (knots, axes, end condition, objective), its
linearisation and right-hand side per iteration: a modelling layer (cvxpy, which the tests use as
the oracle of this build: tests/test_plan.py) cost as much per iteration as the solve itself.
"""

from __future__ import annotations

import math
import time
from types import ModuleType
from typing import Any, Iterable

import numpy as np
from numpy.typing import ArrayLike

from .mounts import pointing_error_deg
from .reshape import JERK_WEIGHT, TIE_BREAK, WindowProblem, WindowSolution, rate_control_point

_D = 180.0 / math.pi
SLACK_WEIGHT = 10.0   # per degree of trust-region slack, averaged over the knots

# a subproblem's (q, v, a, j): knots x moving axes (j: intervals x moving axes)
_Motion = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _solver_modules() -> tuple[ModuleType, ModuleType]:
    """Clarabel and scipy.sparse, imported on first use, not at import time (``import planner``
    loads no solver; ``planner.load_solvers`` loads them ahead)."""
    import clarabel
    import scipy.sparse as sp
    return clarabel, sp


class _Direct:
    """One window shape's conic programme, built for Clarabel directly (no modelling layer): the
    constraint matrix's pattern and constant entries are built once per shape; each SCP iteration
    fills in the linearisation (the chords' Jacobian rows, the tie-breaker's quadratic form) and
    the right-hand side, and calls Clarabel. The same programme as the cvxpy model in the tests:

        min  t (or the weighted excess, or the mean square) + TIE_BREAK |e|^2 / N
             + JERK_WEIGHT |j|^2 / K + SLACK_WEIGHT sum(s) / N
        s.t. the triple-integrator dynamics, start/end states, box limits at knots, the rate's hull and the
             position at midpoints,
             |q - qbar| <= delta + s, s >= 0, and the cones |e_k| <= t (or <= cap, <= tol + x_k),
        e_k = c_k + J_k q_k (the linearised chord of knot k, in degrees).
    """

    def __init__(self, n_knots: int, n: int, h_s: float | tuple[float, ...], free_start_q: bool, end_kind: str,
                 objective: str, fast: bool = False) -> None:
        clarabel, sp = _solver_modules()
        N, K = n_knots, n_knots - 1
        # h_s: the knot spacing, or each interval's (a graded window, WindowProblem.graded): the
        # dynamics and midpoint rows then carry their own interval's spacing, per row
        h = h_s if isinstance(h_s, float) else np.repeat(np.asarray(h_s, float), n)
        self.N, self.K, self.n = N, K, n
        self.h0 = h_s if isinstance(h_s, float) else float(h_s[0])      # the first interval's
        self.graded = not isinstance(h_s, float)
        self.free_start_q, self.end_kind, self.objective = free_start_q, end_kind, objective
        Q, V, A, Jv = 0, N * n, 2 * N * n, 3 * N * n
        T = Jv + K * n
        S = T + 1
        X = S + N * n
        Z = X + (N if objective == "time" else 0)       # z = e, the linearised chords (N x 3)
        self.nx = Z + 3 * N
        self.off = dict(q=Q, v=V, a=A, j=Jv, t=T, s=S, x=X, z=Z)
        kn = np.arange(K)[:, None] * n + np.arange(n)[None, :]          # (K, n) flat index of [k, i]
        Nn = np.arange(N * n)
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        vals: list[np.ndarray] = []
        self._row = 0

        def block(entries: Iterable[tuple[ArrayLike, ArrayLike]], m: int) -> np.ndarray:
            """entries: (col index array (m,), value) pairs summed into m new rows."""
            r = self._row + np.arange(m)
            for col, val in entries:
                rows.append(r)
                cols.append(np.asarray(col).ravel())
                vals.append(np.broadcast_to(np.asarray(val, float), (m,)).copy())
            self._row += m
            return r

        # zero cone: dynamics, start and end states
        Kn = K * n
        block([(Q + kn + n, 1.0), (Q + kn, -1.0), (V + kn, -h), (A + kn, -h * h / 2), (Jv + kn, -h ** 3 / 6)], Kn)
        block([(V + kn + n, 1.0), (V + kn, -1.0), (A + kn, -h), (Jv + kn, -h * h / 2)], Kn)
        block([(A + kn + n, 1.0), (A + kn, -1.0), (Jv + kn, -h)], Kn)
        i0, iK = np.arange(n), K * n + np.arange(n)
        block([(V + i0, 1.0)], n)
        block([(A + i0, 1.0)], n)
        if not free_start_q:
            block([(Q + i0, 1.0)], n)
        if end_kind == "fixed":
            block([(Q + iK, 1.0)], n)
        if end_kind in ("fixed", "rest"):
            block([(V + iK, 1.0)], n)
            block([(A + iK, 1.0)], n)
        # z - J q = cst: the chords as variables (a well-scaled quadratic tie-breaker on z)
        zrow = block([(Z + np.arange(3 * N), 1.0)], 3 * N)
        r = zrow.reshape(N, 3)[:, :, None] + np.zeros((1, 1, n), int)
        c = Q + np.arange(N)[:, None, None] * n + np.arange(n)[None, None, :] + np.zeros((1, 3, 1), int)
        self._jr, self._jc = r.ravel(), c.ravel()
        self.n_zero = self._row
        # nonnegative cone (A x <= b)
        for base, m in ((Q, N * n), (V, N * n), (A, N * n), (Jv, Kn)):
            block([(base + np.arange(m), 1.0)], m)
            block([(base + np.arange(m), -1.0)], m)
        # the rate's middle Bernstein coefficient (reshape.rate_control_point), written as matrix rows
        vmid = [(V + kn, rate_control_point(1.0, 0.0, h)), (A + kn, rate_control_point(0.0, 1.0, h))]
        qmid = [(Q + kn, 1.0), (V + kn, h / 2), (A + kn, h * h / 8), (Jv + kn, h ** 3 / 48)]
        block(vmid, Kn)
        block([(c, -v) for c, v in vmid], Kn)
        block(qmid, Kn)
        block([(c, -v) for c, v in qmid], Kn)
        block([(Q + Nn, 1.0), (S + Nn, -1.0)], N * n)       # q - s <= qbar + delta
        block([(Q + Nn, -1.0), (S + Nn, -1.0)], N * n)      # -q - s <= delta - qbar
        block([(S + Nn, -1.0)], N * n)                      # s >= 0
        if objective == "time":
            block([(X + np.arange(N), -1.0)], N)
        if objective in ("time", "loss"):
            block([(np.array([T]), -1.0)], 1)
        self.n_nonneg = self._row - self.n_zero
        # second-order cones, 4 rows a knot: (head; e_k) with e_k = c_k + J_k q_k
        self.n_soc = {"max": 1, "time": 2, "loss": 0}[objective]
        for c_i in range(self.n_soc):
            first = self._row + 4 * np.arange(N)
            if objective == "max":
                rows.append(first); cols.append(np.full(N, T)); vals.append(np.full(N, -1.0))
            elif c_i == 1:
                rows.append(first); cols.append(X + np.arange(N)); vals.append(np.full(N, -1.0))
            # e rows: -J_k at q_k, b = cst_k (the chords written out again, as a modelling layer
            # does: Clarabel is more robust so than with -z_k there)
            er = (first[:, None, None] + 1 + np.arange(3)[None, :, None]) + np.zeros((1, 1, n), int)
            self._jr = np.r_[self._jr, er.ravel()]
            self._jc = np.r_[self._jc, self._jc[:3 * N * n]]
            self._row += 4 * N
        self.m = self._row
        self._static = (np.concatenate(rows), np.concatenate(cols), np.concatenate(vals))
        # the constraint matrix's pattern, once: every entry's slot in the CSC arrays (the constant
        # entries, then the chords' Jacobian), so each iteration writes its values in place instead
        # of sorting the triplets again (the same matrix: explicit zeros are dropped after, as before)
        r_all = np.concatenate([self._static[0], self._jr])
        c_all = np.concatenate([self._static[1], self._jc])
        order = np.lexsort((r_all, c_all))          # column-major, rows ascending in each column
        if np.any((np.diff(c_all[order]) == 0) & (np.diff(r_all[order]) == 0)):
            raise AssertionError("duplicate entries in the conic programme's pattern")
        self._order = order
        self._indices = r_all[order].astype(np.int32)
        self._indptr = np.searchsorted(c_all[order], np.arange(self.nx + 1)).astype(np.int32)
        cones = [clarabel.ZeroConeT(self.n_zero), clarabel.NonnegativeConeT(self.n_nonneg)]
        cones += [clarabel.SecondOrderConeT(4)] * (self.n_soc * N)
        self.cones = cones
        # the quadratic terms: the tie-breaker on z, the jerk
        wt = 1.0 if objective == "loss" else TIE_BREAK
        pd = np.r_[Jv + np.arange(K * n), Z + np.arange(3 * N)]
        self.P = sp.csc_matrix((np.r_[np.full(K * n, 2.0 * JERK_WEIGHT / max(K, 1)), np.full(3 * N, 2.0 * wt / N)],
                                (pd, pd)), shape=(self.nx, self.nx))
        self.settings = clarabel.DefaultSettings()
        self.settings.verbose = False
        # a second try when Clarabel stops on a numerical error or without progress: more
        # equilibration passes and a larger static regularisation of the KKT system (the same
        # feasibility and gap tolerances; seen on subproblems with a fixed start and end, where the
        # defaults give NumericalError and a modelling layer's different scaling solves)
        self.retry_settings = clarabel.DefaultSettings()
        self.retry_settings.verbose = False
        self.retry_settings.equilibrate_max_iter = 50
        self.retry_settings.static_regularization_constant = 1e-7
        # fast (ConvexReshaper.fast, planner.replan): first without iterative refinement, which took
        # ~45 % of each interior-point iteration (the KKT solve refined against the unregularised
        # matrix), the static regularisation at 3e-8 (the retry's 1e-7 needs the refinement: 20-50 %
        # more iterations without it; the default 1e-8 without it ended AlmostSolved on 8 of 31) and
        # the default equilibration (50 passes cost ~3 ms of setup a solve, for no fewer iterations
        # here); on 31 re-plan subproblems of bench/bench_replan.py (uniform and graded) all Solved,
        # 699 -> 716 iterations, setup and solve 1.78 -> 0.97 s. A numerical error or no progress
        # falls back to the two settings above, in their order
        self.fast_settings = None
        if fast:
            self.fast_settings = clarabel.DefaultSettings()
            self.fast_settings.verbose = False
            self.fast_settings.static_regularization_constant = 3e-8
            self.fast_settings.iterative_refinement_enable = False

    def solve(self, cst: np.ndarray, jac: np.ndarray, qbar: np.ndarray, delta: float, lim: dict, start: np.ndarray,
              end: np.ndarray, cap: float, tol: float, wx: np.ndarray
              ) -> tuple[str, np.ndarray | None, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """One subproblem: cst (N, 3) and jac (N, 3, n) the linearised chords e = cst + jac q.
        Returns (status, q, v, a, j) with status 'optimal', 'optimal_inaccurate' or Clarabel's
        (then q, v, a, j are None)."""
        clarabel, sp = _solver_modules()
        N, K, n, off = self.N, self.K, self.n, self.off
        v0 = self._static[2]
        jv = np.tile(-jac.ravel(), 1 + self.n_soc)
        A = sp.csc_matrix((np.concatenate([v0, jv])[self._order], self._indices.copy(), self._indptr.copy()),
                          shape=(self.m, self.nx))
        A.eliminate_zeros()       # the unscored knots' chords are zero rows (as a modelling layer drops them)
        # right-hand side, in the row order of __init__
        b = [np.zeros(3 * K * n), start[1], start[2]]
        if not self.free_start_q:
            b.append(start[0])
        if self.end_kind == "fixed":
            b += [end[0], end[1], end[2]]
        elif self.end_kind == "rest":
            b += [np.zeros(n), np.zeros(n)]
        b.append(cst.ravel())
        full = lambda x, m: np.broadcast_to(x, (m, n)).ravel()
        # (per knot and interval where a scan is reserved: WindowProblem.reserve)
        vk, ak = full(lim["vmax"], N), full(lim["amax"], N)
        j_hi, j_lo = full(lim["jmax"], K), full(lim["jmax"], K)      # j <= j_hi, -j <= j_lo
        v_mid = full(lim.get("vmid", lim["vmax"]), K)
        if "j0" in lim:
            # exact start (WindowProblem.exact_start): the first interval's rate bounded through its
            # jerk, its hull rows let go; the start's own rate and acceleration admitted at knot 0
            vk, ak, j_hi, j_lo, v_mid = (x.copy() for x in (vk, ak, j_hi, j_lo, v_mid))
            vk[:n] = np.maximum(vk[:n], np.abs(start[1]))
            ak[:n] = np.maximum(ak[:n], np.abs(start[2]))
            j_lo[:n], j_hi[:n] = -lim["j0"][0], lim["j0"][1]
            # (a constant row there: v0 + h/2 a0; a bound it meets with room, moderate for the scaling)
            v_mid[:n] = np.abs(start[1] + 0.5 * self.h0 * start[2]) + lim["vmax"]
            if "jK" in lim:       # and the joined plan's state at the end (at a full limit), likewise
                vk[-n:] = np.maximum(vk[-n:], np.abs(end[1]))
                ak[-n:] = np.maximum(ak[-n:], np.abs(end[2]))
                j_lo[-n:] = np.minimum(j_lo[-n:], -lim["jK"][0])
                j_hi[-n:] = np.minimum(j_hi[-n:], lim["jK"][1])
                v_mid[-n:] = np.maximum(v_mid[-n:], 3.0 * lim["vmax"] + np.abs(end[1]))
        b += [full(lim["qmax"], N), -full(lim["qmin"], N), vk, vk, ak, ak, j_hi, j_lo,
              v_mid, v_mid, full(lim["qmax"], K), -full(lim["qmin"], K),
              qbar.ravel() + delta, delta - qbar.ravel(), np.zeros(N * n)]
        if self.objective == "time":
            b.append(np.zeros(N))
        if self.objective in ("time", "loss"):
            b.append(np.zeros(1))
        for c_i in range(self.n_soc):
            head = np.zeros(N) if self.objective == "max" else np.full(N, cap if c_i == 0 else tol)
            b.append(np.column_stack([head, cst]).ravel())
        rhs = np.concatenate(b)
        # objective
        c = np.zeros(self.nx)
        c[off["s"]:off["s"] + N * n] = SLACK_WEIGHT / N
        if self.objective == "max":
            c[off["t"]] = 1.0
        elif self.objective == "time":
            c[off["x"]:off["x"] + N] = np.asarray(wx, float) / N
        # (a graded window, whose rows mix spacings of 0.5 and 2 s, is equilibrated further from the
        # start: on the defaults Clarabel stopped without progress after ~30 iterations on some and
        # solved on the retry's, 1.7x the time of solving there at once; bench/bench_replan.py)
        tries: tuple[Any, ...] = ((self.retry_settings, self.settings) if self.graded
                                  else (self.settings, self.retry_settings))
        if self.fast_settings is not None:
            tries = (self.fast_settings,) + tries
        for settings in tries:
            sol = clarabel.DefaultSolver(self.P, c, A, rhs, self.cones, settings).solve()
            if sol.status not in (clarabel.SolverStatus.NumericalError, clarabel.SolverStatus.InsufficientProgress):
                break
        status = {clarabel.SolverStatus.Solved: "optimal",
                  clarabel.SolverStatus.AlmostSolved: "optimal_inaccurate"}.get(sol.status, str(sol.status))
        x = np.asarray(sol.x)
        if status not in ("optimal", "optimal_inaccurate") or x.size != self.nx or not np.all(np.isfinite(x)):
            return status, None, None, None, None
        q = x[off["q"]:off["v"]].reshape(N, n)
        v = x[off["v"]:off["a"]].reshape(N, n)
        a = x[off["a"]:off["j"]].reshape(N, n)
        j = x[off["j"]:off["t"]].reshape(K, n)
        return status, q, v, a, j


class ConvexReshaper:
    """SCP solver for WindowProblems; compiled problems are cached by shape."""

    name = "convex"

    def __init__(self, max_iterations: int = 40, delta0_deg: float = 20.0, tol: float = 1e-4,
                 abs_tol_deg: float = 1e-5, settle_step_deg: float | None = None, flat_after: int = 2,
                 settle_later: bool = False, fast: bool = False):
        self.max_iterations = max_iterations
        self.delta0_deg = delta0_deg
        self.tol = tol                  # converged: the objective improved by less than this fraction ...
        self.abs_tol_deg = abs_tol_deg  # ... or by less than this much (a window already far inside the tolerance)
        # settled after one solve: a first step of at most settle_step_deg on every knot and axis whose
        # linearised errors are the true ones at the new knots (within abs_tol_deg): the second
        # linearisation is the first to within the step's curvature, the fixed point of the SCP, and
        # its solve would gain nothing worth the convergence test (planner.replan's measurements:
        # bench/bench_replan.py --scp-check). None: always a second solve (the whole-pass planner)
        self.settle_step_deg = settle_step_deg
        # settle_later: the same test after every kept step, not only the first (a step that moved no
        # knot by more than settle_step_deg about a linearisation that holds at its end: the next
        # linearisation is this one to within the step's curvature, its solve the fixed point again)
        self.settle_later = settle_later
        # a rejected step whose model sees no gain worth the convergence test converges from this
        # iteration on (the whole-pass planner: from the third; planner.replan: from the second,
        # since a smaller trust region sees less gain still)
        self.flat_after = flat_after
        # fast: each subproblem first solved without Clarabel's iterative refinement (_Direct.fast_settings)
        self.fast = fast
        self._cache: dict[tuple, _Direct] = {}

    def _compiled(self, p: WindowProblem) -> _Direct:
        h = tuple(round(float(x), 9) for x in p.h_k) if p.graded else round(p.h_s, 9)
        key = (p.t_s.size, len(p.moving), h, p.free_start_q, p.end_kind, p.objective)
        if key not in self._cache:
            self._cache[key] = _Direct(*key, fast=self.fast)
        return self._cache[key]

    @staticmethod
    def _kinematics(p: WindowProblem, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The beam, its Jacobian and the pointing errors at the knots q (moving axes): one pass
        through the mount's chain, for the objective, the settled test and the next linearisation."""
        b, jac = p.mount.forward_jacobian(p.full_q(q))
        return b, jac, pointing_error_deg(b, p.los_enu)

    @staticmethod
    def _linearise(p: WindowProblem, qbar: np.ndarray, kin: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
        """The chords linearised about qbar (``kin``: its ``_kinematics``, taken here if not given):
        e = cst + jac q (degrees), zero at unscored knots."""
        if kin is None:
            kin = ConvexReshaper._kinematics(p, qbar)
        b = kin[0]
        jac = kin[1][:, :, p.moving] * (math.pi / 180.0)   # per degree
        w = _D * p.scored_mask.astype(float)[:, None]          # unscored knots: a zero chord, no cost
        return w * (b - p.los_enu - np.einsum("nij,nj->ni", jac, qbar)), w[:, :, None] * jac

    def solve(self, p: WindowProblem, q_init: np.ndarray, warm: WindowSolution | None = None) -> WindowSolution:
        """SCP from the first guess ``q_init`` (knots x moving axes). ``warm``, a feasible solution
        of the same window (the first stage of max-then-time), is the incumbent: the result is
        never worse than it on this problem's objective."""
        t0 = time.perf_counter()
        c = self._compiled(p)
        mv = p.moving
        lim = p.limits()
        start = np.nan_to_num(p.start[:, mv])
        end = np.nan_to_num(p.end[:, mv]) if p.end is not None else np.zeros((3, len(mv)))
        cap = _chord_deg(p.error_cap_deg) if math.isfinite(p.error_cap_deg) else 180.0
        tol = _chord_deg(p.tolerance_deg)
        wx = np.asarray(p.knot_excess_weights, float)
        qbar = np.array(q_init, float)
        delta = self.delta0_deg
        best: _Motion | None = None
        best_val = math.inf
        if warm is not None:
            best = (warm.q.copy(), warm.v.copy(), warm.a.copy(), warm.j.copy())
            best_val = p.objective_value(warm.q)
        status = "max-iterations"
        it = 0
        failures = 0
        solved = False          # at least one subproblem solved
        rejected = 0            # steps rejected in a row
        kin = self._kinematics(p, qbar)          # at the linearisation point
        best_err: np.ndarray | None = None       # the pointing errors at best's knots
        for it in range(1, self.max_iterations + 1):
            cst, jac = self._linearise(p, qbar, kin)
            why, q_new, v_new, a_new, j_new = c.solve(cst, jac, qbar, delta, lim, start, end, cap, tol, wx)
            if q_new is None or v_new is None or a_new is None or j_new is None:     # (all None or none)
                failures += 1
                if failures > 3:
                    status = f"failed: {why} ({failures} times)" if not solved else f"stopped: {why}"
                    break
                delta *= 0.3            # a smaller step linearises better; try again
                continue
            solved = True
            kin_new = self._kinematics(p, q_new)
            val = p.objective_of_errors(kin_new[2])
            if ((it == 1 or (self.settle_later and (best is None or val < best_val - 1e-12)))
                    and self.settle_step_deg is not None
                    and _settled(p, cst, jac, qbar, q_new, self.settle_step_deg, self.abs_tol_deg, kin_new[2])):
                best, best_val, status = (q_new.copy(), v_new.copy(), a_new.copy(), j_new.copy()), val, "converged"
                best_err = kin_new[2]
                break
            if best is None or val < best_val - 1e-12:
                gain = best_val - val
                improvement = gain / max(best_val, 1e-9) if best is not None else math.inf
                best = (q_new.copy(), v_new.copy(), a_new.copy(), j_new.copy())
                best_val = val
                best_err = kin_new[2]
                rejected = 0
                qbar = q_new
                kin = kin_new
                delta = min(delta * 1.5, 90.0)
                far_inside = p.objective == "max" and val < 0.01 * p.tolerance_deg   # nothing an operator sees
                if (improvement < self.tol or gain < self.abs_tol_deg or far_inside) and it >= 2:
                    status = "converged"
                    break
            else:
                delta *= 0.4
                rejected += 1
                # three rejections in a row near an optimum far inside the tolerance, a trust
                # region shrunk to nothing, or a model that sees no gain worth the convergence test
                # in the trust region (a smaller one sees less): converged
                far_inside = p.objective == "max" and best_val < 0.01 * p.tolerance_deg
                now = _model_value(p, cst, jac, qbar, cap, tol, wx)
                predicted = now - _model_value(p, cst, jac, q_new, cap, tol, wx)
                flat = predicted < max(self.tol * abs(now), self.abs_tol_deg if p.objective == "max" else 0.0)
                if delta < 1e-3 or (far_inside and rejected >= 3) or (flat and it > self.flat_after):
                    status = "converged"
                    break
        if best is None or (warm is not None and not solved):
            return WindowSolution(np.empty(0), np.empty(0), np.empty(0), np.empty(0), math.inf, status,
                                  self.name, it, time.perf_counter() - t0)
        q, v, a, j = best
        err = p.errors_deg(q) if best_err is None else best_err      # (the warm incumbent's: taken here)
        return WindowSolution(q, v, a, j, float(np.max(err[p.scored_mask])), status, self.name, it,
                              time.perf_counter() - t0)


def _settled(p: WindowProblem, cst: np.ndarray, jac: np.ndarray, qbar: np.ndarray, q_new: np.ndarray,
             step_deg: float, abs_tol_deg: float, errors_deg: np.ndarray | None = None) -> bool:
    """Did the first solve settle (``ConvexReshaper.settle_step_deg``)? The step from the
    linearisation point at most ``step_deg`` on every knot and axis, and at the new knots the
    linearised chords, as angles, the true pointing errors within ``abs_tol_deg`` (scored knots)."""
    if not float(np.max(np.abs(q_new - qbar), initial=0.0)) <= step_deg:
        return False
    chord = np.linalg.norm(cst + np.einsum("kri,ki->kr", jac, q_new), axis=1)
    model = np.degrees(2.0 * np.arcsin(np.minimum(np.radians(chord) / 2.0, 1.0)))
    sc = p.scored_mask
    true = p.errors_deg(q_new) if errors_deg is None else errors_deg      # (the errors at q_new, if taken)
    return bool(np.max(np.abs(model - true)[sc], initial=0.0) <= abs_tol_deg)


def _model_value(p: WindowProblem, cst: np.ndarray, jac: np.ndarray, q: np.ndarray, cap: float, tol: float,
                 wx: np.ndarray) -> float:
    """The subproblem's model of the objective (linearised chords, in degrees of chord) at q."""
    e = np.linalg.norm(cst + np.einsum("kri,ki->kr", jac, q), axis=1)[p.scored_mask]
    if p.objective == "max":
        return float(np.max(e))
    if p.objective == "loss":
        return float(np.mean(e ** 2))
    return float(np.mean(wx[p.scored_mask] * np.maximum(e - tol, 0.0))) + 1e3 * max(0.0, float(np.max(e)) - cap)


def _chord_deg(angle_deg: float) -> float:
    """The chord |a - b| (in degrees of arc, as the cones hold it) of two unit vectors angle_deg apart."""
    return _D * 2.0 * math.sin(math.radians(min(angle_deg, 180.0)) / 2.0)
