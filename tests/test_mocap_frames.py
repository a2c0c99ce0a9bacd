"""Motive ↔ NED frame conversion: every axis, both up-axis settings, rotations, handedness."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmctl.mocap import frames
from swarmctl.mocap.frames import MocapFrameConfig

Y_UP = MocapFrameConfig("y")
Z_UP = MocapFrameConfig("z")
N, E, D = np.eye(3)

# The room's convention (docs/mocap.md): Motive +X = North.
#   Y-up: +X → North, +Y → Up (= −Down), +Z → East
#   Z-up: +X → North, +Y → West (= −East), +Z → Up (= −Down)
AXIS_CASES = [
    (Y_UP, (1, 0, 0), N),
    (Y_UP, (0, 1, 0), -D),
    (Y_UP, (0, 0, 1), E),
    (Z_UP, (1, 0, 0), N),
    (Z_UP, (0, 1, 0), -E),
    (Z_UP, (0, 0, 1), -D),
]


def motive_quat_xyzw(axis_motive, angle_rad):
    """Motive quaternion (qx, qy, qz, qw) of a rotation about a Motive axis."""
    a = np.asarray(axis_motive, float)
    s = math.sin(angle_rad / 2)
    return np.array([*(s * a), math.cos(angle_rad / 2)])


def q_equal(q1, q2):
    q1, q2 = np.asarray(q1), np.asarray(q2)
    return np.allclose(q1, q2, atol=1e-9) or np.allclose(q1, -q2, atol=1e-9)


@pytest.mark.parametrize(("cfg", "motive", "ned"), AXIS_CASES)
def test_unit_move_along_each_motive_axis(cfg, motive, ned):
    np.testing.assert_allclose(frames.position_motive_to_ned(motive, cfg), ned, atol=1e-12)
    np.testing.assert_allclose(frames.position_ned_to_motive(ned, cfg), motive, atol=1e-12)


@pytest.mark.parametrize("cfg", [Y_UP, Z_UP])
def test_hovering_at_one_metre_is_negative_down(cfg):
    up_motive = (0, 1.0, 0) if cfg.up_axis == "y" else (0, 0, 1.0)
    p = frames.position_motive_to_ned(up_motive, cfg)
    assert p[2] == pytest.approx(-1.0)


@pytest.mark.parametrize("cfg", [Y_UP, Z_UP, MocapFrameConfig("y", 0.7), MocapFrameConfig("z", -2)])
def test_maps_are_proper_rotations(cfg):
    a = frames.motive_to_ned_matrix(cfg)
    assert np.linalg.det(a) == pytest.approx(1.0)
    np.testing.assert_allclose(a @ a.T, np.eye(3), atol=1e-12)
    b = frames.body_axis_map(cfg)
    assert np.linalg.det(b) == pytest.approx(1.0)


@pytest.mark.parametrize("cfg", [Y_UP, Z_UP])
def test_handedness_cross_product_preserved(cfg):
    # Right-handed in Motive → right-handed in NED: f(x) × f(y) = f(x × y).
    x, y = np.array([0.3, -1.2, 0.5]), np.array([1.0, 0.4, -0.7])
    fx, fy = frames.position_motive_to_ned(x, cfg), frames.position_motive_to_ned(y, cfg)
    np.testing.assert_allclose(np.cross(fx, fy), frames.position_motive_to_ned(np.cross(x, y), cfg))


@pytest.mark.parametrize("cfg", [Y_UP, Z_UP])
def test_identity_is_level_facing_north(cfg):
    q = frames.quaternion_motive_to_ned((0, 0, 0, 1), cfg)
    assert q_equal(q, (1, 0, 0, 0))
    assert frames.quaternion_to_euler(q) == pytest.approx((0, 0, 0), abs=1e-12)


def up_axis(cfg):
    return (0, 1, 0) if cfg.up_axis == "y" else (0, 0, 1)


def east_axis_motive(cfg):
    return (0, 0, 1) if cfg.up_axis == "y" else (0, -1, 0)


@pytest.mark.parametrize("cfg", [Y_UP, Z_UP])
def test_yaw_90_about_up_turns_nose_to_west(cfg):
    # +90° about Motive's up axis (counter-clockwise seen from above) turns the nose from
    # North to West: NED yaw −90°.
    q = frames.quaternion_motive_to_ned(motive_quat_xyzw(up_axis(cfg), math.pi / 2), cfg)
    roll, pitch, yaw = frames.quaternion_to_euler(q)
    assert (roll, pitch) == pytest.approx((0, 0), abs=1e-9)
    assert yaw == pytest.approx(-math.pi / 2)
    nose = frames.quaternion_to_matrix(q) @ np.array([1.0, 0, 0])
    np.testing.assert_allclose(nose, -E, atol=1e-12)


@pytest.mark.parametrize("cfg", [Y_UP, Z_UP])
def test_pitch_nose_up(cfg):
    # Rotating about the body's right-hand axis (East when facing North) by +30°
    # in the right-hand sense lifts the nose: NED pitch +30°.
    # In Motive, "East" is +Z (Y-up) or −Y (Z-up); +30° about East raises the nose (N→Up).
    q = frames.quaternion_motive_to_ned(motive_quat_xyzw(east_axis_motive(cfg), math.radians(30)), cfg)
    roll, pitch, yaw = frames.quaternion_to_euler(q)
    assert pitch == pytest.approx(math.radians(30))
    assert (roll, yaw) == pytest.approx((0, 0), abs=1e-9)
    nose = frames.quaternion_to_matrix(q) @ np.array([1.0, 0, 0])
    assert nose[2] < 0  # nose points up = negative Down


@pytest.mark.parametrize("cfg", [Y_UP, Z_UP])
def test_roll_right_wing_down(cfg):
    # +20° about Motive +X (North) = right wing down = NED roll +20°.
    q = frames.quaternion_motive_to_ned(motive_quat_xyzw((1, 0, 0), math.radians(20)), cfg)
    roll, pitch, yaw = frames.quaternion_to_euler(q)
    assert roll == pytest.approx(math.radians(20))
    assert (pitch, yaw) == pytest.approx((0, 0), abs=1e-9)
    right_wing = frames.quaternion_to_matrix(q) @ np.array([0, 1.0, 0])
    assert right_wing[2] > 0  # right wing points down


@pytest.mark.parametrize("cfg", [Y_UP, Z_UP])
def test_compound_rotation_round_trip_through_motive(cfg):
    rpy = (math.radians(10), math.radians(-25), math.radians(135))
    q_ned = frames.euler_to_quaternion(*rpy)
    p_m, q_m = frames.pose_ned_to_motive([1.0, 2.0, -1.5], q_ned, cfg)
    pose = frames.pose_motive_to_ned(p_m, q_m, cfg)
    np.testing.assert_allclose(pose.position_ned_m, [1.0, 2.0, -1.5], atol=1e-12)
    assert q_equal(pose.quaternion_wxyz, q_ned)
    assert frames.quaternion_to_euler(pose.quaternion_wxyz) == pytest.approx(rpy)


def test_compound_rotation_matches_composition_in_motive():
    # Yaw 90° (about Motive up, nose → West), then pitch +30° about the body's right axis.
    # In Motive Y-up after the yaw, body right (initially +Z = East) points North (+X).
    q_yaw = motive_quat_xyzw((0, 1, 0), math.pi / 2)
    q_pitch_body = motive_quat_xyzw((0, 0, 1), math.radians(30))  # about body +Z (right)
    # Motive quaternion composition: world_from_body = q_yaw ⊗ q_pitch_body (xyzw → wxyz).
    a = np.array([q_yaw[3], *q_yaw[:3]])
    b = np.array([q_pitch_body[3], *q_pitch_body[:3]])
    r = frames.quaternion_to_matrix(a) @ frames.quaternion_to_matrix(b)
    w, x, y, z = frames.matrix_to_quaternion(r)
    q = frames.quaternion_motive_to_ned((x, y, z, w), Y_UP)
    roll, pitch, yaw = frames.quaternion_to_euler(q)
    assert yaw == pytest.approx(-math.pi / 2)
    assert pitch == pytest.approx(math.radians(30))
    assert roll == pytest.approx(0, abs=1e-9)


def test_yaw_offset_rotates_heading_and_position():
    cfg = MocapFrameConfig("y", math.radians(90))  # Motive +X points East
    np.testing.assert_allclose(frames.position_motive_to_ned((1, 0, 0), cfg), E, atol=1e-12)
    np.testing.assert_allclose(frames.position_motive_to_ned((0, 0, 1), cfg), -N, atol=1e-12)
    np.testing.assert_allclose(frames.position_motive_to_ned((0, 1, 0), cfg), -D, atol=1e-12)
    # A body at identity in Motive faces Motive +X = East: yaw +90°.
    q = frames.quaternion_motive_to_ned((0, 0, 0, 1), cfg)
    assert frames.quaternion_to_euler(q)[2] == pytest.approx(math.pi / 2)


def test_quaternion_normalization_and_sign():
    q = frames.quaternion_motive_to_ned((0, 0, 0, 5.0), Y_UP)  # unnormalized input
    assert q_equal(q, (1, 0, 0, 0))
    q = frames.quaternion_motive_to_ned(-motive_quat_xyzw((0, 1, 0), 0.4) * 3, Y_UP)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    assert q[0] >= 0
    with pytest.raises(ValueError):
        frames.quaternion_motive_to_ned((0, 0, 0, 0), Y_UP)
    with pytest.raises(ValueError):
        frames.quaternion_motive_to_ned((math.nan, 0, 0, 1), Y_UP)


def test_reflection_is_rejected():
    with pytest.raises(ValueError, match="proper rotation"):
        frames.matrix_to_quaternion(np.diag([1.0, 1.0, -1.0]))


def test_bad_config():
    with pytest.raises(ValueError):
        MocapFrameConfig("x")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        MocapFrameConfig("y", math.inf)


unit = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(unit, unit, unit, unit).filter(lambda q: sum(c * c for c in q) > 1e-3),
    st.sampled_from(["y", "z"]),
    st.floats(-math.pi, math.pi),
)
def test_round_trip_any_orientation(q, up, yaw_offset):
    cfg = MocapFrameConfig(up, yaw_offset)
    q_ned = frames.quaternion_motive_to_ned(q, cfg)
    assert np.linalg.norm(q_ned) == pytest.approx(1.0)
    r = frames.quaternion_to_matrix(q_ned)
    assert np.linalg.det(r) == pytest.approx(1.0)
    q_back = frames.quaternion_ned_to_motive(q_ned, cfg)
    q_in = np.asarray(q) / np.linalg.norm(q)
    assert q_equal(q_back, q_in)
    # Euler round trip (away from gimbal lock)
    roll, pitch, yaw = frames.quaternion_to_euler(q_ned)
    if abs(abs(pitch) - math.pi / 2) > 1e-3:
        assert q_equal(frames.euler_to_quaternion(roll, pitch, yaw), q_ned)


# ----------------------------------------------------------------------------- primitives by hand
S = math.sqrt(0.5)


def _axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def test_hamilton_product_rules_by_hand():
    one, i, j, k = (np.eye(4)[n] for n in range(4))
    mul = frames.quaternion_multiply
    np.testing.assert_array_equal(mul(i, j), k)
    np.testing.assert_array_equal(mul(j, k), i)
    np.testing.assert_array_equal(mul(k, i), j)
    np.testing.assert_array_equal(mul(j, i), -k)
    np.testing.assert_array_equal(mul(i, i), -one)
    np.testing.assert_array_equal(mul(one, k), k)
    a, b = np.array([1.0, 2.0, 3.0, 4.0]), np.array([5.0, 6.0, 7.0, 8.0])
    np.testing.assert_array_equal(mul(a, b), [1 * 5 - 2 * 6 - 3 * 7 - 4 * 8, 1 * 6 + 2 * 5 + 3 * 8 - 4 * 7,
                                              1 * 7 - 2 * 8 + 3 * 5 + 4 * 6, 1 * 8 + 2 * 7 - 3 * 6 + 4 * 5])
    np.testing.assert_array_equal(frames.quaternion_conjugate(a), [1.0, -2.0, -3.0, -4.0])


def test_quaternion_to_matrix_by_hand():
    np.testing.assert_allclose(frames.quaternion_to_matrix([S, 0, 0, S]), [[0, -1, 0], [1, 0, 0], [0, 0, 1]],
                               atol=1e-15)  # 90 deg about z
    np.testing.assert_allclose(frames.quaternion_to_matrix([S, S, 0, 0]), [[1, 0, 0], [0, 0, -1], [0, 1, 0]],
                               atol=1e-15)  # about x
    np.testing.assert_allclose(frames.quaternion_to_matrix([S, 0, S, 0]), [[0, 0, 1], [0, 1, 0], [-1, 0, 0]],
                               atol=1e-15)  # about y
    np.testing.assert_allclose(frames.quaternion_to_matrix([2.0, 0, 0, 0]), np.eye(3), atol=1e-15)  # normalized


@pytest.mark.parametrize("q", [
    _axis_angle([1, 0, 0], 0.3), _axis_angle([1, 0, 0], math.pi), _axis_angle([0, 1, 0], math.pi),
    _axis_angle([0, 0, 1], math.pi), _axis_angle([1, 0, 0], 3.0), _axis_angle([0, 1, 0], 3.0),
    _axis_angle([0, 0, 1], 3.0), _axis_angle([1, 2, 3], 2.0), _axis_angle([-3, 1, 0.5], 2.9),
    _axis_angle([0.2, -1, 0.1], 3.1), _axis_angle([0.1, 0.2, -1], 2.8), np.array([1.0, 0, 0, 0]),
], ids=lambda q: np.array2string(np.round(q, 2)))
def test_matrix_to_quaternion_every_branch_recovers_the_rotation(q):
    # Shepperd's four branches: small angles (w largest), and near-180 deg about x, y, z
    expected = q if q[0] >= 0 else -q
    np.testing.assert_allclose(frames.matrix_to_quaternion(frames.quaternion_to_matrix(q)), expected, atol=1e-12)


def test_matrix_to_quaternion_refuses_non_rotations():
    for r in (np.diag([1.0, 1.0, -1.0]), np.diag([2.0, 0.5, 1.0]), np.eye(3) * (1 + 1e-5)):
        with pytest.raises(ValueError, match=r"^not a proper rotation matrix \(reflection or non-orthonormal\)$"):
            frames.matrix_to_quaternion(r)
    almost = frames.quaternion_to_matrix(_axis_angle([1, 2, 3], 1.0)) + 1e-8
    frames.matrix_to_quaternion(almost)  # within the 1e-6 tolerance


def test_normalize_quaternion_limits_and_sign():
    np.testing.assert_array_equal(frames.normalize_quaternion([0.0, 1.0, 0.0, 0.0]), [0.0, 1.0, 0.0, 0.0])  # w = 0 kept
    np.testing.assert_allclose(frames.normalize_quaternion([-2.0, 0.0, 0.0, 0.0]), [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(frames.normalize_quaternion([0.0, 2e-9, 0.0, 0.0]), [0.0, 1.0, 0.0, 0.0])
    for bad in ([0.0, 5e-10, 0.0, 0.0], [0.0] * 4, [math.nan, 1.0, 0.0, 0.0], [math.inf, 0.0, 0.0, 0.0]):
        with pytest.raises(ValueError, match=r"^not a rotation quaternion: "):
            frames.normalize_quaternion(bad)


def test_euler_quaternion_by_hand_and_gimbal_clip():
    np.testing.assert_allclose(frames.euler_to_quaternion(math.pi / 2, 0, 0), [S, S, 0, 0], atol=1e-15)
    np.testing.assert_allclose(frames.euler_to_quaternion(0, math.pi / 2, 0), [S, 0, S, 0], atol=1e-15)
    np.testing.assert_allclose(frames.euler_to_quaternion(0, 0, math.pi / 2), [S, 0, 0, S], atol=1e-15)
    roll, pitch, yaw = 0.3, -0.2, 1.1  # Z-Y-X: yaw, then pitch, then roll = q_z ⊗ q_y ⊗ q_x
    mul = frames.quaternion_multiply
    composed = mul(mul(_axis_angle([0, 0, 1], yaw), _axis_angle([0, 1, 0], pitch)), _axis_angle([1, 0, 0], roll))
    np.testing.assert_allclose(frames.euler_to_quaternion(roll, pitch, yaw), composed, atol=1e-15)
    assert frames.quaternion_to_euler(composed) == pytest.approx((roll, pitch, yaw), abs=1e-12)
    assert frames.quaternion_to_euler(frames.euler_to_quaternion(0, math.pi / 2, 0))[1] == pytest.approx(math.pi / 2)
    assert frames.quaternion_to_euler(frames.euler_to_quaternion(0, -math.pi / 2, 0))[1] == pytest.approx(
        -math.pi / 2)
    assert frames.euler_to_quaternion(0, 0, 3 * math.pi / 2)[0] >= 0.0  # w >= 0 for any yaw


def test_frame_config_messages_and_maps_are_copies():
    with pytest.raises(ValueError, match=r"^up_axis must be 'y' or 'z', got 'x'$"):
        MocapFrameConfig(up_axis="x")
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError, match=r"^yaw_offset_rad must be finite$"):
            MocapFrameConfig(yaw_offset_rad=bad)
    assert (MocapFrameConfig().up_axis, MocapFrameConfig().yaw_offset_rad) == ("y", 0.0)
    cfg = MocapFrameConfig(up_axis="z", yaw_offset_rad=0.4)
    a = frames.motive_to_ned_matrix(cfg)
    a[0, 0] = 99.0  # the caller's copy only
    assert frames.motive_to_ned_matrix(cfg)[0, 0] != 99.0
    b = frames.body_axis_map(cfg)
    b[0, 0] = 99.0
    assert frames.body_axis_map(cfg)[0, 0] != 99.0
    np.testing.assert_allclose(frames.position_ned_to_motive(frames.position_motive_to_ned([1, 2, 3], cfg), cfg),
                               [1, 2, 3], atol=1e-12)


@pytest.mark.parametrize("q", [
    _axis_angle([0, 1, 0], 0.4), _axis_angle([0, 0, 1], 0.4), _axis_angle([1, 2, 3], 0.5),
    _axis_angle([1, 0, 0], math.pi - 1e-7), _axis_angle([0, 1, 0], math.pi - 1e-7),
    _axis_angle([0, 0, 1], math.pi - 1e-7), _axis_angle([0.6, 0.8, 0.0], math.pi - 1e-7),
    _axis_angle([0.0, 0.6, 0.8], math.pi - 1e-7), _axis_angle([0.8, 0.0, 0.6], math.pi - 1e-7),
], ids=lambda q: np.array2string(np.round(q, 3)))
def test_matrix_to_quaternion_is_accurate_where_only_one_branch_is(q):
    # near 180 deg three of the four Shepperd divisors are ~0: only the right branch keeps 1e-12
    np.testing.assert_allclose(frames.matrix_to_quaternion(frames.quaternion_to_matrix(q)),
                               q if q[0] >= 0 else -q, atol=1e-12)


def test_rotation_tolerances_each_matter():
    with pytest.raises(ValueError, match=r"^not a proper rotation"):
        frames.matrix_to_quaternion(np.eye(3) * (1 + 4e-6))  # orthonormal to allclose, det off by 1.2e-5
    with pytest.raises(ValueError, match=r"^not a proper rotation"):
        frames.matrix_to_quaternion(np.diag([1.2, 1 / 1.2, 1.0]))  # det exactly 1, not orthonormal


def test_positions_take_any_shape_of_three_and_use_the_yawed_map():
    cfg = MocapFrameConfig(up_axis="y", yaw_offset_rad=0.4)
    column = np.array([[1.0], [2.0], [3.0]])
    assert frames.position_motive_to_ned(column, cfg).shape == (3,)
    assert frames.position_ned_to_motive(column, cfg).shape == (3,)
    np.testing.assert_allclose(frames.motive_to_ned_matrix(cfg) @ [1.0, 2.0, 3.0],
                               frames.position_motive_to_ned([1, 2, 3], cfg), atol=1e-15)
    assert not np.allclose(frames.motive_to_ned_matrix(cfg), frames.body_axis_map(cfg))  # yaw: A != B
