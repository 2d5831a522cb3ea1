"""Geodesy: round trips, an independent geodesic reference, published points, the meridian arc."""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from apfd.core.geo import WGS84_A_M, WGS84_F, GeoOrigin, ecef_to_geodetic, geodetic_to_ecef

A = WGS84_A_M
F = WGS84_F
B = A * (1 - F)
E2 = F * (2 - F)


def vincenty_inverse_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Geodesic distance on the WGS84 ellipsoid (Vincenty 1975), independent of apfd.core.geo."""
    u1 = math.atan((1 - F) * math.tan(math.radians(lat1)))
    u2 = math.atan((1 - F) * math.tan(math.radians(lat2)))
    big_l = math.radians(lon2 - lon1)
    lam = big_l
    su1, cu1, su2, cu2 = math.sin(u1), math.cos(u1), math.sin(u2), math.cos(u2)
    for _ in range(200):
        sl, cl = math.sin(lam), math.cos(lam)
        sin_sigma = math.hypot(cu2 * sl, cu1 * su2 - su1 * cu2 * cl)
        if sin_sigma == 0:
            return 0.0
        cos_sigma = su1 * su2 + cu1 * cu2 * cl
        sigma = math.atan2(sin_sigma, cos_sigma)
        sin_alpha = cu1 * cu2 * sl / sin_sigma
        cos2_alpha = 1 - sin_alpha**2
        cos_2sm = cos_sigma - 2 * su1 * su2 / cos2_alpha if cos2_alpha else 0.0
        c = F / 16 * cos2_alpha * (4 + F * (4 - 3 * cos2_alpha))
        lam_prev = lam
        lam = big_l + (1 - c) * F * sin_alpha * (
            sigma + c * sin_sigma * (cos_2sm + c * cos_sigma * (-1 + 2 * cos_2sm**2))
        )
        if abs(lam - lam_prev) < 1e-13:
            break
    u_sq = cos2_alpha * (A**2 - B**2) / B**2
    k_a = 1 + u_sq / 16384 * (4096 + u_sq * (-768 + u_sq * (320 - 175 * u_sq)))
    k_b = u_sq / 1024 * (256 + u_sq * (-128 + u_sq * (74 - 47 * u_sq)))
    d_sigma = k_b * sin_sigma * (
        cos_2sm
        + k_b / 4 * (cos_sigma * (-1 + 2 * cos_2sm**2)
                     - k_b / 6 * cos_2sm * (-3 + 4 * sin_sigma**2) * (-3 + 4 * cos_2sm**2))
    )  # fmt: skip
    return B * k_a * (sigma - d_sigma)


def meridian_radius_m(lat_deg: float) -> float:
    s = math.sin(math.radians(lat_deg))
    return A * (1 - E2) / (1 - E2 * s * s) ** 1.5


def meridian_arc_m(lat1: float, lat2: float, steps: int = 200) -> float:
    """Meridian arc length by Simpson's rule on the meridian radius of curvature."""
    h = (lat2 - lat1) / steps
    total = meridian_radius_m(lat1) + meridian_radius_m(lat2)
    for i in range(1, steps):
        total += (4 if i % 2 else 2) * meridian_radius_m(lat1 + i * h)
    return total * h / 3 * math.pi / 180


finite = dict(allow_nan=False, allow_infinity=False)
origins = st.builds(
    GeoOrigin,
    st.floats(-89.9, 89.9, **finite),
    st.floats(-180, 180, **finite),
    st.floats(-400, 5000, **finite),
)


@given(origins, st.floats(-5000, 5000, **finite), st.floats(-5000, 5000, **finite), st.floats(-1000, 1000, **finite))
@example(GeoOrigin(0.0, -180.0, 0.0), 0.0, 0.0, 0.0)  # atan2's -180 on the antimeridian (found by hypothesis)
def test_ned_round_trip_under_a_millimetre(origin: GeoOrigin, n: float, e: float, d: float) -> None:
    lat, lon, alt = origin.to_geodetic(n, e, d)
    assert -180 < lon <= 180
    back = origin.to_ned(lat, lon, alt)
    assert math.dist(back, (n, e, d)) < 1e-3


