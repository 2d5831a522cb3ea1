"""WGS84 geodetic coordinates <-> local NED (north, east, down) about a mission origin.

The conversion is exact, not a flat-earth approximation: geodetic -> ECEF (closed form),
then the rotation into the origin's local tangent plane, and back with Bowring's inverse
(two iterations, which converge to well below a micrometre for any point from the
Earth's interior to orbit). The only error is floating point: under a micrometre within
tens of kilometres, far inside the 0.1 m the daemon needs.

Why own code rather than a library such as pymap3d: the whole thing is about sixty lines
of textbook formulas, it is exact, it has no dependency to install on a Raspberry Pi
(pymap3d would add a package, and numpy if used the usual way, for three functions), and a
conversion is a handful of trig calls and nine multiplications (about 2 µs) because the
rotation is precomputed once per origin. The tests check it against an independent
geodesic reference (Vincenty's inverse, in the test), published ECEF values and the
meridian arc.

NED is the tangent plane at the origin, so a point at the origin's altitude is below
it by about ``r**2 / (2 R)``: 8 cm at 1 km, 2 m at 5 km. That is geometry, not error;
hold altitude with AMSL altitudes (or convert the target at its own position), and use
``north``/``east`` for horizontal distances (their error against the geodesic distance is
about ``r**3 / (6 R**2)``, under a millimetre at 5 km).

Public API
----------
``GeoOrigin(lat_deg, lon_deg, alt_m)``
    Frozen; ``alt_m`` is the origin's altitude (AMSL in apfd; strictly, the ellipsoid
    height: the geoid offset is the same for origin and point over a few km and cancels).
    ``to_ned(lat_deg, lon_deg, alt_m) -> (north_m, east_m, down_m)``;
    ``to_geodetic(north_m, east_m, down_m) -> (lat_deg, lon_deg, alt_m)``.
    Both raise ``ValueError`` for NaN, infinite or out-of-range input (lat ±90, lon ±180).
``geodetic_to_ecef(lat_deg, lon_deg, h_m) -> (x_m, y_m, z_m)`` and
``ecef_to_geodetic(x_m, y_m, z_m) -> (lat_deg, lon_deg, h_m)``: the WGS84 building blocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final

__all__ = ["GeoOrigin", "geodetic_to_ecef", "ecef_to_geodetic", "WGS84_A_M", "WGS84_F"]

WGS84_A_M: Final = 6_378_137.0  # semi-major axis
WGS84_F: Final = 1.0 / 298.257_223_563  # flattening
_B: Final = WGS84_A_M * (1.0 - WGS84_F)  # semi-minor axis
_E2: Final = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
_EP2: Final = _E2 / (1.0 - _E2)  # second eccentricity squared
_ONE_MINUS_F: Final = 1.0 - WGS84_F

_sin, _cos, _sqrt, _atan2, _radians, _degrees, _isfinite = (
    math.sin, math.cos, math.sqrt, math.atan2, math.radians, math.degrees, math.isfinite
)  # fmt: skip


def _check_geodetic(lat_deg: float, lon_deg: float, h_m: float) -> None:
    # Written so that NaN fails every comparison and lands in the error.
    if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0 and _isfinite(h_m)):
        raise ValueError(
            f"geodetic position out of range: lat={lat_deg!r} (±90), lon={lon_deg!r} (±180), alt={h_m!r} (finite)"
        )


def geodetic_to_ecef(lat_deg: float, lon_deg: float, h_m: float) -> tuple[float, float, float]:
    """WGS84 latitude, longitude (degrees) and ellipsoid height (m) to ECEF metres."""
    _check_geodetic(lat_deg, lon_deg, h_m)
    lat = _radians(lat_deg)
    lon = _radians(lon_deg)
    sin_lat = _sin(lat)
    cos_lat = _cos(lat)
    n = WGS84_A_M / _sqrt(1.0 - _E2 * sin_lat * sin_lat)  # prime vertical radius
    r = (n + h_m) * cos_lat
    return (r * _cos(lon), r * _sin(lon), (n * (1.0 - _E2) + h_m) * sin_lat)


def ecef_to_geodetic(x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
    """ECEF metres to WGS84 latitude, longitude (degrees, in (-180, 180]) and ellipsoid height (m).

    Bowring's method, iterated twice: from the reduced latitude ``beta`` the geodetic
    latitude follows in closed form; each pass improves it by orders of magnitude.
    The height formula is stable everywhere, including at the poles.
    """
    if not (_isfinite(x_m) and _isfinite(y_m) and _isfinite(z_m)):
        raise ValueError(f"ECEF position not finite: {(x_m, y_m, z_m)!r}")
    p = math.hypot(x_m, y_m)
    lon = _atan2(y_m, x_m)
    beta = _atan2(z_m, _ONE_MINUS_F * p)
    for _ in range(2):
        sin_b = _sin(beta)
        cos_b = _cos(beta)
        lat = _atan2(z_m + _EP2 * _B * sin_b * sin_b * sin_b, p - _E2 * WGS84_A_M * cos_b * cos_b * cos_b)
        beta = _atan2(_ONE_MINUS_F * _sin(lat), _cos(lat))
    sin_lat = _sin(lat)
    h = p * _cos(lat) + z_m * sin_lat - WGS84_A_M * _sqrt(1.0 - _E2 * sin_lat * sin_lat)
    lon_deg = _degrees(lon)
    # atan2 gives -180 on the antimeridian's western side (y = -0.0 or a rounding below it):
    # the same meridian as 180, which the range (-180, 180] names.
    return (_degrees(lat), 180.0 if lon_deg == -180.0 else lon_deg, h)


@dataclass(frozen=True, slots=True)
class GeoOrigin:
    """The local NED frame's origin: conversions about it cost a few multiplications."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    # Precomputed: origin in ECEF and the rows of the ECEF -> NED rotation.
    _ecef: tuple[float, float, float] = field(init=False, repr=False, compare=False)
    _north: tuple[float, float, float] = field(init=False, repr=False, compare=False)
    _east: tuple[float, float, float] = field(init=False, repr=False, compare=False)
    _down: tuple[float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("lat_deg", "lon_deg", "alt_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"GeoOrigin.{name} must be a number, got {value!r}")
        _check_geodetic(self.lat_deg, self.lon_deg, self.alt_m)
        lat = _radians(self.lat_deg)
        lon = _radians(self.lon_deg)
        sl, cl, so, co = _sin(lat), _cos(lat), _sin(lon), _cos(lon)
        object.__setattr__(self, "_ecef", geodetic_to_ecef(self.lat_deg, self.lon_deg, self.alt_m))
        object.__setattr__(self, "_north", (-sl * co, -sl * so, cl))
        object.__setattr__(self, "_east", (-so, co, 0.0))
        object.__setattr__(self, "_down", (-cl * co, -cl * so, -sl))

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """A geodetic point as ``(north_m, east_m, down_m)`` in this origin's tangent plane."""
        x, y, z = geodetic_to_ecef(lat_deg, lon_deg, alt_m)
        x0, y0, z0 = self._ecef
        dx, dy, dz = x - x0, y - y0, z - z0
        nx, ny, nz = self._north
        ex, ey, _ = self._east
        ux, uy, uz = self._down
        return (nx * dx + ny * dy + nz * dz, ex * dx + ey * dy, ux * dx + uy * dy + uz * dz)

    def to_geodetic(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """A local NED point back to ``(lat_deg, lon_deg, alt_m)``; lon in (-180, 180]."""
        if not (_isfinite(north_m) and _isfinite(east_m) and _isfinite(down_m)):
            raise ValueError(f"NED position not finite: {(north_m, east_m, down_m)!r}")
        nx, ny, nz = self._north
        ex, ey, _ = self._east
        ux, uy, uz = self._down
        x0, y0, z0 = self._ecef
        # The rotation is orthonormal: its inverse is its transpose.
        return ecef_to_geodetic(
            x0 + nx * north_m + ex * east_m + ux * down_m,
            y0 + ny * north_m + ey * east_m + uy * down_m,
            z0 + nz * north_m + uz * down_m,
        )
