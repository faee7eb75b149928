"""Frames: projections against pyproj and published values, rotation conventions, eq. (3),
eq. (6)-(7) and eq. (9)."""

from __future__ import annotations

import numpy as np
import pytest
from pyproj import Transformer
from scipy.linalg import expm

from agrinav.errors import InputError
from agrinav.frames import (
    antenna_to_origin,
    course_deg_to_heading_rad,
    enu_to_geodetic,
    euler_rate_matrix,
    forward_speed_to_enu,
    geodetic_to_enu,
    heading_rad_to_course_deg,
    level_from_tractor,
    mounting_matrix,
    origin_to_point,
    resolve_crs,
    rot_rpy,
    rot_x,
    rot_y,
    rot_z,
    rpy_from_matrix,
    utm_crs_for,
    wrap_angle,
)

# Helsinki, Vantaa-ish field, Lapland: (lat, lon, ellipsoidal height)
POINTS = np.array([[60.1699, 24.9384, 25.0], [60.32, 24.96, 40.0], [67.5, 26.3, 200.0]])


def test_utm_published_values():
    # on the central meridian of zone 35 (27 E): E = 500 km; N = 0.9996 x meridian arc
    e = geodetic_to_enu(0.0, 27.0, 0.0, "EPSG:32635")
    np.testing.assert_allclose(e[:2], [500000.0, 0.0], atol=1e-6)
    p = geodetic_to_enu(60.0, 27.0, 12.5, "EPSG:32635")
    np.testing.assert_allclose(p, [500000.0, 6651411.190, 12.5], atol=2e-3)


@pytest.mark.parametrize("crs", ["EPSG:32635", "EPSG:2393", "EPSG:3067"])
def test_projection_matches_pyproj_and_round_trips(crs):
    ref = Transformer.from_crs("EPSG:4979", crs, always_xy=True)
    e_ref, n_ref = ref.transform(POINTS[:, 1], POINTS[:, 0], POINTS[:, 2])[:2]
    enu = geodetic_to_enu(POINTS[:, 0], POINTS[:, 1], POINTS[:, 2], crs)
    np.testing.assert_allclose(enu[:, 0], e_ref, atol=1e-6)
    np.testing.assert_allclose(enu[:, 1], n_ref, atol=1e-6)
    np.testing.assert_allclose(enu[:, 2], POINTS[:, 2])  # ellipsoidal height passes through
    back = enu_to_geodetic(enu, crs)
    np.testing.assert_allclose(back[:, :2], POINTS[:, :2], atol=1e-9)
    np.testing.assert_allclose(back[:, 2], POINTS[:, 2], atol=1e-6)


def test_ykj_is_the_finnish_grid():
    # YKJ: Gauss-Krueger on 27 E with false easting 3500 km (plus the KKJ datum shift)
    p = geodetic_to_enu(60.0, 27.0, 0.0, "EPSG:2393")
    assert abs(p[0] - 3_500_000.0) < 300.0 and 6_650_000 < p[1] < 6_660_000
    helsinki = geodetic_to_enu(60.1699, 24.9384, 0.0, "EPSG:2393")
    np.testing.assert_allclose(helsinki[:2], [3385734.804, 6674920.372], atol=2e-3)


def test_crs_choice_and_errors():
    assert utm_crs_for(60.2, 24.9) == "EPSG:32635"
    assert utm_crs_for(-33.9, 18.4) == "EPSG:32734"
    assert utm_crs_for(51.5, -0.1) == "EPSG:32630"
    assert resolve_crs(None, 60.2, 24.9) == "EPSG:32635"
    assert resolve_crs("EPSG:2393", 0.0, 0.0) == "EPSG:2393"
    with pytest.raises(InputError, match="not a projected"):
        resolve_crs("EPSG:4326", 60.0, 25.0)
    with pytest.raises(InputError, match="unknown CRS"):
        geodetic_to_enu(60.0, 25.0, 0.0, "EPSG:123456789")
    with pytest.raises(InputError, match="non-finite"):
        utm_crs_for(float("nan"), 25.0)


