"""swarmctl.sim.plant and swarmctl.sim.battery: the physics every simulation shares."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from swarmctl.sim.battery import Battery, BatteryParams
from swarmctl.sim.plant import GRAVITY_MPS2, PAPER_VZ_DEN, PAPER_VZ_NUM, Plant, PlantParams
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