@given(origins, st.floats(-0.04, 0.04, **finite), st.floats(-0.04, 0.04, **finite), st.floats(-500, 500, **finite))
def test_geodetic_round_trip_under_a_millimetre(origin: GeoOrigin, dlat: float, dlon: float, dalt: float) -> None:
    lat = max(-90.0, min(90.0, origin.lat_deg + dlat))
    lon = (origin.lon_deg + dlon + 180.0) % 360.0 - 180.0
    alt = origin.alt_m + dalt
    lat2, lon2, alt2 = origin.to_geodetic(*origin.to_ned(lat, lon, alt))
    # Compare in metres, through ECEF (degrees of longitude shrink near the poles).
    assert math.dist(geodetic_to_ecef(lat, lon, alt), geodetic_to_ecef(lat2, lon2, alt2)) < 1e-3


@given(
    st.floats(-80, 80, **finite),
    st.floats(-180, 180, **finite),
    st.floats(0, 2 * math.pi, **finite),
    st.floats(0.045, 1.0, **finite),
)
def test_horizontal_distance_matches_the_geodesic_within_5_km(
    lat0: float, lon0: float, bearing: float, scale: float
) -> None:
    # A point up to about 5 km away, in degrees (not via apfd.core.geo), on the ellipsoid.
    dlat = scale * 0.045 * math.cos(bearing)
    dlon = scale * 0.045 * math.sin(bearing) / math.cos(math.radians(lat0))
    lat, lon = lat0 + dlat, (lon0 + dlon + 180.0) % 360.0 - 180.0
    s = vincenty_inverse_m(lat0, lon0, lat, lon)
    if s > 5000.0:
        return
    n, e, d = GeoOrigin(lat0, lon0, 0.0).to_ned(lat, lon, 0.0)
    # The tangent-plane projection shortens a distance by about s**3 / (6 R**2): 0.5 mm at 5 km.
    assert abs(math.hypot(n, e) - s) < 0.005
    # The ellipsoid falls away below the tangent plane by s**2 / (2 R), R between 6.33e6 and 6.40e6 m.
    assert s * s / (2 * 6.40e6) - 1e-6 <= d <= s * s / (2 * 6.33e6) + 1e-6


@pytest.mark.parametrize("lat0", [0.0, 39.4816, -45.0, 60.0, 85.0])
def test_north_offset_of_1000_m_matches_the_meridian_arc(lat0: float) -> None:
    # Find the latitude 1000 m of meridian arc north of lat0 (Newton on the arc length).
    lat1 = lat0 + math.degrees(1000.0 / meridian_radius_m(lat0))
    for _ in range(5):
        lat1 += math.degrees((1000.0 - meridian_arc_m(lat0, lat1)) / meridian_radius_m(lat1))
    assert meridian_arc_m(lat0, lat1) == pytest.approx(1000.0, abs=1e-7)
    assert vincenty_inverse_m(lat0, 10.0, lat1, 10.0) == pytest.approx(1000.0, abs=1e-4)

    n, e, d = GeoOrigin(lat0, 10.0, 0.0).to_ned(lat1, 10.0, 0.0)
    m = meridian_radius_m((lat0 + lat1) / 2)
    assert abs(e) < 1e-6
    assert n == pytest.approx(1000.0 - 1000.0**3 / (6 * m * m), abs=1e-3)  # 1000 - 4 mm
    assert d == pytest.approx(1000.0**2 / (2 * m), abs=1e-3)  # 7.9 cm below the plane
    assert math.hypot(n, d) == pytest.approx(1000.0, abs=1e-4)  # chord == arc to 1e-6 m