def test_utm_zone_follows_the_grid_exceptions():
    # southern Norway: 3-12 E is zone 32 (the plain 6-degree rule says 31)
    assert utm_crs_for(60.5, 5.0) == "EPSG:32632"
    assert utm_crs_for(60.5, 2.9) == "EPSG:32631"
    # Svalbard: zones 31, 33, 35, 37 only
    assert utm_crs_for(78.2, 10.0) == "EPSG:32633"
    assert utm_crs_for(78.2, 8.9) == "EPSG:32631"
    assert utm_crs_for(78.2, 25.0) == "EPSG:32635"
    # zone edges and the antimeridian: the eastern zone, [west, east)
    assert utm_crs_for(10.0, 6.0) == "EPSG:32632"
    assert utm_crs_for(10.0, 180.0) == "EPSG:32601"
    assert utm_crs_for(-10.0, 179.99) == "EPSG:32760"
    with pytest.raises(InputError, match="84 N"):
        utm_crs_for(85.0, 0.0)


def test_rotation_conventions():
    x, y, z = np.eye(3)
    # heading CCW from East: yaw 90 deg points the tractor's x North
    np.testing.assert_allclose(rot_rpy(0.0, 0.0, np.pi / 2) @ x, y, atol=1e-15)
    # positive pitch tips the nose down (right-handed about y, which points left)
    np.testing.assert_allclose(rot_y(0.1) @ x, [np.cos(0.1), 0.0, -np.sin(0.1)])
    # positive roll lifts the left side
    np.testing.assert_allclose(rot_x(0.1) @ y, [0.0, np.cos(0.1), np.sin(0.1)])
    np.testing.assert_allclose(rot_z(0.1) @ x, [np.cos(0.1), np.sin(0.1), 0.0])
    # ZYX: R = Rz Ry Rx, and rpy_from_matrix inverts it
    r, p, yw = 0.2, -0.3, 2.5
    R = rot_rpy(r, p, yw)
    np.testing.assert_allclose(R, rot_z(yw) @ rot_y(p) @ rot_x(r))
    np.testing.assert_allclose(rpy_from_matrix(R), [r, p, yw], atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(level_from_tractor(r, p), rot_z(-yw) @ R, atol=1e-15)
    # vectorized over a sample axis
    a = np.array([0.1, 0.2, 0.3])
    assert rot_rpy(a, a, a).shape == (3, 3, 3)
    np.testing.assert_allclose(rot_rpy(a, a, a)[1], rot_rpy(0.2, 0.2, 0.2))


def test_mounting_matrix_maps_case_to_tractor():
    m = mounting_matrix((0.0, 0.0, np.pi / 2))  # case x points left in the tractor
    np.testing.assert_allclose(m @ np.array([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)


def test_course_conversions():
    np.testing.assert_allclose(course_deg_to_heading_rad([0.0, 90.0, 180.0, 45.0, 359.0]),
                               [np.pi / 2, 0.0, -np.pi / 2, np.pi / 4, np.deg2rad(91.0)],
                               atol=1e-12)
    assert course_deg_to_heading_rad(270.0) == pytest.approx(-np.pi)  # wrapped to [-pi, pi)
    c = np.array([0.0, 10.0, 90.0, 200.0, 359.5])
    np.testing.assert_allclose(heading_rad_to_course_deg(course_deg_to_heading_rad(c)), c,
                               atol=1e-9)
    assert wrap_angle(3 * np.pi) == pytest.approx(-np.pi)
    assert wrap_angle(-0.5) == pytest.approx(-0.5)


def test_eq3_lever_arm_by_hand_and_inverse():
    lever = np.array([1.0, 0.5, 3.0])
    # heading North, level: antenna 1 m ahead (North) and 0.5 m left (West), 3 m up
    origin = antenna_to_origin(np.array([100.0, 200.0, 33.0]), 0.0, 0.0, np.pi / 2, lever)
    np.testing.assert_allclose(origin, [100.5, 199.0, 30.0], atol=1e-12)
    # tilted and vectorized: inverse of origin_to_point
    rng = np.random.default_rng(3)
    n = 50
    p = rng.normal(0, 100, (n, 3))
    r, pt, yw = rng.uniform(-0.2, 0.2, n), rng.uniform(-0.2, 0.2, n), rng.uniform(-3, 3, n)
    ant = origin_to_point(p, r, pt, yw, lever)
    np.testing.assert_allclose(antenna_to_origin(ant, r, pt, yw, lever), p, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(ant - p, axis=1), np.linalg.norm(lever))
    # a 0.1 rad roll moves the 3 m high antenna 0.3 m sideways (to the right of the tractor)
    a = origin_to_point(np.zeros(3), 0.1, 0.0, 0.0, np.array([0.0, 0.0, 3.0]))
    np.testing.assert_allclose(a, [0.0, -3 * np.sin(0.1), 3 * np.cos(0.1)], atol=1e-12)


def test_eq6_7_forward_speed_components():
    v = forward_speed_to_enu(np.array([2.0, -1.0]), np.zeros(2), np.array([0.0, 0.1]),
                             np.array([np.pi / 2, 0.0]))
    np.testing.assert_allclose(v, [[0.0, 2.0, 0.0],
                                   [-np.cos(0.1), 0.0, np.sin(0.1)]], atol=1e-12)


def test_eq9_euler_rate_matrix_against_numerical_attitude_derivative():
    rng = np.random.default_rng(7)
    h = 1e-6
    for _ in range(20):
        rpy = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.6, 0.6), rng.uniform(-3, 3)])
        w = rng.normal(0, 0.5, 3)
        wx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        R = rot_rpy(*rpy)
        # body rates: dR/dt = R [w]x
        d = (rpy_from_matrix(R @ expm(wx * h)) - rpy_from_matrix(R @ expm(-wx * h))) / (2 * h)
        np.testing.assert_allclose(euler_rate_matrix(rpy[0], rpy[1]) @ w, d, atol=1e-7)
    e = euler_rate_matrix(np.zeros(4), np.zeros(4))
    np.testing.assert_allclose(e, np.broadcast_to(np.eye(3), (4, 3, 3)))


