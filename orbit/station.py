"""Ground stations (WGS-84 geodetic) and look angles in the station's East-North-Up frame."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .frames import azimuth_elevation_rad, enu_matrix, geodetic_to_ecef_km


@dataclass(frozen=True)
class HorizonMask:
    """Minimum elevation as a function of azimuth, linear between points, periodic in azimuth."""

    azimuth_deg: tuple[float, ...]
    min_elevation_deg: tuple[float, ...]

    def __post_init__(self):
        az, el = np.asarray(self.azimuth_deg, float), np.asarray(self.min_elevation_deg, float)
        if az.shape != el.shape or az.ndim != 1 or az.size < 1:
            raise ValueError(f"horizon mask needs equal-length azimuth and elevation lists, got {az.size} "
                             f"azimuths and {el.size} elevations")
        if np.any(np.diff(az) <= 0) or az[0] < 0 or az[-1] >= 360:
            raise ValueError(f"horizon mask azimuths {list(az)} must increase strictly within 0..360 deg")
        if np.any(np.abs(el) > 90):
            bad = el[np.abs(el) > 90][0]
            raise ValueError(f"horizon mask elevation {bad} deg is outside -90..90 deg")

    def min_elevation_deg_at(self, azimuth_deg) -> np.ndarray:
        az = np.asarray(self.azimuth_deg, float)
        el = np.asarray(self.min_elevation_deg, float)
        return np.interp(np.mod(azimuth_deg, 360.0), np.r_[az - 360.0, az, az + 360.0], np.r_[el, el, el])

    @property
    def lowest_deg(self) -> float:
        return float(min(self.min_elevation_deg))


@dataclass(frozen=True)
class LookAngles:
    """Where a satellite is as seen from a station, at N times (arrays of shape (N,))."""

    t_s: np.ndarray
    azimuth_deg: np.ndarray
    elevation_deg: np.ndarray
    range_km: np.ndarray
    range_rate_km_s: np.ndarray
    los_enu: np.ndarray  # unit vectors (N, 3)


@dataclass(frozen=True)
class Station:
    """A station at WGS-84 geodetic latitude/longitude (deg) and ellipsoidal height (m)."""

    name: str
    latitude_deg: float
    longitude_deg: float
    height_m: float = 0.0
    horizon_mask: HorizonMask | None = None
    _ecef: np.ndarray = field(init=False, repr=False, compare=False)
    _enu: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        for key, value, lo, hi in (("latitude_deg", self.latitude_deg, -90, 90),
                                   ("longitude_deg", self.longitude_deg, -180, 360),
                                   ("height_m", self.height_m, -500, 10000)):
            if not isinstance(value, (int, float)) or not math.isfinite(value) or not lo <= value <= hi:
                raise ValueError(f"station {self.name!r}: {key} = {value!r}, expected a number in {lo}..{hi}")
        object.__setattr__(self, "_ecef", geodetic_to_ecef_km(self.latitude_deg, self.longitude_deg, self.height_m))
        object.__setattr__(self, "_enu", enu_matrix(self.latitude_deg, self.longitude_deg))

    @property
    def ecef_km(self) -> np.ndarray:
        return self._ecef

    @property
    def enu_rotation(self) -> np.ndarray:
        """Rows East, North, Up in Earth-fixed axes."""
        return self._enu

    def min_elevation_deg_at(self, azimuth_deg, min_elevation_deg: float) -> np.ndarray:
        """The effective elevation threshold: the larger of the scalar minimum and the horizon mask."""
        base = np.full(np.shape(azimuth_deg), float(min_elevation_deg))
        if self.horizon_mask is None:
            return base
        return np.maximum(base, self.horizon_mask.min_elevation_deg_at(azimuth_deg))

    def look(self, t_s, r_ecef_km: np.ndarray, v_ecef_km_s: np.ndarray) -> LookAngles:
        """Look angles of Earth-fixed states (N, 3) from this station."""
        rho = r_ecef_km - self._ecef
        enu = rho @ self._enu.T
        rng = np.linalg.norm(enu, axis=-1)
        az, el = azimuth_elevation_rad(enu)
        rate = np.einsum("...i,...i->...", rho, v_ecef_km_s) / rng
        return LookAngles(np.atleast_1d(np.asarray(t_s, float)), np.degrees(az), np.degrees(el), rng, rate,
                          enu / rng[..., None])


# Stations of the two source documents. Heights are ellipsoidal and approximate (terrain
# height of the site plus the building; the documents give none).
PRESET_STATIONS = {
    "fer-zagreb": Station("FER Zagreb", 45.8010, 15.9710, 160.0),         # FERSAT spec, roof of building C
    "dnipro-dnu": Station("Dnipro DNU", 48.43, 35.04, 150.0),            # Souza et al. 2012
}


def station_from_text(text: str) -> Station:
    """A preset name (see PRESET_STATIONS) or 'LAT,LON[,HEIGHT_M]' in degrees and metres."""
    key = text.strip().lower()
    if key in PRESET_STATIONS:
        return PRESET_STATIONS[key]
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (2, 3):
        raise ValueError(f"station {text!r} is neither a preset ({', '.join(PRESET_STATIONS)}) nor "
                         f"'LAT,LON[,HEIGHT_M]'")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"station {text!r}: expected numbers 'LAT,LON[,HEIGHT_M]' in degrees and metres") from None
    return Station(f"{values[0]:.4f},{values[1]:.4f}", values[0], values[1], values[2] if len(values) == 3 else 0.0)
