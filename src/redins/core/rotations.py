"""Rotations: quaternions (scalar first [w, x, y, z], q_b→n rotating body vectors into
NED), direction cosine matrices (C_b→n), ZYX Euler angles (roll γ, pitch θ, heading ψ,
radians) and rotation vectors (rad).

Scalar kernels are numba-compiled for the hot loops; ``*_array`` versions map them over
rows of arrays for the edges (files, reports, truth generation).
"""

from __future__ import annotations

import math

import numpy as np
from redins._jit import njit


@njit(cache=True)
def skew(v):
    """Cross-product matrix [v×]."""
    m = np.zeros((3, 3))
    m[0, 1] = -v[2]
    m[0, 2] = v[1]
    m[1, 0] = v[2]
    m[1, 2] = -v[0]
    m[2, 0] = -v[1]
    m[2, 1] = v[0]
    return m


@njit(cache=True)
def quat_mul(p, q):
    """Hamilton product p∘q."""
    out = np.empty(4)
    out[0] = p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3]
    out[1] = p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2]
    out[2] = p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1]
    out[3] = p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0]
    return out


@njit(cache=True)
def quat_conj(q):
    """Conjugate (inverse of a unit quaternion)."""
    out = np.empty(4)
    out[0] = q[0]
    out[1] = -q[1]
    out[2] = -q[2]
    out[3] = -q[3]
    return out


@njit(cache=True)
def quat_normalize(q):
    """Unit quaternion with non-negative scalar part (a unique representative)."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    s = 1.0 / n if q[0] >= 0.0 else -1.0 / n
    out = np.empty(4)
    for i in range(4):
        out[i] = q[i] * s
    return out


@njit(cache=True)
def quat_to_dcm(q):
    """C_b→n from q_b→n (v_n = C v_b)."""
    c = np.empty((3, 3))
    quat_to_dcm_into(q[0], q[1], q[2], q[3], c)
    return c


@njit(cache=True)
def quat_to_dcm_into(w, x, y, z, c):
    """C_b→n of the unit quaternion (w, x, y, z) written into c (3,3): no allocation, for
    the filters' inner loops."""
    c[0, 0] = w * w + x * x - y * y - z * z
    c[0, 1] = 2.0 * (x * y - w * z)
    c[0, 2] = 2.0 * (x * z + w * y)
    c[1, 0] = 2.0 * (x * y + w * z)
    c[1, 1] = w * w - x * x + y * y - z * z
    c[1, 2] = 2.0 * (y * z - w * x)
    c[2, 0] = 2.0 * (x * z - w * y)
    c[2, 1] = 2.0 * (y * z + w * x)
    c[2, 2] = w * w - x * x - y * y + z * z