def test_level_from_tractor_is_the_matrix_product_bit_for_bit():
    """The entry-by-entry form is Ry(pitch) @ Rx(roll) exactly (zeros' signs too), so the
    magnetometer heading and its fit are unchanged by it; scalars broadcast like arrays."""
    rng = np.random.default_rng(7)
    roll, pitch = rng.normal(scale=1.5, size=(2, 5000))
    roll[:40], pitch[40:80], roll[80:120], pitch[120:160] = 0.0, 0.0, -0.0, -0.0
    roll[160:180], pitch[180:200] = np.pi, np.pi / 2
    for r, p in ((roll, pitch), (0.3, -0.2), (-0.0, 0.0), (0.1, np.array([0.2, -0.0]))):
        want = rot_y(p) @ rot_x(r)
        got = level_from_tractor(r, p)
        assert got.shape == want.shape
        assert np.array_equal(got, want)
        assert np.array_equal(np.signbit(got), np.signbit(want))


def test_the_band_zone_is_pyprojs_lookup_inside_the_bands():
    """The arithmetic zone (inside UTM's latitudes, off the edges) equals pyproj's lookup
    of EPSG's areas of use; edges and the latitude limits are left to the lookup."""
    from agrinav.frames import _utm_band_zone, _utm_zone_from_pyproj

    rng = np.random.default_rng(3)
    points = list(zip(rng.uniform(-79.99, 83.99, 20), rng.uniform(-180.0, 180.0, 20),
                      strict=True)) + [(60.2, 24.9), (0.0, 3.0), (-0.001, 5.999), (83.9, -179.9)]
    for lat, lon in points:
        assert _utm_band_zone(float(lat), float(lon)) == \
            _utm_zone_from_pyproj(float(lat), float(lon)), (lat, lon)
    assert _utm_band_zone(10.0, 6.0) is None and _utm_band_zone(84.0, 3.0) is None
    assert _utm_band_zone(-80.0, 3.0) is None

