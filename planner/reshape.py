"""The reshaping model, shared by both solvers: a window of knots, the line of sight to follow,
the joint limits and the states to join at both ends.

Joint model: a triple integrator per axis with piecewise-constant jerk between knots, so the
knot states obey, for spacing h,

    q+ = q + h v + h^2/2 a + h^3/6 j,   v+ = v + h a + h^2/2 j,   a+ = a + h j,

with position, rate, acceleration and jerk bounds at the knots and the rate and position also
bounded at each interval's midpoint. Objective: the largest chord |beam - los| over the knots
(an increasing function of the pointing error, so the same optimum), with a small quadratic
tie-breaker; or, with ``objective='loss'``, the mean squared chord (proportional to the mean
pointing loss in dB of a Gaussian beam).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .mounts import Mount, pointing_error_deg

TIE_BREAK = 1e-4       # weight of the mean squared error (deg^2) next to the max error (deg)
JERK_WEIGHT = 1e-7     # weight of the mean squared jerk (deg^2/s^6): ~1e-4 deg at 40 deg/s^3


@dataclass(frozen=True)
class WindowProblem:
    mount: Mount
    t_s: np.ndarray                      # knot times (K+1,), seconds from AOS, uniform spacing
    los_enu: np.ndarray                  # (K+1, 3)
    start: np.ndarray                    # (3, n_axes): q, v, a to join at the first knot
    end: np.ndarray | None               # (3, n_axes) at the last knot, or None (free end)
    objective: str = "max"               # "max" | "loss"
    limit_scale: float = 1.0             # fraction of each limit the optimiser may use

    def __post_init__(self):
        if self.objective not in ("max", "loss"):
            raise ValueError(f"objective {self.objective!r}, expected 'max' or 'loss'")
        h = np.diff(self.t_s)
        if h.size < 1 or np.max(np.abs(h - h[0])) > 1e-9 * max(1.0, h[0]) or h[0] <= 0:
            raise ValueError("knot times must be uniformly spaced and increasing")

    @property
    def h_s(self) -> float:
        return float(self.t_s[1] - self.t_s[0])

    @property
    def moving(self) -> list[int]:
        """Axes the optimiser moves: all but a fixed AZ/X/Y turntable."""
        return [1, 2] if self.mount.type == "azxy" else list(range(self.mount.n_axes))

    def limits(self) -> dict[str, np.ndarray]:
        ax = [self.mount.axes[i] for i in self.moving]
        s = self.limit_scale
        # positions keep a margin too, so the motion between knots cannot overshoot the travel
        margin = 1e-3 + 0.5 * (1.0 - s)
        ends = [self.start[0, self.moving]] + ([] if self.end is None else [self.end[0, self.moving]])
        lo = np.minimum(np.array([a.min_deg + margin for a in ax]), np.min(ends, axis=0))   # never cut off
        hi = np.maximum(np.array([a.max_deg - margin for a in ax]), np.max(ends, axis=0))   # the joined ends
        return {"qmin": lo, "qmax": hi,
                "vmax": s * np.array([a.max_rate_deg_s for a in ax]),
                "amax": s * np.array([a.max_accel_deg_s2 for a in ax]),
                "jmax": s * np.array([a.max_jerk_deg_s3 for a in ax])}

    def full_q(self, q_moving: np.ndarray) -> np.ndarray:
        q = np.repeat(self.start[0][None, :], q_moving.shape[0], axis=0).astype(float)
        q[:, self.moving] = q_moving
        return q

    def errors_deg(self, q_moving: np.ndarray) -> np.ndarray:
        return pointing_error_deg(self.mount.forward(self.full_q(q_moving)), self.los_enu)

    def objective_value(self, q_moving: np.ndarray) -> float:
        e = self.errors_deg(q_moving)
        return float(np.max(e)) if self.objective == "max" else float(np.mean(e ** 2))


@dataclass(frozen=True)
class WindowSolution:
    q: np.ndarray          # (K+1, n_moving)
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray          # (K, n_moving)
    max_error_deg: float
    status: str            # "optimal" | "converged" | "max-iterations" | "failed: ..."
    solver: str
    iterations: int
    solve_time_s: float
    notes: tuple[str, ...] = field(default=())
