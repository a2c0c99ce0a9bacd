"""swarmctl.sim.plant and swarmctl.sim.battery: the physics every simulation shares."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from swarmctl.sim.battery import Battery, BatteryParams
from swarmctl.sim.plant import (
    GRAVITY_MPS2,
    PAPER_VZ_DEN,
    PAPER_VZ_NUM,
    Plant,
    PlantParams,
    motor_current_a,
    thrust_scale,
)
from swarmctl.sim.truth import truth_preset


def step_response(params: PlantParams, dfz_n: float, t_end_s: float = 3.0, dt_s: float = 0.001):
    plant = Plant.hovering(params, 5.0)
    hover = plant.hover_thrust_norm()
    vz = []
    for _ in range(round(t_end_s / dt_s)):
        plant.step(dt_s, hover - dfz_n / params.max_thrust_n)  # dF_z > 0 (NED) = less thrust
        vz.append(plant.velocity_ned_mps[2])
    return np.arange(1, len(vz) + 1) * dt_s, np.array(vz)


def test_hover_linearization_is_the_papers_gvz():
    """dF_z -> v_z at hover, no payload, reproduces G_vz(s) = e^-0.02s (0.319 s + 29.92)/(s^2 + 14.03 s + 3.099)."""
    params = PlantParams.from_model()
    assert params.mass_kg == pytest.approx(0.4614, abs=1e-3)
    t, vz = step_response(params, 0.2)
    g = ct.tf(PAPER_VZ_NUM, PAPER_VZ_DEN)
    _, y = ct.forced_response(g, t, np.where(t > 0.02, 0.2, 0.0))
    assert np.max(np.abs(vz - y)) < 0.005 * np.max(np.abs(y))  # 0.5 % of the response


def test_payload_scales_gain_and_pole_by_mass():
    base = PlantParams.from_model()
    heavy = PlantParams.from_model(payload_kg=base.mass_kg)  # twice the mass
    _, v1 = step_response(base, 0.2, t_end_s=30.0, dt_s=0.01)
    _, v2 = step_response(heavy, 0.2, t_end_s=30.0, dt_s=0.01)
    # steady state of (1/m)/(s + c/m) is 1/c: the same; the early slope 1/m halves
    assert v2[-1] == pytest.approx(v1[-1], rel=0.02)
    assert v2[20] == pytest.approx(v1[20] / 2, rel=0.1)


def test_needs_more_thrust_with_payload():
    p = PlantParams.from_model(payload_kg=0.1)
    plant = Plant.hovering(p, 2.0)
    assert plant.hover_thrust_norm() == pytest.approx(0.5 * (p.mass_kg + 0.1) / p.mass_kg, rel=1e-6)


def test_stays_on_ground_until_weight_is_lifted_and_touches_down():
    plant = Plant(PlantParams.from_model())
    for _ in range(100):
        plant.step(0.01, 0.3)  # below hover (0.5): no lift-off
    assert plant.on_ground and plant.position_ned_m[2] == 0.0
    for _ in range(200):
        plant.step(0.01, 0.7)
    assert not plant.on_ground and plant.position_ned_m[2] < -0.3
    for _ in range(500):
        plant.step(0.01, 0.0)
    assert plant.on_ground and plant.position_ned_m[2] == 0.0 and plant.velocity_ned_mps[2] == 0.0


def test_disarmed_vehicle_produces_no_thrust():
    plant = Plant.hovering(PlantParams.from_model(), 3.0)
    plant.step(0.5, 0.9, armed=False)
    assert plant.thrust_n == 0.0 and plant.velocity_ned_mps[2] > 2.0


def test_thrust_saturates():
    plant = Plant.hovering(PlantParams.from_model(), 3.0)
    for _ in range(200):
        plant.step(0.01, 5.0)
    assert plant.thrust_n == pytest.approx(plant.params.max_thrust_n, rel=1e-3)


def test_tilt_moves_horizontally_in_ned():
    plant = Plant.hovering(PlantParams.from_model(), 3.0)
    for _ in range(100):
        plant.step(0.01, plant.hover_thrust_norm() / np.cos(0.1), pitch_rad=-0.1)  # nose down
    assert plant.velocity_ned_mps[0] > 0.3  # pitching nose-down (FRD) accelerates north at yaw 0
    assert abs(plant.velocity_ned_mps[1]) < 1e-6


def test_battery_sags_under_load_and_empties():
    battery = Battery(BatteryParams(capacity_ah=0.01))
    rest = battery.voltage_v
    plant = Plant.hovering(PlantParams.from_model(), 3.0, battery)
    assert battery.voltage_v < rest - 0.2  # sag: 4-5 A through 60 mOhm
    hover_full = plant.hover_thrust_norm()
    for _ in range(600):
        plant.step(0.05, plant.hover_thrust_norm())
        if battery.depleted:
            break
    assert battery.depleted
    assert plant.hover_thrust_norm() == np.inf or plant.hover_thrust_norm() > hover_full
    plant.step(1.0, 0.9)
    assert plant.thrust_n < 0.01  # an empty pack stops the motors (after the thrust lag)


def test_voltage_sag_reduces_available_thrust():
    battery = Battery(BatteryParams(), soc=0.2)
    plant = Plant.hovering(PlantParams.from_model(), 3.0, battery)
    assert plant.hover_thrust_norm() > 0.5 * (1 / 0.95)


def test_spread_is_seeded_and_bounded():
    base = PlantParams.from_model()
    a = base.with_spread(np.random.default_rng(3), 0.1)
    b = base.with_spread(np.random.default_rng(3), 0.1)
    assert a == b and a != base
    assert 0.9 * base.max_thrust_n <= a.max_thrust_n <= 1.1 * base.max_thrust_n


def test_bad_params_are_rejected():
    with pytest.raises(ValueError, match="mass_kg"):
        PlantParams(mass_kg=-1.0)
    with pytest.raises(ValueError, match="two real stable poles"):
        PlantParams.from_model(den=(1.0, 0.1, 5.0))


def test_weight_constant():
    assert pytest.approx(9.80665) == GRAVITY_MPS2


# ------------------------------------------------------------------ the input delay, to the substep

SUBSTEP_S = 0.002


def first_response_substep(delay_s: float, substep_s: float = SUBSTEP_S, tick_s: float | None = None) -> int:
    """Substeps from a thrust step to the first substep whose thrust differs from hover.

    With ``tick_s`` the command is held for whole control ticks (``Plant.step(tick_s)``, as the mock
    and the fast simulator drive it) and thrust is sampled after each tick instead."""
    params = PlantParams.from_model(delay_s=delay_s)
    plant = Plant.hovering(params, 5.0, max_substep_s=substep_s)
    hover = plant.hover_thrust_norm()
    dt = tick_s or substep_s
    for _ in range(round(0.1 / dt)):  # settle the delay line on the hover command
        plant.step(dt, hover)
    steady = plant.thrust_n
    for k in range(1, 1000):
        plant.step(dt, hover + 0.1)
        if abs(plant.thrust_n - steady) > 1e-9 * steady:
            return k
    raise AssertionError("no response")


@pytest.mark.parametrize(("delay_s", "substeps"), [
    (0.0, 1),  # no delay: the substep that receives the command responds
    (0.002, 2),
    (0.020, 11),  # the paper's 20 ms: the command lands 10 substeps later, seen at the end of the 11th
    (0.021, 12),  # 1 ms more is one substep more (it rounds up to the next substep boundary)
    (0.022, 12),
    (0.0221, 13),
])
def test_the_delay_is_exact_to_the_substep(delay_s, substeps):
    assert first_response_substep(delay_s) == substeps


def test_a_millisecond_of_delay_shifts_the_velocity_by_exactly_a_millisecond():
    """20 vs 21 ms (the identified delay one substep late) at 1 ms steps: the 21 ms trace is the 20 ms one
    one sample later, to rounding; not a tolerance on the step response, which a 1 ms error passes."""
    _, vz20 = step_response(PlantParams.from_model(delay_s=0.020), 0.2, t_end_s=0.3)
    _, vz21 = step_response(PlantParams.from_model(delay_s=0.021), 0.2, t_end_s=0.3)
    _, vz22 = step_response(PlantParams.from_model(delay_s=0.022), 0.2, t_end_s=0.3)
    assert np.array_equal(vz20[:20], vz21[:20]) and not np.any(vz20[:20])  # nothing before the delay
    assert vz20[20] != 0.0 and vz21[20] == 0.0
    assert np.allclose(vz21[1:], vz20[:-1], rtol=0.0, atol=1e-12)
    assert np.allclose(vz22[2:], vz20[:-2], rtol=0.0, atol=1e-12)
    assert not np.allclose(vz21[1:], vz22[1:], rtol=0.0, atol=1e-6)


def test_the_delay_holds_at_the_control_tick_rate():
    # 50 Hz ticks of 20 ms (10 substeps each): a 20 ms delay answers in the second tick, 21 ms too
    # (it lands inside it); 40 ms in the third, 41 ms in the third as well, 0 in the first
    assert [first_response_substep(d, tick_s=0.02) for d in (0.0, 0.020, 0.021, 0.040, 0.041)] == [1, 2, 2, 3, 3]


def _general_step(plant: Plant, dt_s: float, thrust_norm: float) -> None:
    """``Plant.step`` through the general substep only (the reference for the vertical fast path)."""
    n = max(1, math.ceil(dt_s / plant.max_substep_s - 1e-9))
    for _ in range(n):
        plant._substep(dt_s / n, min(max(thrust_norm, 0.0), 1.0), (0.0, 0.0, 0.0), True)


@pytest.mark.parametrize("truth", ["nominal", "lab"])
@pytest.mark.parametrize("battery", [False, True])
def test_the_vertical_fast_path_is_the_general_substep_bit_for_bit(truth, battery):
    """A level flight (the fast simulator's) through Plant.step's vertical path and through the
    general substep: the same states to the last bit, through a touchdown (the low thrust at the
    end) and with every truth effect (motor lag, thrust curve, V^1.6, ground effect, battery)."""
    params = truth_preset(truth, extra_delay_s=0.013).apply(PlantParams(payload_kg=0.05))
    fast, ref = (Plant.hovering(params, 0.4, battery=Battery() if battery else None, max_substep_s=0.004)
                 for _ in range(2))
    rng = np.random.default_rng(1)
    commands = np.concatenate([0.55 + 0.1 * rng.standard_normal(150), np.full(100, 0.2)])
    for u in commands:
        fast.step(0.02, float(u))
        _general_step(ref, 0.02, float(u))
        for name in ("position_ned_m", "velocity_ned_mps", "acceleration_ned_mps2"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=name)
        assert (fast.thrust_n, fast.time_s, fast.on_ground) == (ref.thrust_n, ref.time_s, ref.on_ground)
        if battery:
            assert (fast.battery.voltage_v, fast.battery.soc) == (ref.battery.voltage_v, ref.battery.soc)
    assert fast.on_ground  # the low thrust landed it: both paths through the touchdown


def test_the_vertical_fast_path_follows_a_parameter_or_substep_change():
    plant = Plant.hovering(PlantParams(), 10.0, max_substep_s=0.01)
    plant.step(0.02, 0.5)
    plant.params = PlantParams(payload_kg=0.2)  # heavier: falls
    plant.max_substep_s = 0.005
    plant.step(0.02, 0.5)
    assert plant._vertical_cache[1] is plant.params and plant._vertical_cache[4] == 4
    assert plant.velocity_ned_mps[2] > 0.0

# ----------------------------------------------------------------------------- by hand
def test_ground_effect_by_hand():
    assert PlantParams().ground_effect(0.0) == 1.0  # radius 0: none
    p = PlantParams(ground_effect_radius_m=0.2)
    # 1 / (1 - (R / 4h)^2): at h = R, ratio 1/4
    assert p.ground_effect(0.2) == pytest.approx(1.0 / (1.0 - 1.0 / 16.0), rel=1e-12)
    assert p.ground_effect(1.0) == pytest.approx(1.0 / (1.0 - 0.05 ** 2), rel=1e-12)
    # capped at ratio 1/2 (4/3) from h = R / 2 down to the ground and below it
    for h in (0.1, 0.05, 0.0, -1.0):
        assert p.ground_effect(h) == pytest.approx(4.0 / 3.0, rel=1e-12), h
    assert p.ground_effect(0.1000001) < 4.0 / 3.0


@pytest.mark.parametrize("k", [0.0, 0.3, -0.5, 0.9, 5e-13])
def test_thrust_curve_and_its_inverse_by_hand(k):
    p = PlantParams(thrust_curve=k)
    for u in (0.0, 0.25, 0.5, 1.0):
        assert p.thrust_fraction(u) == pytest.approx((1 - k) * u + k * u * u, rel=1e-12, abs=1e-15)
        assert p.thrust_command_for(p.thrust_fraction(u)) == pytest.approx(u, rel=1e-9, abs=1e-12)
    # k = 0.3: u = (-(0.7) + sqrt(0.49 + 1.2 f)) / 0.6; f = 0.5 -> u = (-0.7 + sqrt(1.09)) / 0.6
    if k == 0.3:
        assert p.thrust_command_for(0.5) == pytest.approx((-0.7 + math.sqrt(1.09)) / 0.6, rel=1e-12)
    if k == 0.0:
        assert p.thrust_command_for(0.37) == 0.37


def test_with_spread_draws_three_factors_from_the_rng():
    p = PlantParams()
    assert p.with_spread(np.random.default_rng(1), 0.0) is p
    assert p.with_spread(np.random.default_rng(1), -0.1) is p
    k = 1.0 + np.random.default_rng(5).uniform(-0.2, 0.2, size=3)
    q = p.with_spread(np.random.default_rng(5), 0.2)
    assert (q.drag_n_per_mps, q.motor_tau_s, q.max_thrust_n) == pytest.approx(
        (p.drag_n_per_mps * k[0], p.motor_tau_s * k[1], p.max_thrust_n * k[2]), rel=1e-12)
    assert (q.mass_kg, q.lead_zero_rps, q.delay_s) == (p.mass_kg, p.lead_zero_rps, p.delay_s)


def test_motor_current_by_momentum_theory():
    p = PlantParams(rotor_area_m2=0.04, propulsion_efficiency=0.5)
    # P = T^1.5 / sqrt(2 rho A), I = P / eta / V
    assert motor_current_a(p, 4.0, 16.0) == pytest.approx(8.0 / math.sqrt(2 * 1.225 * 0.04) / 0.5 / 16.0, rel=1e-12)
    assert motor_current_a(p, 0.0, 16.0) == 0.0 and motor_current_a(p, -1.0, 16.0) == 0.0
    assert motor_current_a(p, 4.0, 0.0) == 0.0 and motor_current_a(p, 4.0, -1.0) == 0.0
    assert motor_current_a(p, 1e-9, 16.0) > 0.0


def test_thrust_scale_by_hand():
    assert thrust_scale(None) == 1.0
    battery = Battery(BatteryParams())
    full = battery.params.full_voltage_v
    battery.voltage_v = 0.8 * full
    assert thrust_scale(battery) == pytest.approx(0.64, rel=1e-12)
    assert thrust_scale(battery, 3.0) == pytest.approx(0.512, rel=1e-12)


def test_hover_thrust_norm_by_hand():
    p = PlantParams(mass_kg=0.5, payload_kg=0.1, max_thrust_n=10.0)
    plant = Plant(p, position_ned_m=(0.0, 0.0, -5.0))
    assert plant.hover_thrust_norm() == pytest.approx(0.6 * GRAVITY_MPS2 / 10.0, rel=1e-12)
    ge = Plant(PlantParams(mass_kg=0.5, max_thrust_n=10.0, ground_effect_radius_m=0.4), position_ned_m=(0, 0, -0.2))
    assert ge.hover_thrust_norm() == pytest.approx(0.5 * GRAVITY_MPS2 / (10.0 * 4.0 / 3.0), rel=1e-12)
    exact = Plant(PlantParams(mass_kg=1.0, max_thrust_n=GRAVITY_MPS2), position_ned_m=(0, 0, -5.0))
    assert exact.hover_thrust_norm() == pytest.approx(1.0, rel=1e-12)  # all the thrust there is: still hovers
    heavy = Plant(PlantParams(mass_kg=1.0, max_thrust_n=0.99 * GRAVITY_MPS2), position_ned_m=(0, 0, -5.0))
    assert heavy.hover_thrust_norm() == math.inf
    curved = Plant(PlantParams(mass_kg=0.5, max_thrust_n=10.0, thrust_curve=0.3), position_ned_m=(0, 0, -5.0))
    assert curved.params.thrust_fraction(curved.hover_thrust_norm()) == pytest.approx(0.5 * GRAVITY_MPS2 / 10.0)


def test_hovering_starts_in_steady_hover():
    p = PlantParams(payload_kg=0.05, ground_effect_radius_m=0.3)
    plant = Plant.hovering(p, -1.5)  # the sign of the altitude does not matter
    assert plant.position_ned_m[2] == -1.5 and not plant.on_ground
    assert plant.thrust_n == pytest.approx(p.total_mass_kg * GRAVITY_MPS2, rel=1e-12)
    u = plant.hover_thrust_norm()
    for _ in range(100):
        plant.step(0.01, u)
    assert abs(plant.position_ned_m[2] + 1.5) < 1e-6 and abs(plant.velocity_ned_mps[2]) < 1e-6
    on_battery = Plant.hovering(PlantParams(), 2.0, battery=Battery(BatteryParams()))
    v_settled = on_battery.battery.voltage_v
    u = on_battery.hover_thrust_norm()
    for _ in range(50):
        on_battery.step(0.01, u)
    assert abs(on_battery.position_ned_m[2] + 2.0) < 1e-3  # sag settled first: no drop at the start
    assert on_battery.battery.voltage_v == pytest.approx(v_settled, abs=5e-3)


def test_step_input_handling():
    hover = PlantParams().total_mass_kg * GRAVITY_MPS2 / PlantParams().max_thrust_n

    def after(**kw):
        plant = Plant.hovering(PlantParams(delay_s=0.0), 2.0)
        plant.step(**{"dt_s": 0.2, "thrust_norm": hover, **kw})
        return plant

    base = after()
    assert after(dt_s=0.0).time_s == 0.0 and after(dt_s=-1.0).time_s == 0.0
    assert base.time_s == pytest.approx(0.2, rel=1e-12)
    for bad in (math.nan, math.inf, -math.inf):  # non-finite thrust counts as 0 (falls)
        assert after(thrust_norm=bad).velocity_ned_mps[2] == pytest.approx(
            after(thrust_norm=0.0).velocity_ned_mps[2], rel=1e-12)
    assert after(thrust_norm=0.0).velocity_ned_mps[2] > 0.5
    assert after(thrust_norm=2.0).velocity_ned_mps[2] == pytest.approx(after(thrust_norm=1.0).velocity_ned_mps[2])
    assert after(thrust_norm=-1.0).velocity_ned_mps[2] == pytest.approx(after(thrust_norm=0.0).velocity_ned_mps[2])
    assert after(armed=False).velocity_ned_mps[2] > after(thrust_norm=0.0).velocity_ned_mps[2]  # no thrust at once
    tilted = after(roll_rad=0.2, pitch_rad=-0.1, yaw_rad=0.3)
    assert tilted.attitude_rad == pytest.approx(0.0 + np.array([0.2, -0.1, 0.3]) * (1 - math.exp(-0.2 / 0.08)),
                                                rel=1e-9)
    held = Plant.hovering(PlantParams(delay_s=0.0), 2.0)
    held.step(0.2, hover, 0.2, 0.0, 0.0)
    before = held.attitude_rad.copy()
    held.step(0.2, hover, math.nan, 0.5, 0.0)  # one non-finite angle: the whole setpoint holds
    np.testing.assert_allclose(held.attitude_rad, before, rtol=1e-12)


def test_step_substeps_to_at_most_max_substep():
    plant = Plant.hovering(PlantParams(), 2.0, max_substep_s=0.003)
    plant.step(0.01, 0.0)  # 4 substeps of 2.5 ms
    a = Plant.hovering(PlantParams(), 2.0, max_substep_s=0.0025)
    for _ in range(4):
        a.step(0.0025, 0.0)
    np.testing.assert_allclose(plant.velocity_ned_mps, a.velocity_ned_mps, rtol=1e-12)
    b = Plant.hovering(PlantParams(), 2.0, max_substep_s=0.0025)
    b.step(0.0025 * 4, 0.0)  # exactly 4 steps, not 5 (the 1e-9 tolerance)
    np.testing.assert_allclose(b.velocity_ned_mps, a.velocity_ned_mps, rtol=1e-12)


def test_from_model_by_hand():
    # G = (0.5 s + 20) / (s^2 + 12 s + 20): poles -10 (motor), -2 (drag / mass); m = 10 / 20
    p = PlantParams.from_model([0.5, 20.0], [1.0, 12.0, 20.0], delay_s=0.03, hover_thrust_norm=0.4,
                               payload_kg=0.1)
    assert (p.mass_kg, p.drag_n_per_mps, p.motor_tau_s, p.lead_zero_rps) == pytest.approx((0.5, 1.0, 0.1, 40.0))
    assert p.delay_s == 0.03 and p.payload_kg == 0.1
    assert p.max_thrust_n == pytest.approx(0.5 * GRAVITY_MPS2 / 0.4, rel=1e-12)  # the airframe hovers at 0.4
    scaled = PlantParams.from_model([1.0, 40.0], [2.0, 24.0, 40.0])  # a leading coefficient is divided out
    assert (scaled.mass_kg, scaled.drag_n_per_mps, scaled.motor_tau_s) == pytest.approx((0.5, 1.0, 0.1))
    assert scaled.max_thrust_n == pytest.approx(0.5 * GRAVITY_MPS2 / 0.5, rel=1e-12)  # default hover 0.5
    assert PlantParams.from_model([0.0, 20.0], [1.0, 12.0, 20.0]).lead_zero_rps == 1e6  # no zero
    for den in ([1.0, 1.0, 10.0], [1.0, 2.0, 1.5], [1.0, -1.0, -2.0], [1.0, 2.0, 0.0]):  # complex, unstable, 0
        with pytest.raises(ValueError, match=r"^G_vz denominator needs two real stable poles, got "):
            PlantParams.from_model([0.5, 20.0], den)


def _thrust_step_area(motor_lag_s: float) -> float:
    """Integral of (1 - T(t) / T_final) for a thrust step from rest: the sum of the time constants."""
    p = PlantParams(delay_s=0.0, motor_lag_s=motor_lag_s, lead_zero_rps=1e6)
    plant = Plant(p, position_ned_m=(0.0, 0.0, -100.0), max_substep_s=0.0005)
    final = p.thrust_fraction(0.5) * p.max_thrust_n
    area, dt = 0.0, 0.0005
    for _ in range(4000):  # 2 s, >> 0.07 + 0.05 s
        plant.step(dt, 0.5)
        area += (1.0 - plant.thrust_n / final) * dt
    return area


def test_the_extra_motor_lag_adds_its_time_constant():
    # G = 1 / ((tau_m s + 1)(tau_l s + 1)): the area above its unit step is tau_m + tau_l
    base, lagged = _thrust_step_area(0.0), _thrust_step_area(0.05)
    assert base == pytest.approx(PlantParams().motor_tau_s, abs=2e-3)
    assert lagged - base == pytest.approx(0.05, abs=2e-3)


def test_attitude_rests_with_a_disarmed_vehicle_on_the_ground():
    resting = Plant(PlantParams())
    resting.step(0.2, 0.0, roll_rad=0.3, armed=False)
    np.testing.assert_array_equal(resting.attitude_rad, [0.0, 0.0, 0.0])
    armed = Plant(PlantParams())
    armed.step(0.2, 0.0, roll_rad=0.3, armed=True)  # armed on the ground: the attitude loop runs
    assert armed.attitude_rad[0] == pytest.approx(0.3 * (1 - math.exp(-0.2 / 0.08)), rel=1e-9)
    falling = Plant(PlantParams(), position_ned_m=(0.0, 0.0, -5.0))
    falling.step(0.2, 0.0, roll_rad=0.3, armed=False)  # in the air: the airframe still turns
    assert falling.attitude_rad[0] > 0.2


def test_the_voltage_exponent_is_the_battery_law():
    battery = Battery(BatteryParams())
    battery.voltage_v = 0.8 * battery.params.full_voltage_v
    p = PlantParams(mass_kg=0.5, max_thrust_n=10.0, voltage_exponent=3.0, delay_s=0.0)
    plant = Plant(p, battery, position_ned_m=(0.0, 0.0, -5.0))
    assert plant.hover_thrust_norm() == pytest.approx(0.5 * GRAVITY_MPS2 / (10.0 * 0.512), rel=1e-12)
    for _ in range(100):
        plant.step(0.01, 0.5)
    assert plant.thrust_n == pytest.approx(0.5 * 10.0 * (battery.voltage_v / battery.params.full_voltage_v) ** 3,
                                           rel=2e-3)


def test_tilted_thrust_accelerates_along_the_body_minus_z_axis():
    from swarmctl.mocap.frames import euler_to_quaternion, quaternion_to_matrix

    roll, pitch, yaw = 0.2, -0.15, 0.7
    p = PlantParams(delay_s=0.0, drag_n_per_mps=0.0)
    plant = Plant.hovering(p, 10.0, max_substep_s=0.001)
    plant.attitude_rad[:] = (roll, pitch, yaw)  # already at the setpoint: it stays there
    h, n = 0.001, 50
    for _ in range(n):
        plant.step(h, plant.hover_thrust_norm(), roll, pitch, yaw)
    thrust_axis = -quaternion_to_matrix(euler_to_quaternion(roll, pitch, yaw))[:, 2]  # body -z in NED
    expected_acc = plant.thrust_n * thrust_axis / p.total_mass_kg + np.array([0.0, 0.0, GRAVITY_MPS2])
    np.testing.assert_allclose(plant.acceleration_ned_mps2, expected_acc, rtol=1e-9, atol=1e-12)
    # semi-implicit Euler from rest: v_n = a h n, x_n = a h^2 n (n + 1) / 2 (horizontal: constant a)
    np.testing.assert_allclose(plant.velocity_ned_mps[:2], expected_acc[:2] * h * n, rtol=1e-6)
    np.testing.assert_allclose(plant.position_ned_m[:2], expected_acc[:2] * h * h * n * (n + 1) / 2, rtol=1e-6)


def test_drag_opposes_each_velocity_component():
    p = PlantParams(delay_s=0.0, drag_n_per_mps=0.5)
    plant = Plant.hovering(p, 10.0, max_substep_s=0.001)
    plant.velocity_ned_mps[:] = (1.0, -2.0, 0.0)
    plant.step(0.001, plant.hover_thrust_norm())
    np.testing.assert_allclose(plant.acceleration_ned_mps2[:2], [-0.5 / p.total_mass_kg, 1.0 / p.total_mass_kg],
                               rtol=1e-9)


# ------------------------------------------------- boundaries and edges (mutation survivors, issue 15)
POSITIVE = ("mass_kg", "motor_tau_s", "lead_zero_rps", "max_thrust_n", "attitude_tau_s", "rotor_area_m2",
            "propulsion_efficiency")
NON_NEGATIVE = ("payload_kg", "drag_n_per_mps", "delay_s", "motor_lag_s", "voltage_exponent",
                "ground_effect_radius_m")


@pytest.mark.parametrize("name", POSITIVE)
def test_a_positive_parameter_refuses_zero_and_non_finite_and_takes_the_smallest_float(name):
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError) as err:
            PlantParams(**{name: bad})
        assert str(err.value) == f"PlantParams.{name} must be a finite number > 0, got {bad!r}"
    assert getattr(PlantParams(**{name: 5e-324}), name) == 5e-324


@pytest.mark.parametrize("name", NON_NEGATIVE)
def test_a_non_negative_parameter_takes_zero_and_refuses_below_it_and_non_finite(name):
    for bad in (-5e-324, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError) as err:
            PlantParams(**{name: bad})
        assert str(err.value) == f"PlantParams.{name} must be a finite number >= 0, got {bad!r}"
    assert getattr(PlantParams(**{name: 0.0}), name) == 0.0


def test_the_thrust_curve_is_in_minus_one_to_one_open_at_one():
    assert PlantParams(thrust_curve=-1.0).thrust_curve == -1.0
    assert PlantParams(thrust_curve=math.nextafter(1.0, 0.0)).thrust_curve < 1.0
    for bad in (1.0, 1.5, 2.0, math.nextafter(-1.0, -2.0), -1.5, math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError) as err:
            PlantParams(thrust_curve=bad)
        assert str(err.value) == f"PlantParams.thrust_curve must be in [-1, 1), got {bad!r}"


def test_from_model_normalizes_a_denominator_that_is_not_monic():
    scaled = PlantParams.from_model(num=[2.0 * v for v in PAPER_VZ_NUM], den=[2.0 * v for v in PAPER_VZ_DEN])
    reference = PlantParams.from_model()
    for name in ("mass_kg", "drag_n_per_mps", "motor_tau_s", "lead_zero_rps", "max_thrust_n"):
        assert getattr(scaled, name) == pytest.approx(getattr(reference, name), rel=1e-12), name


def test_motor_current_below_one_volt_and_below_one_newton_is_still_drawn():
    p = PlantParams(rotor_area_m2=0.04, propulsion_efficiency=0.5)
    assert motor_current_a(p, 4.0, 0.5) == pytest.approx(8.0 / math.sqrt(2 * 1.225 * 0.04) / 0.5 / 0.5, rel=1e-12)
    assert motor_current_a(p, 0.5, 16.0) == pytest.approx(0.5 ** 1.5 / math.sqrt(2 * 1.225 * 0.04) / 0.5 / 16.0,
                                                          rel=1e-12)


def test_a_new_plant_is_at_rest_with_no_thrust_in_floats():
    plant = Plant(PlantParams(delay_s=0.02), position_ned_m=(0, 0, -5))  # integers given
    assert plant.position_ned_m.dtype == np.float64
    assert plant.thrust_n == 0.0 and not plant.on_ground
    plant.step(0.01, 1.0)  # full thrust asked, but it arrives after the 20 ms delay: nothing yet
    assert plant.thrust_n == 0.0
    # free fall, semi-implicit Euler over 5 substeps of 2 ms: z = z0 + g h^2 n (n + 1) / 2 (less a little drag)
    assert plant.position_ned_m[2] == pytest.approx(-5.0 + GRAVITY_MPS2 * 0.002 ** 2 * 15, abs=2e-5)


def test_hovering_passes_its_keywords_to_the_plant():
    assert Plant.hovering(PlantParams(), 2.0, max_substep_s=0.004).max_substep_s == 0.004


def test_hover_thrust_below_one_newton_is_finite():
    plant = Plant(PlantParams(mass_kg=0.05, max_thrust_n=0.9), position_ned_m=(0.0, 0.0, -5.0))
    assert plant.hover_thrust_norm() == pytest.approx(0.05 * GRAVITY_MPS2 / 0.9, rel=1e-12)


def test_disarming_cuts_the_thrust_at_once_not_after_the_delay():
    plant = Plant.hovering(PlantParams(delay_s=0.02), 5.0)
    plant.step(0.1, plant.hover_thrust_norm())
    assert plant.thrust_n > 1.0
    plant.step(0.002, 0.9, armed=False)  # the queue still holds 20 ms of armed commands
    assert plant.thrust_n == 0.0


def test_one_substep_of_the_attitude_lag_by_hand():
    p = PlantParams()
    plant = Plant.hovering(p, 5.0, max_substep_s=0.002)
    plant.step(0.002, plant.hover_thrust_norm(), roll_rad=0.2)
    assert plant.attitude_rad[0] == pytest.approx(0.2 * (1.0 - math.exp(-0.002 / p.attitude_tau_s)), rel=1e-12)


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("angle", [1.0, 0.5])
def test_a_setpoint_on_one_axis_is_followed_and_a_level_one_holds_level(axis, angle):
    """Setpoints of exactly 1 rad are not level, and a level step keeps a level vehicle level."""
    plant = Plant.hovering(PlantParams(), 5.0)
    sp = [0.0, 0.0, 0.0]
    sp[axis] = angle
    plant.step(0.1, plant.hover_thrust_norm(), *sp)
    assert plant.attitude_rad[axis] == pytest.approx(angle * (1.0 - math.exp(-0.1 / plant.params.attitude_tau_s)),
                                                     rel=1e-9)
    level = Plant.hovering(PlantParams(), 5.0)
    level.step(0.1, level.hover_thrust_norm())
    np.testing.assert_array_equal(level.attitude_rad, [0.0, 0.0, 0.0])


@pytest.mark.parametrize(("velocity", "attitude"), [
    ((0.3, 0.0, 0.0), (0.0, 0.0, 0.0)), ((0.0, -0.3, 0.0), (0.0, 0.0, 0.0)), ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((0.0, 1.0, 0.0), (0.0, 0.0, 0.0)), ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)), ((0.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    ((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)), ((0.0, 0.0, 0.0), (0.2, 0.0, 0.0)),
])
def test_horizontal_motion_or_a_tilt_takes_the_general_substep(velocity, attitude):
    """The vertical fast path only for a vehicle without horizontal velocity or tilt: otherwise a level
    step is the general substep's, bit for bit (drag decelerates it, the attitude decays)."""
    fast, ref = (Plant.hovering(PlantParams(drag_n_per_mps=0.2), 5.0) for _ in range(2))
    for plant in (fast, ref):
        plant.velocity_ned_mps[:] = velocity
        plant.attitude_rad[:] = attitude
    fast.step(0.02, 0.5)
    _general_step(ref, 0.02, 0.5)
    for name in ("position_ned_m", "velocity_ned_mps", "acceleration_ned_mps2", "attitude_rad"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=name)


def test_the_step_constants_are_computed_once_for_steps_of_one_length():
    plant = Plant.hovering(PlantParams(), 5.0, battery=Battery())
    plant.step(0.02, 0.5)
    constants = plant._vertical_cache
    plant.step(0.02, 0.5)
    assert plant._vertical_cache is constants
    plant.step(0.01, 0.5)
    assert plant._vertical_cache is not constants and plant._vertical_cache[0] == 0.01


def test_free_fall_and_low_thrust_with_a_battery_on_the_fast_path_bit_for_bit():
    """Zero and sub-newton thrust draw no current and a little current, the same on both paths."""
    params = PlantParams(delay_s=0.0, max_thrust_n=8.0)
    fast, ref = (Plant(params, Battery(), position_ned_m=(0.0, 0.0, -50.0)) for _ in range(2))
    for u in [0.0] * 5 + [0.05] * 20:
        fast.step(0.02, u)
        _general_step(ref, 0.02, u)
        assert (fast.battery.soc, fast.battery.voltage_v) == (ref.battery.soc, ref.battery.voltage_v)
        np.testing.assert_array_equal(fast.velocity_ned_mps, ref.velocity_ned_mps)
    assert 0.0 < fast.thrust_n < 1.0


def test_on_the_ground_below_the_weight_nothing_moves():
    """Thrust just under the weight (a_z 0.5 m/s^2 down, less than 1): the ground holds it exactly."""
    p = PlantParams(delay_s=0.0)
    plant = Plant(p)
    u = p.thrust_command_for((1.0 - 0.5 / GRAVITY_MPS2) * p.total_mass_kg * GRAVITY_MPS2 / p.max_thrust_n)
    for _ in range(200):
        plant.step(0.01, u)
    assert plant.thrust_n == pytest.approx((1.0 - 0.5 / GRAVITY_MPS2) * p.total_mass_kg * GRAVITY_MPS2, rel=1e-6)
    assert plant.on_ground
    np.testing.assert_array_equal(plant.acceleration_ned_mps2, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(plant.velocity_ned_mps, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(plant.position_ned_m, [0.0, 0.0, 0.0])
