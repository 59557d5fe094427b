"""Earth model and rotations against published constants and invariants."""

import math

import numpy as np
from hypothesis import given, settings, strategies as st

from redins.core import earth, rotations as rot


def test_wgs84_published_values():
    # normal gravity at equator and pole (NIMA TR8350.2 table 3.4)
    assert abs(earth.gravity(0.0, 0.0) - 9.7803253359) < 1e-9
    assert abs(earth.gravity(math.pi / 2, 0.0) - 9.8321849378) < 1e-9
    # radii: equator RN = a, RM = a(1−e²); pole RN = RM = a²/b
    rm, rn = earth.radii(0.0)
    assert abs(rn - 6378137.0) < 1e-6 and abs(rm - 6378137.0 * (1 - earth.E2)) < 1e-6
    rm, rn = earth.radii(math.pi / 2)
    assert abs(rn - 6378137.0**2 / earth.B) < 1e-6 and abs(rm - rn) < 1e-6
    # free-air gradient ≈ −3.086e-6 s⁻² near the surface at mid latitude
    grad = (earth.gravity(0.8, 1000.0) - earth.gravity(0.8, 0.0)) / 1000.0
    assert abs(grad + 3.086e-6) < 0.01e-6


def test_earth_and_transport_rates():
    lat = math.radians(48.0)
    w = earth.earth_rate_ned(lat)
    assert abs(np.linalg.norm(w) - 7.292115e-5) < 1e-15
    assert abs(math.atan2(-w[2], w[0]) - lat) < 1e-12
    # transport rate of an eastward flight at speed v is v/(RN+h) about north
    rm, rn = earth.radii(lat)
    wen = earth.transport_rate_ned(lat, 1000.0, 0.0, 40.0)
    assert abs(wen[0] - 40.0 / (rn + 1000.0)) < 1e-18
    assert abs(wen[2] + 40.0 * math.tan(lat) / (rn + 1000.0)) < 1e-18


def test_spherical_option():
    rm, rn = earth.radii(0.7, earth.SPHERE)
    assert rm == rn == earth.R_SPHERE
    assert abs(earth.gravity(0.7, 0.0, earth.SPHERE) - 9.80665) < 1e-12


angles = st.tuples(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))


@settings(max_examples=300, deadline=None)
@given(angles)
def test_euler_quat_dcm_roundtrip(e):
    q = rot.euler_to_quat(*e)
    assert abs(np.linalg.norm(q) - 1) < 1e-12
    c = rot.quat_to_dcm(q)
    assert np.allclose(c @ c.T, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(c) - 1) < 1e-12
    assert np.allclose(rot.quat_to_euler(q), e, atol=1e-9)
    assert np.allclose(rot.dcm_to_euler(c), e, atol=1e-9)
    assert np.allclose(rot.dcm_to_quat(c), rot.quat_normalize(q), atol=1e-12)
    v = np.array([0.3, -1.2, 2.0])
    assert np.allclose(rot.quat_rotate(q, v), c @ v, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.tuples(st.floats(-1.8, 1.8), st.floats(-1.8, 1.8), st.floats(-1.8, 1.8)))  # |φ| < π
def test_rotvec_roundtrip_and_composition(v):
    phi = np.array(v)
    q = rot.rotvec_to_quat(phi)
    assert np.allclose(rot.quat_to_rotvec(q), phi, atol=1e-10)
    # rotating by φ leaves φ itself unchanged
    assert np.allclose(rot.quat_rotate(q, phi), phi, atol=1e-12)
    # q ∘ q* = identity
    assert np.allclose(rot.quat_mul(q, rot.quat_conj(q)), [1, 0, 0, 0], atol=1e-14)


def test_euler_conventions_frd_ned():
    # heading 90°: body x (forward) points east
    q = rot.euler_to_quat(0.0, 0.0, math.pi / 2)
    assert np.allclose(rot.quat_rotate(q, np.array([1.0, 0, 0])), [0, 1, 0], atol=1e-15)
    # pitch +10° (nose up): body x has a negative down component
    q = rot.euler_to_quat(0.0, math.radians(10), 0.0)
    assert rot.quat_rotate(q, np.array([1.0, 0, 0]))[2] < 0
    # roll +10° (right wing down): body y has a positive down component
    q = rot.euler_to_quat(math.radians(10), 0.0, 0.0)
    assert rot.quat_rotate(q, np.array([0.0, 1, 0]))[2] > 0
    # a skew matrix is the cross product
    a, b = np.array([1.0, 2, 3]), np.array([-2.0, 0.5, 4])
    assert np.allclose(rot.skew(a) @ b, np.cross(a, b))