@njit(cache=True)
def dcm_to_quat(c):
    """q_b→n from C_b→n (Shepperd's method, numerically safe for every attitude)."""
    tr = c[0, 0] + c[1, 1] + c[2, 2]
    q = np.empty(4)
    if tr > c[0, 0] and tr > c[1, 1] and tr > c[2, 2]:
        s = 2.0 * math.sqrt(1.0 + tr)
        q[0] = 0.25 * s
        q[1] = (c[2, 1] - c[1, 2]) / s
        q[2] = (c[0, 2] - c[2, 0]) / s
        q[3] = (c[1, 0] - c[0, 1]) / s
    elif c[0, 0] > c[1, 1] and c[0, 0] > c[2, 2]:
        s = 2.0 * math.sqrt(1.0 + c[0, 0] - c[1, 1] - c[2, 2])
        q[0] = (c[2, 1] - c[1, 2]) / s
        q[1] = 0.25 * s
        q[2] = (c[0, 1] + c[1, 0]) / s
        q[3] = (c[0, 2] + c[2, 0]) / s
    elif c[1, 1] > c[2, 2]:
        s = 2.0 * math.sqrt(1.0 - c[0, 0] + c[1, 1] - c[2, 2])
        q[0] = (c[0, 2] - c[2, 0]) / s
        q[1] = (c[0, 1] + c[1, 0]) / s
        q[2] = 0.25 * s
        q[3] = (c[1, 2] + c[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 - c[0, 0] - c[1, 1] + c[2, 2])
        q[0] = (c[1, 0] - c[0, 1]) / s
        q[1] = (c[0, 2] + c[2, 0]) / s
        q[2] = (c[1, 2] + c[2, 1]) / s
        q[3] = 0.25 * s
    return quat_normalize(q)


@njit(cache=True)
def euler_to_quat(roll, pitch, heading):
    """q_b→n from ZYX Euler angles (heading about down, pitch about east', roll about x)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    ch, sh = math.cos(0.5 * heading), math.sin(0.5 * heading)
    q = np.empty(4)
    q[0] = ch * cp * cr + sh * sp * sr
    q[1] = ch * cp * sr - sh * sp * cr
    q[2] = ch * sp * cr + sh * cp * sr
    q[3] = sh * cp * cr - ch * sp * sr
    return q


@njit(cache=True)
def quat_to_euler(q):
    """(roll, pitch, heading) in rad from q_b→n; heading in (-π, π]."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    s = min(1.0, max(-1.0, s))
    pitch = math.asin(s)
    heading = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, heading


@njit(cache=True)
def rotvec_to_quat(phi):
    """Quaternion of the rotation by |φ| about φ/|φ| (exact, series near zero)."""
    a2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    q = np.empty(4)
    if a2 < 1e-12:
        # Taylor series of cos(a/2) and sin(a/2)/a to 4th order: exact in double here.
        q[0] = 1.0 - a2 / 8.0 + a2 * a2 / 384.0
        s = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0
    else:
        a = math.sqrt(a2)
        q[0] = math.cos(0.5 * a)
        s = math.sin(0.5 * a) / a
    q[1] = s * phi[0]
    q[2] = s * phi[1]
    q[3] = s * phi[2]
    return q


@njit(cache=True)
def quat_to_rotvec(q):
    """Rotation vector (rad) of a unit quaternion, angle in [0, π]."""
    qq = quat_normalize(q)
    v = math.sqrt(qq[1] * qq[1] + qq[2] * qq[2] + qq[3] * qq[3])
    out = np.empty(3)
    if v < 1e-12:
        k = 2.0 / qq[0]
    else:
        k = 2.0 * math.atan2(v, qq[0]) / v
    out[0] = k * qq[1]
    out[1] = k * qq[2]
    out[2] = k * qq[3]
    return out


@njit(cache=True)
def quat_rotate(q, v):
    """C(q)·v for a unit quaternion (body → NED for q_b→n)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    # v + 2w (u×v) + 2 u×(u×v), u = vector part
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    out = np.empty(3)
    out[0] = v[0] + w * tx + (y * tz - z * ty)
    out[1] = v[1] + w * ty + (z * tx - x * tz)
    out[2] = v[2] + w * tz + (x * ty - y * tx)
    return out


@njit(cache=True)
def euler_to_dcm(roll, pitch, heading):
    """C_b→n from ZYX Euler angles."""
    return quat_to_dcm(euler_to_quat(roll, pitch, heading))


@njit(cache=True)
def dcm_to_euler(c):
    """(roll, pitch, heading) from C_b→n."""
    roll = math.atan2(c[2, 1], c[2, 2])
    pitch = -math.asin(min(1.0, max(-1.0, c[2, 0])))
    heading = math.atan2(c[1, 0], c[0, 0])
    return roll, pitch, heading


# ---- array versions (rows) ---------------------------------------------------------


@njit(cache=True)
def euler_to_quat_array(roll, pitch, heading):
    """(m,4) quaternions from (m,) Euler angles, rad."""
    m = roll.shape[0]
    out = np.empty((m, 4))
    for i in range(m):
        out[i] = euler_to_quat(roll[i], pitch[i], heading[i])
    return out


@njit(cache=True)
def quat_to_euler_array(q):
    """(m,3) [roll, pitch, heading] in rad from (m,4) quaternions."""
    m = q.shape[0]
    out = np.empty((m, 3))
    for i in range(m):
        r, p, h = quat_to_euler(q[i])
        out[i, 0] = r
        out[i, 1] = p
        out[i, 2] = h
    return out


@njit(cache=True)
def quat_mul_array(p, q):
    """Row-wise p∘q for (m,4) arrays."""
    m = p.shape[0]
    out = np.empty((m, 4))
    for i in range(m):
        out[i] = quat_mul(p[i], q[i])
    return out


@njit(cache=True)
def quat_rotate_array(q, v):
    """Row-wise C(q_i)·v_i for (m,4) and (m,3) arrays."""
    m = q.shape[0]
    out = np.empty((m, 3))
    for i in range(m):
        out[i] = quat_rotate(q[i], v[i])
    return out


@njit(cache=True)
def attitude_error_array(q_est, q_true):
    """Small-angle attitude error φ (rad, NED) with C_est = (I − [φ×]) C_true, per row.

    φ is the rotation vector of q_true∘q_est⁻¹ expressed in NED; its norm is the
    total attitude error angle.
    """
    m = q_est.shape[0]
    out = np.empty((m, 3))
    for i in range(m):
        dq = quat_mul(q_true[i], quat_conj(q_est[i]))
        out[i] = quat_to_rotvec(dq)
    return out


def quat_to_dcm_array(q):
    """C_b→n (…,3,3) from quaternions q_b→n (…,4), normalised here (vectorised numpy)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    c = np.empty(q.shape[:-1] + (3, 3))
    c[..., 0, 0] = 1 - 2 * (y * y + z * z)
    c[..., 0, 1] = 2 * (x * y - w * z)
    c[..., 0, 2] = 2 * (x * z + w * y)
    c[..., 1, 0] = 2 * (x * y + w * z)
    c[..., 1, 1] = 1 - 2 * (x * x + z * z)
    c[..., 1, 2] = 2 * (y * z - w * x)
    c[..., 2, 0] = 2 * (x * z - w * y)
    c[..., 2, 1] = 2 * (y * z + w * x)
    c[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return c


def wrap_pi(a):
    """Wrap angles (rad) to (-π, π]."""
    return np.pi - np.mod(np.pi - np.asarray(a), 2.0 * np.pi)


def heading_deg_0_360(h_rad):
    """Heading for output: degrees in [0, 360)."""
    return np.mod(np.degrees(h_rad), 360.0)
