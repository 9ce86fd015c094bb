"""Mount kinematics: AZ/EL, X/Y and AZ/X/Y as serial chains of rotations, vectorised over time.

Frames and signs (one place for all of them):

* The station frame is East-North-Up (ENU); azimuth runs from north through east.
* AZ/EL (elevation over azimuth): joints (azimuth, elevation). At (0, 0) the boresight is
  horizontal toward north. Azimuth turns about -Up (so +azimuth goes north -> east),
  elevation about the dish's horizontal axis and lifts the boresight. Boresight:
  ``(cos el sin az, cos el cos az, sin el)``. An elevation beyond 90 deg is the "flip": the dish
  looks over the top, toward azimuth + 180.
* X/Y: joints (x, y). The X (primary) axis is horizontal and fixed, pointing to azimuth
  ``x_axis_azimuth_deg`` (alpha); the mount frame is x^ = (sin alpha, cos alpha, 0) along it,
  z^ = Up, y^ = z^ cross x^ (alpha - 90 deg in azimuth). At (0, 0) the boresight is the zenith.
  X turns about -x^ (so +X tilts the boresight toward +y^), Y about the Y axis that rides on X
  (so +Y tilts it toward +x^). Boresight in the mount frame:
  ``(sin y, sin x cos y, cos x cos y)``. The silent cone is around +-x^, at the horizon.
* AZ/X/Y: joints (azimuth, x, y): an X/Y mount whose X axis points to the turntable azimuth
  (+azimuth turns about -Up, as for AZ/EL). The turntable is set per pass (a redundant axis).
* FERSAT's beta is the angle from the orbit's axis (its normal, projected on the horizontal)
  to the X axis, counted like azimuth: ``x_axis_azimuth = orbit_axis_azimuth + beta``. So
  beta = 90 deg puts the X axis along the ground track (north-south for a polar orbit) and
  beta = 0 across it. Axes are lines, so beta and beta + 180 are the same mount.
* A beam offset (offset-feed dishes, spec §4) tilts the beam away from the reflector's axis by
  ``beam_offset_deg``; ``beam_offset_direction_deg`` = 0 tilts it the way the last joint moves
  it (elevation up, +Y), 90 deg sideways. All kinematics (forward, inverse, Jacobian) are for
  the beam.
* A pointing model (``planner.pointing``: index errors, axis tilts, non-perpendicularity,
  collimation, sag) is part of the chain: ``forward`` gives where the beam really points for
  commanded joint angles, ``inverse`` the commanded angles that put it on a direction. Without
  one (``pointing_model=None``) every result is as it was, bit for bit.

Inverse kinematics is closed form for the reflector axis, then Gauss-Newton on the beam when
there is an offset; the branch (normal or flipped) and the 360 deg turns of an axis whose range
exceeds a circle are chosen explicitly by ``joint_path``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from orbit import Pass
    from orbit.synthetic import CircularPass

    from .controller import OnOffController

from .axes import AxisLimits
from .errors import LimitError
from .pointing import PointingModel

_UP = np.array([0.0, 0.0, 1.0])
EDGE_TOL_DEG = 0.01   # how far outside its travel a reference sample may lie and be clipped in (joint
                      # angle, or the pointing the clip costs: Mount.fitting_turns)
EDGE_REACH_DEG = 90.0  # the furthest a sample so clipped may lie beyond the edge (a hair below the horizon
                       # at angle d from a singular direction there is atan(hair / d) < 90 deg beyond it)


def _rot(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Rotations by angle (N,) about a fixed unit axis (3,): (N, 3, 3) (Rodrigues)."""
    a = np.asarray(angle_rad, float)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    s, c = np.sin(a)[:, None, None], np.cos(a)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


# _turn, _lin, _apply3 and Mount._through work on components that are floats, numpy arrays or
# CasADi expressions alike (Mount.forward_scalar, planner.nlp): typed Any, as PointingModel.joint_angles

