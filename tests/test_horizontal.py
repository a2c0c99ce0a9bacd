"""Horizontal position hold (pure): NED signs, yaw rotation, tilt limit, integral, bad input."""

from __future__ import annotations

import math

import pytest

from swarmctl.control.horizontal import PositionHold, tilt_cosine
from swarmctl.control.thrust import GRAVITY_MPS2, ThrustMap


def test_north_of_the_target_pitches_nose_down_east_of_it_rolls_left():
    hold = PositionHold(ki_1ps3=0.0)
    roll, pitch = hold.step((0.0, 0.0), (0.5, 0.0), (0.0, 0.0), 0.0, 0.02)
    assert pitch > 0 and roll == pytest.approx(0.0)  # north of target: accelerate south = nose up (backwards)
    roll, pitch = hold.step((0.0, 0.0), (0.0, 0.5), (0.0, 0.0), 0.0, 0.02)
    assert roll < 0 and pitch == pytest.approx(0.0)  # east of target: accelerate west = left wing down
    expected = math.atan(hold.kp_1ps2 * 0.5 / GRAVITY_MPS2)
    assert -roll == pytest.approx(expected, rel=1e-6)


def test_heading_rotates_the_command_into_the_body_frame():
    a, b = PositionHold(ki_1ps3=0.0), PositionHold(ki_1ps3=0.0)
    at_north = a.step((0.0, 0.0), (0.5, 0.0), (0.0, 0.0), 0.0, 0.02)
    facing_east = b.step((0.0, 0.0), (0.5, 0.0), (0.0, 0.0), math.pi / 2, 0.02)
    # facing east, "south" is to the right: a right roll, no pitch
    assert facing_east[0] == pytest.approx(at_north[1], rel=1e-6) and facing_east[1] == pytest.approx(0.0, abs=1e-12)


def test_velocity_damps_and_the_tilt_is_limited():
    hold = PositionHold(ki_1ps3=0.0, max_tilt_rad=math.radians(8.0))
    roll, pitch = hold.step((0.0, 0.0), (0.0, 0.0), (1.0, 0.0), 0.0, 0.02)  # moving north: brake
    assert pitch > 0
    roll, pitch = hold.step((0.0, 0.0), (50.0, -50.0), (0.0, 0.0), 0.3, 0.02)
    assert abs(roll) <= math.radians(8.0) + 1e-12 and abs(pitch) <= math.radians(8.0) + 1e-12


def test_integral_removes_a_steady_offset_and_is_bounded():
    hold = PositionHold(kp_1ps2=2.0, kd_1ps=2.4, ki_1ps3=0.6)
    for _ in range(5000):
        hold.step((0.0, 0.0), (0.1, 0.0), (0.0, 0.0), 0.0, 0.02)
    assert hold.integral_ne_mps2[0] == pytest.approx(-0.5 * hold.max_accel_mps2)  # clipped at half authority
    hold.reset()
    assert hold.integral_ne_mps2 == [0.0, 0.0]


def test_non_finite_input_flies_level_and_is_counted():
    hold = PositionHold()
    assert hold.step((0.0, 0.0), (math.nan, 0.0), (0.0, 0.0), 0.0, 0.02) == (0.0, 0.0)
    assert hold.step((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), 0.0, 0.0) == (0.0, 0.0)
    assert hold.rejected_count == 2


def test_tilted_thrust_keeps_the_vertical_force():
    m = ThrustMap(1.0, 0.5, thrust_min=0.0, thrust_max=1.0)
    level = m.to_thrust_norm(0.0)
    tilted = m.to_thrust_norm(0.0, tilt_cos=tilt_cosine(math.radians(5), math.radians(5)))
    assert tilted * tilt_cosine(math.radians(5), math.radians(5)) == pytest.approx(level)
    assert m.to_thrust_norm(0.0, tilt_cos=math.nan) == level
    assert m.to_thrust_norm(0.0, tilt_cos=0.1) == pytest.approx(level / 0.5)  # at most twice


@pytest.mark.parametrize("bad", [{"kp_1ps2": -1.0}, {"kd_1ps": math.inf}, {"max_tilt_rad": 0.0},
                                 {"max_tilt_rad": math.pi / 4}])
def test_bad_gains_are_refused(bad):
    with pytest.raises(ValueError):
        PositionHold(**bad)
