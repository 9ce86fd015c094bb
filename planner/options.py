"""What a caller can ask of ``plan_pass``: the planning options and the state the mount starts in."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .scan import Scan

OBJECTIVES = ("max-then-time", "max", "loss")


@dataclass(frozen=True)
class StartState:
    """Where the mount is when the plan begins: joint angles (and rates, accelerations; default at
    rest) at ``t_from_aos_s`` seconds from AOS (negative before AOS), in the mount's axis order.

    A rotctld proxy passes the rotator's read-back here, so the plan starts from where the dish
    is: no pre-positioning slew, and the time line starts at that instant instead of at a pre-roll
    the optimiser chooses.
    """

    t_from_aos_s: float
    q_deg: tuple[float, ...]
    rate_deg_s: tuple[float, ...] | None = None
    accel_deg_s2: tuple[float, ...] | None = None

    @property
    def rates_deg_s(self) -> tuple[float, ...]:
        """``rate_deg_s`` as ``__post_init__`` fills it in (zeros when not given)."""
        return tuple(0.0 for _ in self.q_deg) if self.rate_deg_s is None else self.rate_deg_s

    @property
    def accels_deg_s2(self) -> tuple[float, ...]:
        """``accel_deg_s2`` as ``__post_init__`` fills it in (zeros when not given)."""
        return tuple(0.0 for _ in self.q_deg) if self.accel_deg_s2 is None else self.accel_deg_s2

    def __post_init__(self) -> None:
        object.__setattr__(self, "q_deg", tuple(float(x) for x in self.q_deg))
        values = list(self.q_deg)
        for name in ("rate_deg_s", "accel_deg_s2"):
            given = getattr(self, name)
            val = tuple(0.0 for _ in self.q_deg) if given is None else tuple(float(x) for x in given)
            if len(val) != len(self.q_deg):
                raise ValueError(f"StartState.{name} has {len(val)} values, q_deg has {len(self.q_deg)}")
            object.__setattr__(self, name, val)
            values.extend(val)
        if not all(math.isfinite(x) for x in values) or not math.isfinite(self.t_from_aos_s):
            raise ValueError(f"StartState {self}: every value must be a finite number")


@dataclass(frozen=True)
class PlanOptions:
    knot_spacing_s: float = 1.0
    rate_hz: float = 10.0
    solver: str = "casadi"               # "casadi" | "convex"
    # "max-then-time": least worst error, then least time above the tolerance holding the worst
    # error within 1 % of that; "max": the worst error alone; "loss": the mean pointing loss
    objective: str = "max-then-time"
    tolerance_deg: float = 0.1           # pointing requirement (FERSAT §1)
    gpredict_tolerance_deg: float = 5.0
    window_pad_s: float = 20.0
    park_deg: tuple[float, ...] | None = None
    try_other_swing: bool = True
    initial_guesses: tuple[str, ...] = ("reference",)    # add "chase" for a second start
    running_start: bool = True           # pre-roll before AOS and braking after LOS (else start at AOS from rest)
    start_state: StartState | None = None
    # a scan superposed on the plan (planner.scan.Scan): the plan leaves room for its rate,
    # acceleration and jerk, and says where it pauses (planner.scanplan)
    scan: Scan | None = None

    def __post_init__(self) -> None:
        if self.solver not in ("casadi", "convex"):
            raise ValueError(f"solver {self.solver!r}, expected 'casadi' or 'convex'")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective {self.objective!r}, expected one of {', '.join(OBJECTIVES)}")
        if not 0.05 <= self.knot_spacing_s <= 10.0:
            raise ValueError(f"knot_spacing_s = {self.knot_spacing_s!r}, expected 0.05..10 s")
        if not 0.5 <= self.rate_hz <= 100.0:
            raise ValueError(f"rate_hz = {self.rate_hz!r}, expected 0.5..100 Hz")
        if not self.tolerance_deg > 0:
            raise ValueError(f"tolerance_deg = {self.tolerance_deg!r}, expected > 0 deg")
        if self.scan is not None and type(self.scan).__name__ != "Scan":
            raise ValueError(f"scan = {self.scan!r}, expected a planner.scan.Scan or None")
        bad = [g for g in self.initial_guesses if g not in ("reference", "chase")]
        if bad or not self.initial_guesses:
            raise ValueError(f"initial_guesses {self.initial_guesses!r}, expected some of 'reference', 'chase'")
