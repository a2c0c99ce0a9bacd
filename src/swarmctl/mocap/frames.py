"""Motive (OptiTrack) world frame ↔ PX4 local NED, for positions and orientations.

Convention of the room (see docs/mocap.md for the table and picture):

* Motive **+X points North** (rotated by ``yaw_offset_rad`` about Down if the room's +X is not
  North: then +X points at heading ``yaw_offset_rad``, positive from North towards East).
* ``up_axis="y"`` (Motive's default, right-handed X, Y-up, Z)::

      North = +X,  East = +Z,  Down = −Y

* ``up_axis="z"`` (right-handed X, Y, Z-up)::

      North = +X,  East = −Y,  Down = −Z

Both maps are proper rotations (det = +1), never reflections.

Body frames: a Motive rigid body's local axes coincide with Motive's world axes when the body
was created. We assume the drone was created in Motive **facing Motive +X, level, upright**;
its Motive-local axes then map to body FRD (Forward, Right, Down) by the same axis map as the
world (without the yaw offset). So, with ``A = Rz(yaw_offset) · M`` (world) and ``B = M``
(body), the NED attitude is ``R_ned_frd = A · R_motive · Bᵀ``.

Quaternions: Motive streams ``(qx, qy, qz, qw)``; PX4/MAVSDK use ``(w, x, y, z)``. All
quaternions here are Hamilton, body→world (they rotate body vectors into the world frame).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

UpAxis = Literal["y", "z"]

# Rows: NED axis expressed in Motive coordinates (so p_ned = M @ p_motive).
_AXIS_MAPS: dict[str, np.ndarray] = {
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    "z": np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]),
}


@dataclass(frozen=True, slots=True)
class MocapFrameConfig:
    """How the Motive world frame sits in the room.

    Attributes
    ----------
    up_axis : {"y", "z"}
        Motive's up axis setting (Motive default "y").
    yaw_offset_rad : float
        Heading of Motive +X measured from North towards East [rad] (0: +X is North).
    """

    up_axis: UpAxis = "y"
    yaw_offset_rad: float = 0.0

    def __post_init__(self) -> None:
        if self.up_axis not in _AXIS_MAPS:
            raise ValueError(f"up_axis must be 'y' or 'z', got {self.up_axis!r}")
        if not math.isfinite(self.yaw_offset_rad):
            raise ValueError("yaw_offset_rad must be finite")


@dataclass(frozen=True, slots=True)
class NedPose:
    """A pose in PX4 local NED.

    Attributes
    ----------
    position_ned_m : numpy.ndarray, shape (3,)
        Position (north, east, down) [m].
    quaternion_wxyz : numpy.ndarray, shape (4,)
        Attitude of body FRD in NED, (w, x, y, z), unit norm, w >= 0.
    """

    position_ned_m: np.ndarray
    quaternion_wxyz: np.ndarray


# ---------------------------------------------------------------------------------------------
# Rotation primitives (Hamilton quaternions, (w, x, y, z))
# ---------------------------------------------------------------------------------------------
def normalize_quaternion(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternion with w >= 0 (the same rotation).

    Raises
    ------
    ValueError
        Norm zero or not finite.
    """
    q = np.asarray(q_wxyz, dtype=float).reshape(4)
    n = math.sqrt(float(q @ q))  # what np.linalg.norm computes for a vector, without its overhead
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"not a rotation quaternion: {q}")
    q = q / n
    return -q if q[0] < 0 else q