def _turn(axis: np.ndarray, c: Any, s: Any, v: Sequence[Any]) -> tuple[Any, ...]:
    """The vector v (three components) turned about the constant unit ``axis`` by the angle whose
    cosine and sine are c and s (Rodrigues: v c + (k x v) s + k (k . v)(1 - c)), written with + and
    * on the components alone, so it serves numpy arrays (vectorised over time) and CasADi
    expressions alike. Zero components of the axis are skipped (they are the common case)."""
    kx, ky, kz = (float(x) for x in axis)
    x, y, z = v
    kv = _lin(((kx, x), (ky, y), (kz, z)))
    cross = (_lin(((ky, z), (-kz, y))), _lin(((kz, x), (-kx, z))), _lin(((kx, y), (-ky, x))))
    return tuple(_lin(((c, vi), (s, ci))) + (ki * kv) * (1 - c) if ki else _lin(((c, vi), (s, ci)))
                 for vi, ci, ki in ((x, cross[0], kx), (y, cross[1], ky), (z, cross[2], kz)))


def _lin(terms: Iterable[tuple[Any, Any]]) -> Any:
    """sum(w * x) over (w, x) pairs, skipping constant zero weights (0 when all are)."""
    out = 0.0
    for w, x in terms:
        if isinstance(w, float) and w == 0.0:
            continue
        out = w * x if isinstance(out, float) and out == 0.0 else out + w * x
    return out


def _apply3(m: np.ndarray, v: Sequence[Any]) -> tuple[Any, ...]:
    """A constant 3 x 3 matrix times the vector v (three components)."""
    return tuple(_lin(tuple((float(m[i, j]), v[j]) for j in range(3))) for i in range(3))


