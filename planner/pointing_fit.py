"""``fit-pointing``'s library: a mount's pointing terms fitted by least squares from measured offsets.

An offset row says, for joint angles where the beam was on a known direction (a source scan
peaked on the sun or a radio source, or a closed-loop estimate), how far that direction lies
from where the mount's plain kinematics (no pointing model) says the beam points: the offset on
the sky along the direction each moving joint moves the beam, in degrees of arc (for AZ/EL the
azimuth offset is the cross-elevation dA cos E, not dA). Those are the dX, dY of
``planner.pointing``'s module docstring, so the fitted terms are the ones a mount file takes.

The CSV (a header row; lines starting with ``#`` are comments; other columns are ignored):

* the joint angles: ``azimuth_deg, elevation_deg`` (AZ/EL), ``x_deg, y_deg`` (X/Y),
  ``azimuth_deg, x_deg, y_deg`` (AZ/X/Y), as commanded (the encoders' values);
  or instead ``time_utc`` (ISO 8601), with the setpoint file that was flown: the joint angles
  are the setpoints' at that time (linear between rows);
* the offsets: ``offset_azimuth_deg, offset_elevation_deg`` (AZ/EL) or ``offset_x_deg,
  offset_y_deg`` (X/Y, AZ/X/Y).

The fit is Gauss-Newton on the exact kinematics (``Mount.forward`` with the model), so it holds
for terms of any size the model takes, not only to first order. The uncertainties come from the
scatter of the residuals (every offset weighted alike): 1-sigma = sqrt(s^2 (A^T A)^-1), s^2 =
residual sum of squares / (2 rows - terms), the ordinary least-squares estimate (katpoint's
``PointingModel.fit`` takes given per-offset sigmas instead; TPOINT reports the same scatter as
its population standard deviation). A fit the rows cannot support is refused (``PointingFitError``, naming the terms): fewer
rows than terms (each row gives two offsets; half the offsets then go to measuring the scatter),
a term that moves no offset at any row, terms whose effects the rows cannot tell apart (a
combination that leaves every offset unchanged, or a correlation beyond ``max_correlation``).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import PointingFitError
from .mounts import Mount
from .pointing import TERM_MEANINGS, TERMS, PointingModel

MAX_CORRELATION = 0.999


def _moving(mount: Mount) -> list[int]:
    return [1, 2] if mount.type == "azxy" else [0, 1]


def offset_columns(mount: Mount) -> tuple[list[str], list[str]]:
    """(the joint-angle columns, the two offset columns) of an offsets CSV for this mount."""
    names = mount.axis_names
    return [f"{n}_deg" for n in names], [f"offset_{names[i]}_deg" for i in _moving(mount)]


def _sky_axes(plain: Mount, q_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(b0, t): the plain mount's beam (N, 3) and the unit directions on the sky in which the two
    moving joints move it (N, 3, 2). Refuses a row where a joint moves the beam not at all (an
    AZ/EL mount at the zenith: its azimuth offset has no direction there)."""
    b0 = plain.forward(q_deg)
    j = plain.jacobian(q_deg)[:, :, _moving(plain)]
    norm = np.linalg.norm(j, axis=1)
    bad = np.flatnonzero(np.any(norm < 1e-6, axis=1))
    if bad.size:
        k = int(bad[0])
        raise ValueError(f"offset row {k + 1} at joint angles {np.round(q_deg[k], 6).tolist()} deg: the "
                         f"{plain.axis_names[_moving(plain)[int(np.argmin(norm[k]))]]} axis does not move the beam "
                         f"there (the pole of the mount), so its offset has no direction; leave the row out")
    return b0, j / norm[:, None, :]


def model_offsets_deg(mount: Mount, model: PointingModel | None, q_deg: np.ndarray) -> np.ndarray:
    """The offsets (N, 2), deg, that a pointing model puts between where the beam really points
    and where the plain ``mount`` (its own model left out) says it points, at joint angles q."""
    q = np.atleast_2d(np.asarray(q_deg, float))
    plain = replace(mount, pointing_model=None)
    b0, t = _sky_axes(plain, q)
    return _offsets(b0, t, replace(mount, pointing_model=model).forward(q))