def quaternion_multiply(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` (rotation ``b`` first, then ``a``), shape (4,)."""
    aw, ax, ay, az = (float(c) for c in a_wxyz)
    bw, bx, by, bz = (float(c) for c in b_wxyz)
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quaternion_conjugate(q_wxyz: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse rotation for a unit quaternion), shape (4,)."""
    w, x, y, z = (float(c) for c in q_wxyz)
    return np.array([w, -x, -y, -z])


def quaternion_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix, shape (3, 3), of a (w, x, y, z) quaternion (normalized first)."""
    w, x, y, z = normalize_quaternion(q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """(w, x, y, z) unit quaternion, w >= 0, of a proper rotation matrix, shape (3, 3).

    Raises
    ------
    ValueError
        ``r`` is not a rotation (det not +1 or not orthonormal within 1e-6).
    """
    r = np.asarray(r, dtype=float).reshape(3, 3)
    if abs(np.linalg.det(r) - 1.0) > 1e-6 or not np.allclose(r @ r.T, np.eye(3), atol=1e-6):
        raise ValueError("not a proper rotation matrix (reflection or non-orthonormal)")
    tr = np.trace(r)
    # Shepperd: pick the largest of w, x, y, z to divide by.
    if tr > max(r[0, 0], r[1, 1], r[2, 2]):
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] >= r[1, 1] and r[0, 0] >= r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] >= r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    return normalize_quaternion(np.array(q))


def euler_to_quaternion(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """(w, x, y, z) of aerospace Z-Y-X Euler angles (yaw, then pitch, then roll) [rad]."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return normalize_quaternion(
        np.array(
            [
                cr * cp * cy + sr * sp * sy,
                sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy,
                cr * cp * sy - sr * sp * cy,
            ]
        )
    )


def quaternion_to_euler(q_wxyz: np.ndarray) -> tuple[float, float, float]:
    """Aerospace Z-Y-X Euler angles ``(roll, pitch, yaw)`` [rad] of a (w, x, y, z) quaternion.

    Roll and yaw in (−π, π], pitch in [−π/2, π/2].
    """
    r = quaternion_to_matrix(q_wxyz)
    roll = math.atan2(r[2, 1], r[2, 2])
    pitch = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    yaw = math.atan2(r[1, 0], r[0, 0])
    return roll, pitch, yaw


def _rz(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------------------------
# Frame maps
# ---------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=32)
def _frame_maps(config: MocapFrameConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cached ``(A, B, q_A, q_B)`` for a config (arrays are read-only)."""
    a = _rz(config.yaw_offset_rad) @ _AXIS_MAPS[config.up_axis]
    b = _AXIS_MAPS[config.up_axis].copy()
    qa, qb = matrix_to_quaternion(a), matrix_to_quaternion(b)
    for arr in (a, b, qa, qb):
        arr.flags.writeable = False
    return a, b, qa, qb


def body_axis_map(config: MocapFrameConfig) -> np.ndarray:
    """``B``, shape (3, 3): body FRD coordinates from Motive rigid-body-local coordinates."""
    return _frame_maps(config)[1].copy()


def motive_to_ned_matrix(config: MocapFrameConfig) -> np.ndarray:
    """``A``, shape (3, 3), det +1: ``p_ned = A @ p_motive``."""
    return _frame_maps(config)[0].copy()


def position_motive_to_ned(position_motive_m: np.ndarray, config: MocapFrameConfig) -> np.ndarray:
    """Motive position (x, y, z) [m] → NED (north, east, down) [m], shape (3,)."""
    return _frame_maps(config)[0] @ np.asarray(position_motive_m, dtype=float).reshape(3)


def position_ned_to_motive(position_ned_m: np.ndarray, config: MocapFrameConfig) -> np.ndarray:
    """NED (north, east, down) [m] → Motive position (x, y, z) [m], shape (3,)."""
    return _frame_maps(config)[0].T @ np.asarray(position_ned_m, dtype=float).reshape(3)


def quaternion_motive_to_ned(quaternion_motive_xyzw: np.ndarray, config: MocapFrameConfig) -> np.ndarray:
    """Motive rigid-body quaternion (qx, qy, qz, qw) → body-FRD-in-NED (w, x, y, z).

    Computes ``q_A ⊗ q_motive ⊗ q_B*`` (the quaternion form of ``A · R · Bᵀ``). The input
    need not be normalized; it is normalized first. Output: unit norm, w >= 0.

    Raises
    ------
    ValueError
        Zero or non-finite quaternion.
    """
    qx, qy, qz, qw = (float(c) for c in quaternion_motive_xyzw)
    q_m = normalize_quaternion(np.array([qw, qx, qy, qz]))
    _, _, qa, qb = _frame_maps(config)
    return normalize_quaternion(quaternion_multiply(quaternion_multiply(qa, q_m), quaternion_conjugate(qb)))


def quaternion_ned_to_motive(quaternion_ned_wxyz: np.ndarray, config: MocapFrameConfig) -> np.ndarray:
    """Inverse of :func:`quaternion_motive_to_ned`: (w, x, y, z) NED → Motive (qx, qy, qz, qw)."""
    q_ned = normalize_quaternion(quaternion_ned_wxyz)
    _, _, qa, qb = _frame_maps(config)
    w, x, y, z = normalize_quaternion(quaternion_multiply(quaternion_multiply(quaternion_conjugate(qa), q_ned), qb))
    return np.array([x, y, z, w])


def pose_motive_to_ned(
    position_motive_m: np.ndarray, quaternion_motive_xyzw: np.ndarray, config: MocapFrameConfig
) -> NedPose:
    """Motive pose → :class:`NedPose` (position NED [m], attitude (w, x, y, z))."""
    return NedPose(
        position_ned_m=position_motive_to_ned(position_motive_m, config),
        quaternion_wxyz=quaternion_motive_to_ned(quaternion_motive_xyzw, config),
    )


def pose_ned_to_motive(
    position_ned_m: np.ndarray, quaternion_ned_wxyz: np.ndarray, config: MocapFrameConfig
) -> tuple[np.ndarray, np.ndarray]:
    """NED pose → Motive ``(position_m (3,), quaternion_xyzw (4,))``; inverse of the above."""
    return (
        position_ned_to_motive(position_ned_m, config),
        quaternion_ned_to_motive(quaternion_ned_wxyz, config),
    )