def _xy_frame(alpha_deg: float) -> np.ndarray:
    """Columns x^, y^, z^ of an X/Y mount frame in ENU for an X axis at azimuth alpha."""
    a = math.radians(alpha_deg)
    return np.array([[math.sin(a), -math.cos(a), 0.0], [math.cos(a), math.sin(a), 0.0], [0.0, 0.0, 1.0]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a x b of (N, 3) arrays, written out (numpy's cross costs several times more)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def pointing_error_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Great-circle angle between unit vectors (N, 3), via atan2(|a x b|, a . b): exact to 1e-9 rad.
    (The cross product and its norm written out: numpy's cross and norm, the same arithmetic, cost
    twice as much on a pass.)"""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return np.degrees(np.arctan2(np.sqrt(c0 * c0 + c1 * c1 + c2 * c2), np.einsum("...i,...i->...", a, b)))


@dataclass(frozen=True)
class JointPath:
    """A joint-space path: angles (N, n_axes) in degrees, the IK branch and the turns chosen."""

    q_deg: np.ndarray
    branch: str
    turns: tuple[int, ...]


@dataclass(frozen=True)
class Mount:
    """A mount: its type, axis limits in axis order, and fixed geometry (see the module docstring)."""

    type: str                                   # "azel" | "xy" | "azxy"
    axes: tuple[AxisLimits, ...]
    x_axis_azimuth_deg: float = 0.0             # X/Y only
    beam_offset_deg: float = 0.0
    beam_offset_direction_deg: float = 0.0
    name: str = ""
    # how the joints travel through a two-field rotator protocol (azimuth, elevation fields):
    # field k carries joint protocol_axes[k] as sign * angle + offset (see hardware.drivers)
    protocol_axes: tuple[str, ...] = ()
    protocol_offsets_deg: tuple[float, ...] = ()
    protocol_signs: tuple[float, ...] = ()
    controller: OnOffController | None = None   # planner.controller: an on-off controller, or None for a servo
    pointing_model: PointingModel | None = None  # planner.pointing: the mount's small constant errors
    _beam: np.ndarray = field(init=False, repr=False, compare=False)

    AXIS_NAMES = {"azel": ("azimuth", "elevation"), "xy": ("x", "y"), "azxy": ("azimuth", "x", "y")}

    def __post_init__(self) -> None:
        if self.type not in self.AXIS_NAMES:
            raise ValueError(f"mount type {self.type!r}, expected one of {sorted(self.AXIS_NAMES)}")
        names = tuple(a.name for a in self.axes)
        if names != self.AXIS_NAMES[self.type]:
            raise ValueError(f"{self.type} mount needs axes {self.AXIS_NAMES[self.type]}, got {names}")
        if self.protocol_axes:
            if len(self.protocol_axes) != 2 or any(a not in names for a in self.protocol_axes):
                raise ValueError(f"protocol axes {self.protocol_axes}, expected two of {names}")
            if len(self.protocol_offsets_deg) != 2 or len(self.protocol_signs) != 2 or \
                    any(sg not in (1.0, -1.0) for sg in self.protocol_signs):
                raise ValueError("protocol needs two offsets_deg and two signs of +1 or -1")
        if not 0.0 <= self.beam_offset_deg < 90.0:
            raise ValueError(f"beam_offset_deg = {self.beam_offset_deg!r}, expected 0..90 deg")
        d, phi = math.radians(self.beam_offset_deg), math.radians(self.beam_offset_direction_deg)
        home = np.array([0.0, 1.0, 0.0]) if self.type == "azel" else _UP.copy()
        # the last joint moves the home boresight toward 'along'; 'side' completes the frame
        along = _UP.copy() if self.type == "azel" else np.array([1.0, 0.0, 0.0])
        side = np.cross(home, along)
        beam = math.cos(d) * home + math.sin(d) * (math.cos(phi) * along + math.sin(phi) * side)
        if self.pointing_model is not None:
            if self.pointing_model.mount_type != self.type:
                raise ValueError(f"a {self.pointing_model.mount_type} pointing model on a {self.type} mount")
            beam = self.pointing_model.beam(beam, along)
        object.__setattr__(self, "_beam", beam)

    # ---- structure -------------------------------------------------------------------
    @property
    def axis_names(self) -> tuple[str, ...]:
        return self.AXIS_NAMES[self.type]

    @property
    def n_axes(self) -> int:
        return len(self.axes)

    def with_x_axis_azimuth(self, x_axis_azimuth_deg: float) -> "Mount":
        from dataclasses import replace
        return replace(self, x_axis_azimuth_deg=float(x_axis_azimuth_deg) % 360.0)

    def _steps(self) -> tuple[tuple[str, np.ndarray], ...]:
        """The chain from ENU to the dish, outermost first: ('fixed', 3 x 3 matrix) or ('joint', axis
        in the frame it turns in)."""
        steps: tuple[tuple[str, np.ndarray], ...]
        if self.type == "azel":
            steps = (("joint", -_UP), ("joint", np.array([1.0, 0.0, 0.0])))
        elif self.type == "xy":
            steps = (("fixed", _xy_frame(self.x_axis_azimuth_deg)), ("joint", np.array([-1.0, 0.0, 0.0])),
                     ("joint", np.array([0.0, 1.0, 0.0])))
        else:
            steps = (("joint", -_UP), ("fixed", _xy_frame(0.0)), ("joint", np.array([-1.0, 0.0, 0.0])),
                     ("joint", np.array([0.0, 1.0, 0.0])))
        return steps if self.pointing_model is None else self.pointing_model.chain_steps(steps)

    def _through(self, steps: Sequence[tuple[str, np.ndarray]], v: Sequence[Any],
                 cs: Sequence[tuple[Any, Any]]) -> Sequence[Any]:
        """v (three components) carried out through ``steps`` (the chain of ``_steps`` or its first
        few, innermost last) into ENU; cs[i]: the cosine and sine of joint i's angle."""
        joints = [k for k, (kind, _) in enumerate(steps) if kind == "joint"]
        for k in range(len(steps) - 1, -1, -1):
            kind, x = steps[k]
            v = _apply3(x, v) if kind == "fixed" else _turn(x, *cs[joints.index(k)], v)
        return v

    def _chain(self, q_rad: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """(omegas, beam): each joint's axis in ENU and the beam, (N, 3) each, at q (radians, (N, n))."""
        if self.pointing_model is not None:
            q_rad = np.column_stack(self.pointing_model.joint_angles([q_rad[:, i] for i in range(q_rad.shape[1])],
                                                                     np.cos))
        cs = [(np.cos(q_rad[:, i]), np.sin(q_rad[:, i])) for i in range(q_rad.shape[1])]
        steps = self._steps()
        n = q_rad.shape[0]

        def stack(v: Sequence[np.ndarray]) -> np.ndarray:
            out = np.empty((n, 3))
            for r in range(3):
                out[:, r] = v[r]
            return out
        omegas = [stack(self._through(steps[:k], tuple(x), cs)) for k, (kind, x) in enumerate(steps)
                  if kind == "joint"]
        return omegas, stack(self._through(steps, tuple(self._beam), cs))

    # ---- kinematics --------------------------------------------------------------------
    def forward(self, q_deg: ArrayLike) -> np.ndarray:
        """Joint angles (N, n_axes) in degrees -> beam unit vectors (N, 3) in ENU."""
        q = np.radians(np.atleast_2d(np.asarray(q_deg, float)))
        return self._chain(q)[1]

    def forward_scalar(self, q_rad: Any, sin: Any, cos: Any) -> Any:
        """The beam direction as three scalar expressions of joint angles in radians, written with
        the given ``sin``/``cos`` (numpy's or CasADi's), so an optimiser can differentiate it: the
        same chain as ``forward``."""
        if self.pointing_model is not None:
            q_rad = self.pointing_model.joint_angles(list(q_rad), cos)
        cs = [(cos(a), sin(a)) for a in q_rad]
        return list(self._through(self._steps(), tuple(float(x) for x in self._beam), cs))

    def jacobian(self, q_deg: ArrayLike) -> np.ndarray:
        """d(beam)/d(q) in ENU per radian, (N, 3, n_axes): column i is omega_i x beam."""
        return self.forward_jacobian(q_deg)[1]

    def forward_jacobian(self, q_deg: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``forward`` and ``jacobian`` at once (one pass through the chain): (N, 3), (N, 3, n_axes)."""
        q = np.radians(np.atleast_2d(np.asarray(q_deg, float)))
        omegas, b = self._chain(q)
        out = np.empty(b.shape + (len(omegas),))
        for i, om in enumerate(omegas):
            out[:, :, i] = _cross(om, b)
        if self.pointing_model is not None:       # a joint that stands at p(q): the chain rule
            out *= self.pointing_model.joint_slopes(q)[0][:, None, :]
        return b, out

    def _bias_accel(self, q_rad: np.ndarray, qdot_rad: np.ndarray) -> np.ndarray:
        """The part of the beam's acceleration that is not J q'' (centripetal and Coriolis; with a
        pointing model's sag also the curvature of the elevation joint's p(q): p'' = p' q'' + p'' q'^2)."""
        omegas, b = self._chain(q_rad)
        curve = None
        if self.pointing_model is not None:
            slope, curve = self.pointing_model.joint_slopes(q_rad)
            curve = curve * qdot_rad ** 2
            qdot_rad = slope * qdot_rad
        w = np.zeros_like(b)
        wdot = np.zeros_like(b)
        for i, om in enumerate(omegas):
            wdot += _cross(w, om) * qdot_rad[:, i:i + 1]   # axis i is carried by the joints before it
            w += om * qdot_rad[:, i:i + 1]
        out = _cross(wdot, b) + _cross(w, _cross(w, b))
        if curve is not None and curve.any():
            for i, om in enumerate(omegas):
                out += _cross(om, b) * curve[:, i:i + 1]
        return out

    def inverse(self, los_enu: ArrayLike, branch: str = "normal", azimuth_deg: ArrayLike | None = None) -> np.ndarray:
        """ENU unit vectors (N, 3) -> joint angles (N, n_axes) in degrees, principal values.

        ``branch``: 'normal' or 'flip' (AZ/EL elevation beyond 90 deg; for X/Y the other
        solution, x + 180 and 180 - y). ``azimuth_deg``: the AZ/X/Y turntable (scalar or (N,)).
        """
        u = np.atleast_2d(np.asarray(los_enu, float))
        u = u / np.linalg.norm(u, axis=1)[:, None]
        if branch not in ("normal", "flip"):
            raise ValueError(f"branch {branch!r}, expected 'normal' or 'flip'")
        if self.type == "azxy" and azimuth_deg is None:
            raise ValueError("an AZ/X/Y mount needs the turntable azimuth_deg for inverse kinematics")
        if self.pointing_model is not None:
            return self._inverse_with_model(u, branch, azimuth_deg, self.pointing_model)
        q = self._inverse_axis(u, branch, azimuth_deg)
        if self.beam_offset_deg:
            q = self._refine_beam(u, q)
        return q

    def _inverse_with_model(self, u: np.ndarray, branch: str, azimuth_deg: ArrayLike | None,
                            model: PointingModel) -> np.ndarray:
        """With a pointing model: the closed form in the frame of the tilted primary axis, the
        index and sag taken out to first order, then Gauss-Newton on the beam (``_refine_beam``).
        A collimation or non-perpendicularity error leaves a cap round the primary axis (the
        zenith for AZ/EL, the X axis's ends for X/Y) that the beam cannot reach: NaN there."""
        base = model.base_tilt()
        if self.type == "xy":                     # the tilt of the X axis, expressed in ENU
            frame = _xy_frame(self.x_axis_azimuth_deg)
            base = self._steps()[0][1] @ frame.T
        if self.type == "azxy" and azimuth_deg is not None:   # the turntable's index: its axis stands at a + IA
            azimuth_deg = np.asarray(azimuth_deg, float) + model.terms()["ia_deg"]
        p = self._inverse_axis(u @ base, branch, azimuth_deg)
        return self._refine_beam(u, model.commanded_from_joint_deg(p))

    def _inverse_axis(self, u: np.ndarray, branch: str, azimuth_deg: ArrayLike | None) -> np.ndarray:
        """Closed form for the reflector axis; with an in-plane offset (direction 0) it is exact."""
        off = self.beam_offset_deg if self.beam_offset_direction_deg == 0.0 else 0.0
        if self.type == "azel":
            az = np.arctan2(u[:, 0], u[:, 1])
            el = np.arctan2(u[:, 2], np.hypot(u[:, 0], u[:, 1]))
            if branch == "flip":
                az, el = az + np.pi, np.pi - el
            return np.degrees(np.stack([az, el], axis=1)) - np.array([0.0, off])
        if self.type == "xy":
            frame = _xy_frame(self.x_axis_azimuth_deg)
            return self._xy_inverse(u @ frame, branch, off)
        a = np.broadcast_to(np.asarray(azimuth_deg, float), (u.shape[0],))
        frames = _rot(-_UP, np.radians(a)) @ _xy_frame(0.0)
        um = np.einsum("nij,ni->nj", frames, u)
        return np.column_stack([a, self._xy_inverse(um, branch, off)])

    @staticmethod
    def _xy_inverse(um: np.ndarray, branch: str, off: float) -> np.ndarray:
        y = np.arctan2(um[:, 0], np.hypot(um[:, 1], um[:, 2]))
        x = np.arctan2(um[:, 1], um[:, 2])
        if branch == "flip":
            x, y = x + np.pi, np.pi - y
        return np.degrees(np.stack([x, y], axis=1)) - np.array([0.0, off])

    def _refine_beam(self, u: np.ndarray, q_deg: np.ndarray, iterations: int = 40) -> np.ndarray:
        """Gauss-Newton on the beam direction over the moving joints (not a fixed turntable),
        steps clamped to 20 deg. A sideways offset leaves directions the beam cannot reach
        (for AZ/EL: above elevation acos(sin(offset) sin(direction)), a cap round the zenith);
        there, and wherever it does not converge to 1e-12 rad, the result is NaN."""
        moving = slice(1, 3) if self.type == "azxy" else slice(0, self.n_axes)
        q = q_deg.copy()
        if self.beam_offset_direction_deg != 0.0:   # start from the in-plane part of the offset
            d, phi = math.radians(self.beam_offset_deg), math.radians(self.beam_offset_direction_deg)
            q[:, -1] -= math.degrees(math.atan2(math.sin(d) * math.cos(phi), math.cos(d)))
        for _ in range(iterations):
            b = self.forward(q)
            resid = u - b
            if np.max(np.linalg.norm(resid, axis=1), initial=0.0) < 1e-15:
                break
            j = self.jacobian(q)[:, :, moving]
            jt = np.swapaxes(j, 1, 2)
            jtj = jt @ j + 1e-12 * np.eye(j.shape[2])
            dq = np.degrees(np.linalg.solve(jtj, np.einsum("nij,nj->ni", jt, resid)[..., None])[..., 0])
            big = np.max(np.abs(dq), axis=1, keepdims=True)
            q[:, moving] += dq * np.minimum(1.0, 20.0 / np.maximum(big, 1e-300))
        miss = np.linalg.norm(self.forward(q) - u, axis=1) > 1e-12
        q[miss] = np.nan
        return q

    def rates(self, q_deg: ArrayLike, los_dot_enu: ArrayLike, los_ddot_enu: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Joint rates (deg/s) and accelerations (deg/s^2) that follow a line of sight moving
        with u' and u'' (rad/s, rad/s^2; (N, 3)), from the analytic Jacobian:
        q' = J+ u',  q'' = J+ (u'' - bias(q, q')). A fixed AZ/X/Y turntable is held still."""
        q, solve, moving = self._pseudo_inverse(q_deg)
        qd = np.zeros(q.shape)
        qd[:, moving] = solve(los_dot_enu)
        bias = self._bias_accel(np.radians(q), np.where(np.isfinite(qd), qd, 0.0))
        qdd = np.zeros(q.shape)
        qdd[:, moving] = solve(los_ddot_enu - bias)
        return np.degrees(qd), np.degrees(qdd)

    def joint_rates(self, q_deg: ArrayLike, los_dot_enu: ArrayLike) -> np.ndarray:
        """The joint rates of ``rates`` alone (deg/s), without the accelerations."""
        q, solve, moving = self._pseudo_inverse(q_deg)
        qd = np.zeros(q.shape)
        qd[:, moving] = solve(los_dot_enu)
        return np.degrees(qd)

    def _pseudo_inverse(self, q_deg: ArrayLike) -> tuple[np.ndarray, Callable[[ArrayLike], np.ndarray], list[int]]:
        """(q, solve, moving): ``solve(rhs)`` applies J+ of the moving joints at q (inf where the
        boresight is exactly on a singular direction)."""
        q = np.atleast_2d(np.asarray(q_deg, float))
        j = self.jacobian(q)
        moving = [1, 2] if self.type == "azxy" else [0, 1]
        jm = j[:, :, moving]
        jt = np.swapaxes(jm, 1, 2)
        jtj = jt @ jm                                # 2 x 2 per sample: invert in closed form
        a, b, c, d = jtj[:, 0, 0], jtj[:, 0, 1], jtj[:, 1, 0], jtj[:, 1, 1]
        det = a * d - b * c
        singular = np.abs(det) < 1e-24                # boresight exactly on a singular direction
        det = np.where(singular, 1.0, det)
        inv = np.stack([np.stack([d, -b], -1), np.stack([-c, a], -1)], -2) / det[:, None, None]

        def solve(rhs: ArrayLike) -> np.ndarray:
            x = np.einsum("nij,nj->ni", inv, np.einsum("nij,nj->ni", jt, np.asarray(rhs)))
            return np.where(singular[:, None], np.inf, x)

        return q, solve, moving

    # ---- paths within limits -----------------------------------------------------------
    def branches(self) -> tuple[str, ...]:
        if self.type == "azel":
            return ("normal", "flip") if self.axes[1].max_deg > 90.0 else ("normal",)
        return ("normal", "flip")

    def joint_path(self, los_enu: ArrayLike, branch: str | None = None, azimuth_deg: ArrayLike | None = None,
                   prefer_deg: np.ndarray | None = None) -> JointPath:
        """A continuous joint path inside the position limits for a sequence of directions.

        Each axis is unwrapped along the samples, then shifted by whole turns to fit its range;
        among fitting shifts the one nearest ``prefer_deg`` (default: the range centres) wins.
        With ``branch=None`` the branches are tried in order. Raises LimitError naming the
        first offending sample when no branch fits.
        """
        tried: list[str] = []
        errors: list[LimitError] = []
        for br in ([branch] if branch else self.branches()):
            q = self.inverse(los_enu, br, azimuth_deg)
            try:
                return self._fit_turns(q, br, prefer_deg)
            except LimitError as exc:
                tried.append(f"{br}: {exc}")
                errors.append(exc)
        first = errors[0]               # (every branch tried failed)
        raise LimitError("no branch keeps the path inside the limits (" + "; ".join(tried) + ")",
                         axis=first.axis, sample=first.sample, value_deg=first.value_deg)

    def fitting_paths(self, los_enu: ArrayLike, azimuth_deg: ArrayLike | None = None) -> list[JointPath]:
        """Every (branch, whole-turn offsets) that keeps the path inside the position limits (to the
        edge tolerance of ``fitting_turns``)."""
        out: list[JointPath] = []
        for br in self.branches():
            q = np.degrees(np.unwrap(np.radians(self.inverse(los_enu, br, azimuth_deg)), axis=0))
            if not np.all(np.isfinite(q)):
                continue
            for ks in self.fitting_turns(q):
                out.append(JointPath(self._clip(q + 360.0 * np.array(ks)), br, ks))
        return out

    def fitting_turns(self, q_deg: np.ndarray) -> list[tuple[int, ...]]:
        """The whole-turn offsets (one per axis, -3..3) that put the unwrapped path ``q_deg`` (N, n_axes)
        inside the travel, in the order of ``itertools.product``.

        A sample may lie outside the travel and be clipped in when the clip costs at most
        EDGE_TOL_DEG: of joint angle on every axis, or else of pointing (the beam moved by the clip).
        The tolerance is for a pass whose AOS or LOS was found a hair below its threshold elevation,
        and that hair is in the sky: near a singular direction on the horizon (an X/Y mount's X axis)
        a direction 5e-5 deg below the horizon and 0.03 deg from the axis is 0.1 deg of X beyond
        +-90, although clipping it in points within 5e-5 deg of it. The pointing test is made only
        when some axis has no offset that fits to the joint tolerance (otherwise those offsets are
        the answer, as they always were)."""
        import itertools
        spans = [(float(q_deg[:, i].min()), float(q_deg[:, i].max()), ax) for i, ax in enumerate(self.axes)]
        strict = [[k for k in range(-3, 4) if ax.min_deg - EDGE_TOL_DEG <= a + 360 * k and b + 360 * k <= ax.max_deg + EDGE_TOL_DEG]
                  for a, b, ax in spans]
        if all(strict):         # every axis fits to the joint tolerance: those offsets (as ever), no others
            return list(itertools.product(*strict))
        loose = [[k for k in range(-3, 4) if ax.min_deg - EDGE_REACH_DEG <= a + 360 * k and b + 360 * k <= ax.max_deg + EDGE_REACH_DEG]
                 for a, b, ax in spans]
        lo, hi = self._travel()
        out = []
        for ks in itertools.product(*loose):
            q = q_deg + 360.0 * np.array(ks)
            clip = np.max(np.abs(np.clip(q, lo, hi) - q), axis=1)
            worst = int(np.argmax(clip))        # the sample clipped furthest first: most often it decides
            for rows in (slice(worst, worst + 1), clip > 0.0):
                if float(np.max(self._clip_moves_deg(q[rows]), initial=0.0)) > EDGE_TOL_DEG:
                    break
            else:
                out.append(ks)
        return out

    def _travel(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([a.min_deg for a in self.axes]), np.array([a.max_deg for a in self.axes])

    def _clip_moves_deg(self, q: np.ndarray) -> np.ndarray:
        """How far the beam moves (deg) when each row of ``q`` is clipped into the travel."""
        lo, hi = self._travel()
        b = self.forward(np.vstack([q, np.clip(q, lo, hi)]))     # free, clipped
        return pointing_error_deg(b[:len(q)], b[len(q):])

    def _fit_turns(self, q_deg: np.ndarray, branch: str, prefer_deg: ArrayLike | None) -> JointPath:
        q = np.degrees(np.unwrap(np.radians(q_deg), axis=0))
        tol = EDGE_TOL_DEG
        choices = self.fitting_turns(q) if np.all(np.isfinite(q)) else []
        if not choices:
            for i, ax in enumerate(self.axes):
                lo, hi = q[:, i].min(), q[:, i].max()
                if any(ax.min_deg - tol <= lo + 360 * k and hi + 360 * k <= ax.max_deg + tol for k in range(-3, 4)):
                    continue
                k = min(range(-3, 4), key=lambda k: max(ax.min_deg - lo - 360 * k, hi + 360 * k - ax.max_deg))
                bad = np.flatnonzero(~((q[:, i] + 360 * k >= ax.min_deg - tol) & (q[:, i] + 360 * k <= ax.max_deg + tol)))
                first = int(bad[0])
                raise LimitError(f"axis '{ax.name}' sample {first} at {q[first, i] + 360 * k:.3f} deg is outside "
                                 f"{ax.min_deg:g}..{ax.max_deg:g} deg (the path spans {hi - lo:.1f} deg)",
                                 axis=ax.name, sample=first, value_deg=float(q[first, i] + 360 * k))
            raise LimitError(f"no whole turns of the axes keep the path inside the travel of mount "
                             f"{self.name or self.type}")
        target = (0.5 * np.add(*self._travel())
                  if prefer_deg is None else np.asarray(prefer_deg, float)[:self.n_axes])
        # per axis (in order) the shift nearest the target among the offsets that fit: when every axis
        # fits to the joint tolerance they are all combinations, and each axis chooses alone
        ks = min(choices, key=lambda ks: [abs(q[0, i] + 360 * k - target[i]) for i, k in enumerate(ks)])
        q += 360.0 * np.array(ks)
        return JointPath(self._clip(q), branch, tuple(int(k) for k in ks))

    def _clip(self, q: ArrayLike) -> np.ndarray:
        """Clip into the travel, only ever by what ``fitting_turns`` admits: EDGE_TOL_DEG of joint
        angle, or of pointing (the beam moved by the clip), within EDGE_REACH_DEG (a pass found to
        0.01 s starts a hair below its threshold elevation). A sample clipped further raises
        LimitError naming it (a path a turn away from the travel was clamped silently onto its
        edge, and planned from there)."""
        lo, hi = self._travel()
        flat = np.ndim(q) == 1
        q = np.atleast_2d(np.asarray(q, float))
        clipped = np.clip(q, lo, hi)
        far = np.flatnonzero(np.max(np.abs(clipped - q), axis=1) > EDGE_TOL_DEG)
        if far.size:
            moved = self._clip_moves_deg(q[far])
            reach = np.max(np.abs(clipped[far] - q[far]), axis=1)
            bad = np.flatnonzero((moved > EDGE_TOL_DEG) | (reach > EDGE_REACH_DEG) | ~np.isfinite(moved))
            if bad.size:
                k = int(far[bad[0]])
                i = int(np.argmax(np.abs(clipped[k] - q[k])))
                ax = self.axes[i]
                raise LimitError(f"axis '{ax.name}' sample {k} at {q[k, i]:.3f} deg is outside {ax.min_deg:g}.."
                                 f"{ax.max_deg:g} deg by more than the {EDGE_TOL_DEG:g} deg edge tolerance (clipped "
                                 f"in, the beam would move {float(moved[bad[0]]):.3g} deg)", axis=ax.name, sample=k,
                                 value_deg=float(q[k, i]))
        return clipped[0] if flat else clipped


def orbit_axis_azimuth_deg(pass_: Pass | CircularPass) -> float:
    """Azimuth (0..180) of the orbit's axis projected on the station's horizontal, at culmination
    (``orbit.Pass`` rotates r x v at TCA into ENU; a ``CircularPass`` knows its own)."""
    return float(pass_.orbit_axis_azimuth_deg())


def x_axis_azimuth_for_beta(pass_: Pass | CircularPass, beta_deg: float) -> float:
    """The X-axis azimuth that puts an X/Y mount at FERSAT angle beta to this pass's orbit."""
    return (orbit_axis_azimuth_deg(pass_) + float(beta_deg)) % 360.0