def test_published_ecef_values() -> None:
    # pymap3d's test suite: (42, -82, 200 m) -> ECEF.
    assert math.dist(geodetic_to_ecef(42, -82, 200), (660675.2518247, -4700948.68316, 4245737.66222)) < 1e-5
    # qzsl6tool's documented example (millimetre precision).
    got = geodetic_to_ecef(34.4401061, 132.4147804, 233.362)
    assert math.dist(got, (-3551876.829, 3887786.860, 3586946.387)) < 1.5e-3
    lat, lon, h = ecef_to_geodetic(-3551876.829, 3887786.860, 3586946.387)
    assert (lat, lon) == (pytest.approx(34.4401061, abs=1e-7), pytest.approx(132.4147804, abs=1e-7))
    assert h == pytest.approx(233.362, abs=2e-3)


def test_published_local_offset() -> None:
    # pymap3d: azimuth 33 deg, elevation 70 deg, slant range 1000 m from (42, -82, 200)
    # lands at (42.002582, -81.997752, 1139.7018); lat/lon are printed to 1e-6 deg (~0.1 m).
    origin = GeoOrigin(42.0, -82.0, 200.0)
    az, el = math.radians(33), math.radians(70)
    expected = (1000 * math.cos(el) * math.cos(az), 1000 * math.cos(el) * math.sin(az), -1000 * math.sin(el))
    got = origin.to_ned(42.002582, -81.997752, 1139.7018)
    for g, want in zip(got, expected, strict=True):
        assert g == pytest.approx(want, abs=0.1)


@pytest.mark.parametrize(
    "xyz, lla",
    [
        ((A - 1, 0, 0), (0, 0, -1)),
        ((0, A - 1, 0), (0, 90, -1)),
        ((0, 0, B - 1), (90, 0, -1)),
        ((0, 0, -B + 1), (-90, 0, -1)),
        ((-A + 1, 0, 0), (0, 180, -1)),
        ((A / 2, 0, 0), (0, 0, -A / 2)),
        ((0, 0, B + 100_000), (90, 0, 100_000)),
    ],
)
def test_ecef_to_geodetic_at_axes_and_poles(xyz: tuple, lla: tuple) -> None:
    lat, lon, h = ecef_to_geodetic(*xyz)
    assert lat == pytest.approx(lla[0], abs=1e-9)
    assert h == pytest.approx(lla[2], abs=1e-6)
    if abs(lla[0]) < 90:
        assert lon == pytest.approx(lla[1], abs=1e-9)


def test_axes_point_north_east_down() -> None:
    o = GeoOrigin(39.4816, -0.3462, 30.0)
    assert o.to_ned(39.4816, -0.3462, 30.0) == pytest.approx((0, 0, 0), abs=1e-9)
    n, e, d = o.to_ned(39.4816, -0.3462, 40.0)
    assert (n, e, d) == (pytest.approx(0, abs=1e-6), pytest.approx(0, abs=1e-6), pytest.approx(-10.0, abs=1e-6))
    n, e, _ = o.to_ned(39.4826, -0.3462, 30.0)
    assert n > 100 and abs(e) < 1e-6
    n, e, _ = o.to_ned(39.4816, -0.3452, 30.0)
    assert e > 80 and abs(n) < 0.01


@pytest.mark.parametrize("bad", [(math.nan, 0, 0), (91, 0, 0), (0, 181, 0), (0, 0, math.inf), (-90.5, 0, 0)])
def test_bad_geodetic_input_is_a_value_error(bad: tuple) -> None:
    with pytest.raises(ValueError):
        GeoOrigin(*bad)
    with pytest.raises(ValueError):
        GeoOrigin(0.0, 0.0, 0.0).to_ned(*bad)


@pytest.mark.parametrize("bad", [(math.nan, 0, 0), (0, math.inf, 0), (0, 0, -math.inf)])
def test_bad_ned_input_is_a_value_error(bad: tuple) -> None:
    with pytest.raises(ValueError):
        GeoOrigin(0.0, 0.0, 0.0).to_geodetic(*bad)


def test_origin_is_a_frozen_value() -> None:
    o = GeoOrigin(1.0, 2.0, 3.0)
    assert o == GeoOrigin(1.0, 2.0, 3.0) and hash(o) == hash(GeoOrigin(1.0, 2.0, 3.0))
    with pytest.raises(AttributeError):
        o.lat_deg = 5.0  # type: ignore[misc]
    assert "_ecef" not in repr(o)