def _offsets(b0: np.ndarray, t: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(np.einsum("nij,ni->nj", t, b), np.sum(b0 * b, axis=1)[:, None]))


@dataclass(frozen=True)
class OffsetRows:
    """Measured offsets: joint angles (N, n_axes) and offsets (N, 2) along the moving joints, deg."""

    q_deg: np.ndarray
    offset_deg: np.ndarray
    source: str = "<offsets>"


def read_offsets(path: str | Path, mount: Mount, setpoints: str | Path | None = None) -> OffsetRows:
    """An offsets CSV (see the module docstring); rows given by ``time_utc`` need ``setpoints``
    (a setpoint file, read with ``planner.read_setpoints``). A bad cell is refused naming its
    row (as in the file: the header is row 1) and column."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"offsets file {str(path)!r} does not exist")
    with open(path, newline="") as f:
        lines = [(k + 1, line) for k, line in enumerate(f) if line.strip() and not line.lstrip().startswith("#")]
    rows = list(csv.reader(line for _, line in lines))
    if not rows:
        raise ValueError(f"{path}: no header row (expected columns such as {', '.join(sum(offset_columns(mount), []))})")
    header = [h.strip() for h in rows[0]]
    joint_cols, off_cols = offset_columns(mount)
    by_time = "time_utc" in header and not all(c in header for c in joint_cols)
    need = (["time_utc"] if by_time else joint_cols) + off_cols
    missing = [c for c in need if c not in header]
    if missing:
        raise ValueError(f"{path}: column {missing[0]!r} is missing (a {mount.type} mount's offsets need "
                         f"{', '.join(joint_cols)} or time_utc, and {', '.join(off_cols)})")
    if len(rows) < 2:
        raise ValueError(f"{path}: no offset rows under the header")
    cols = {c: header.index(c) for c in need}

    def number(r: int, c: str) -> float:
        row = rows[r]
        text = row[cols[c]].strip() if cols[c] < len(row) else ""
        try:
            x = float(text)
        except ValueError:
            x = math.nan
        if not math.isfinite(x):
            raise ValueError(f"{path} row {lines[r][0]}: {c} = {text!r}, expected a finite number of degrees")
        return x

    offsets = np.array([[number(r, c) for c in off_cols] for r in range(1, len(rows))])
    if by_time:
        q = _joints_at_times(path, [(lines[r][0], rows[r][cols["time_utc"]]) for r in range(1, len(rows))],
                             mount, setpoints)
    else:
        q = np.array([[number(r, c) for c in joint_cols] for r in range(1, len(rows))])
        # joint angles the mount cannot reach are a typo or another mount's rows, not a measurement
        for i, (c, a) in enumerate(zip(joint_cols, mount.axes)):
            bad = (q[:, i] < a.min_deg - 1e-6) | (q[:, i] > a.max_deg + 1e-6)
            if bad.any():
                r = int(np.flatnonzero(bad)[0]) + 1
                raise ValueError(f"{path} row {lines[r][0]}: {c} = {q[r - 1, i]:g}, outside the travel "
                                 f"{a.min_deg:g}..{a.max_deg:g} deg of {a.name} on mount {mount.name or mount.type}: "
                                 f"expected a position the mount can reach (another mount's rows? --mount)")
    return OffsetRows(q, offsets, str(path))


def _joints_at_times(path: Path, times: list[tuple[int, str]], mount: Mount,
                     setpoints: str | Path | None) -> np.ndarray:
    import orbit

    from .setpoints import read_setpoints
    if setpoints is None:
        raise ValueError(f"{path}: rows given by time_utc need the setpoint file that was flown (--setpoints) "
                         f"for their joint angles, or give the joint angles as columns")
    table = read_setpoints(setpoints)
    if table.mount.type != mount.type:
        raise ValueError(f"setpoints {setpoints} are for a {table.mount.type} mount, the offsets for a {mount.type} one")
    t_set = orbit.to_seconds(list(table.time_utc))
    out = np.empty((len(times), mount.n_axes))
    for k, (line_no, text) in enumerate(times):
        try:
            t = float(orbit.to_seconds(text.strip())[0])
        except ValueError as exc:
            raise ValueError(f"{path} row {line_no}: time_utc: {exc}") from None
        if not t_set[0] <= t <= t_set[-1]:
            raise ValueError(f"{path} row {line_no}: time_utc {text.strip()} is outside the setpoints "
                             f"({table.time_utc[0]} to {table.time_utc[-1]})")
        out[k] = [np.interp(t, t_set, table.q_deg[:, i]) for i in range(mount.n_axes)]
    return out


@dataclass(frozen=True)
class PointingFit:
    """A fitted pointing model: the fitted terms with their 1-sigma uncertainties (deg) and
    correlation matrix, the rms offset before and after (deg, per offset), and the model."""

    mount_type: str
    terms: tuple[str, ...]
    values_deg: tuple[float, ...]
    sigma_deg: tuple[float, ...]
    correlation: np.ndarray
    n_rows: int
    rms_before_deg: float
    rms_after_deg: float
    model: PointingModel

    def toml(self, header: Sequence[str] = ()) -> str:
        """The ``[pointing_model]`` table to paste into the mount file, with the fit's figures,
        uncertainties and correlations as comments above it."""
        w = max(len(t) for t in self.terms)
        dof = 2 * self.n_rows - len(self.terms)
        lines = [f"# {h}" for h in header]
        lines += [f"# {self.n_rows} rows, {len(self.terms)} terms: rms offset {self.rms_before_deg:.6f} deg without "
                  f"the model, {self.rms_after_deg:.6f} deg left after it ({dof} degrees of freedom)",
                  "# 1-sigma uncertainties from the residual scatter; correlation matrix:",
                  "#   " + " " * w + "".join(f" {t[:-4]:>7}" for t in self.terms)]
        for i, t in enumerate(self.terms):
            lines.append(f"#   {t:<{w}}" + "".join(f" {c:7.3f}" for c in self.correlation[i]))
        lines.append("[pointing_model]")
        for t, v, s in zip(self.terms, self.values_deg, self.sigma_deg):
            lines.append(f"{t:<{w}} = {v: .6f}   # +- {s:.6f} (1 sigma): {TERM_MEANINGS[t]}")
        return "\n".join(lines) + "\n"


def fit_pointing(mount: Mount, q_deg: np.ndarray, offset_deg: np.ndarray, terms: Sequence[str] | None = None,
                 *, max_correlation: float = MAX_CORRELATION) -> PointingFit:
    """Fit pointing terms (default: all of the mount type's, ``planner.pointing.TERMS``) to
    offsets (N, 2) measured at joint angles (N, n_axes), against the mount's plain kinematics
    (its own model, if any, left out). Raises ``PointingFitError`` naming the terms when the
    rows cannot support the fit (see the module docstring)."""
    names = tuple(TERMS[mount.type] if terms is None else terms)
    unknown = [t for t in names if t not in TERMS[mount.type]]
    if unknown or not names or len(set(names)) != len(names):
        raise ValueError(f"terms {list(names)}: expected distinct terms of a {mount.type} mount "
                         f"({', '.join(TERMS[mount.type])})")
    q = np.atleast_2d(np.asarray(q_deg, float))
    y = np.atleast_2d(np.asarray(offset_deg, float))
    if q.shape != (len(q), mount.n_axes) or y.shape != (len(q), 2):
        raise ValueError(f"joint angles {q.shape} and offsets {y.shape}: expected (N, {mount.n_axes}) and (N, 2)")
    if not 0.0 < max_correlation <= 1.0:
        raise ValueError(f"max_correlation = {max_correlation!r}, expected 0 < R <= 1")
    p, n = len(names), len(q)
    if n < p:
        raise PointingFitError(
            f"{n} rows ({2 * n} offsets) for {p} terms ({', '.join(names)}): too few to fit them with "
            f"uncertainties; a fit needs at least as many rows as terms (twice as many offsets: half fit the "
            f"terms, the rest measure the scatter the uncertainties come from); measure more rows or fit "
            f"fewer terms", terms=names)
    plain = replace(mount, pointing_model=None)
    b0, t = _sky_axes(plain, q)

    def predicted(theta: np.ndarray) -> np.ndarray:
        model = PointingModel.from_terms(mount.type, dict(zip(names, theta)))
        return _offsets(b0, t, replace(plain, pointing_model=None if model.is_zero() else model).forward(q)).ravel()

    def design(theta: np.ndarray, f: np.ndarray, h_deg: float = 1e-4) -> np.ndarray:
        """d(offsets)/d(terms) by forward differences (the offsets are nearly linear in the terms:
        the step's error is of the order of h in radians, 2e-6 of the derivative)."""
        return np.column_stack([(predicted(theta + h_deg * e) - f) / h_deg for e in np.eye(p)])

    theta = np.zeros(p)
    f = predicted(theta)
    a = design(theta, f)
    _check_determined(a, names, max_correlation)
    for _ in range(20):                       # Gauss-Newton: two or three steps
        step = np.linalg.lstsq(a, y.ravel() - f, rcond=None)[0]
        theta = theta + step
        f = predicted(theta)
        if np.max(np.abs(step)) < 1e-9:       # a is then the design at the solution, to 1e-9 deg
            break
        a = design(theta, f)
    resid = y.ravel() - f
    dof = 2 * n - p
    s2 = float(resid @ resid) / dof
    cov = s2 * np.linalg.inv(a.T @ a)
    sigma = np.sqrt(np.diag(cov))
    corr = cov / np.outer(sigma, sigma) if np.all(sigma > 0) else np.eye(p)
    model = PointingModel.from_terms(mount.type, dict(zip(names, theta)))
    return PointingFit(mount.type, names, tuple(float(x) for x in theta), tuple(float(s) for s in sigma), corr, n,
                       float(np.sqrt(np.mean(y ** 2))), float(np.sqrt(np.mean(resid ** 2))), model)


def _check_determined(a: np.ndarray, names: tuple[str, ...], max_correlation: float) -> None:
    """Refuse, naming the terms, a design matrix (offsets per degree of each term) that leaves a
    term undetermined: a column of zeros, a combination of columns that is zero, a correlation
    of two terms' estimates beyond ``max_correlation``."""
    norm = np.linalg.norm(a, axis=0) / math.sqrt(a.shape[0])
    for i in np.flatnonzero(norm < 1e-6):
        raise PointingFitError(f"term {names[i]} ({TERM_MEANINGS[names[i]]}) is not determined by these rows: it moves "
                               f"no offset at any of them; leave it out (--terms) or measure where it acts",
                               terms=(names[i],))
    an = a / (norm * math.sqrt(a.shape[0]))
    _, s, vt = np.linalg.svd(an, full_matrices=False)
    null = vt[s < 1e-6 * s[0]]                    # combinations of terms that move no offset
    if len(null):
        weight = np.linalg.norm(null, axis=0)
        involved = [int(i) for i in np.argsort(-weight) if weight[i] > 0.1]
        what = (f"the combination {', '.join(f'{null[0, i]:+.2f} {names[i]}' for i in involved)} leaves"
                if len(null) == 1 else f"{len(null)} independent combinations of them leave")
        raise PointingFitError(f"terms {', '.join(names[i] for i in involved)} are degenerate on these rows: {what} "
                               f"every offset unchanged, so the rows cannot tell them apart; spread the rows over "
                               f"the sky (in both axes; an AZ/X/Y head at several turntable azimuths) or leave "
                               f"{'one' if len(null) == 1 else len(null)} of them out (--terms)",
                               terms=tuple(names[i] for i in involved))
    inv = np.linalg.inv(an.T @ an)
    d = np.sqrt(np.diag(inv))
    corr = inv / np.outer(d, d)
    np.fill_diagonal(corr, 0.0)
    i, j = np.unravel_index(int(np.argmax(np.abs(corr))), corr.shape)
    if abs(corr[i, j]) > max_correlation:
        first, second = sorted((int(i), int(j)))
        raise PointingFitError(f"terms {names[first]} and {names[second]} are correlated {corr[first, second]:+.5f} on "
                               f"these rows (beyond +-{max_correlation}): the rows barely tell them apart, so neither "
                               f"is determined; spread the rows over the sky or leave one of them out (--terms)",
                               terms=(names[first], names[second]))
