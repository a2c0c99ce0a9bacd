"""swarmctl.sim.truth: the simulated vehicle is not the design model, and each deviation is where it says."""

from __future__ import annotations

import math
import typing

import numpy as np
import pytest

from swarmctl.config import TruthConfig, load_swarm
from swarmctl.sim.plant import GRAVITY_MPS2, Plant, PlantParams
from swarmctl.sim.sim_cmd import truth_of, vehicle_options
from swarmctl.sim.truth import TRUTH_PRESETS, Truth, VzSensor, truth_preset


def test_config_presets_are_the_simulators_presets():
    assert set(typing.get_args(typing.get_type_hints(TruthConfig)["preset"])) == set(TRUTH_PRESETS)
    assert TRUTH_PRESETS["nominal"] == Truth()


def test_paper_lab_config_flies_the_lab_truth_the_others_the_nominal():
    assert {d.sim.truth.preset for d in load_swarm("paper_lab.yaml").drones} == {"lab"}
    assert {d.sim.truth.preset for d in load_swarm("three_chain.yaml").drones} == {"nominal"}


def test_lab_preset_uses_the_px4_measured_figures():
    lab = TRUTH_PRESETS["lab"]
    assert lab.motor_lag_s == 0.05  # SIH_T_TAU, notes/px4-sih.md
    assert lab.mpc_thr_hover == 0.5  # PX4's default, what SIH reports
    assert 0.0 < lab.vz_noise_mps <= 0.05 and lab.vz_lag_s > 0.0


def test_apply_changes_the_physics_only_as_stated():
    base = PlantParams.from_model(payload_kg=0.06)
    true = Truth(extra_delay_s=0.03, motor_lag_s=0.05, thrust_gain=0.8).apply(base)
    assert true.delay_s == pytest.approx(base.delay_s + 0.03)
    assert true.max_thrust_n == pytest.approx(0.8 * base.max_thrust_n)
    assert (true.mass_kg, true.payload_kg, true.drag_n_per_mps) == (base.mass_kg, 0.06, base.drag_n_per_mps)
    with pytest.raises(ValueError, match="preset"):
        truth_preset("moon")
    assert truth_preset("lab", extra_delay_s=0.06, motor_lag_s=None).motor_lag_s == 0.05


def test_thrust_curve_moves_the_hover_thrust_and_the_plant_knows_it():
    p = Truth(thrust_curve=0.1).apply(PlantParams.from_model())
    plant = Plant.hovering(p, 5.0)
    u = plant.hover_thrust_norm()
    assert p.thrust_fraction(u) == pytest.approx(0.5)  # the nominal hover fraction of max thrust
    assert u > 0.5  # a convex curve needs a higher command: what MPC_THR_HOVER = 0.5 misses
    for _ in range(300):
        plant.step(0.01, u)
    assert abs(plant.velocity_ned_mps[2]) < 1e-6


def test_motor_lag_slows_the_thrust_response():
    def rise(params: PlantParams) -> float:
        plant = Plant.hovering(params, 5.0)
        u = plant.hover_thrust_norm() + 0.05
        for _ in range(10):  # 0.1 s
            plant.step(0.01, u)
        return plant.thrust_n - params.total_mass_kg * GRAVITY_MPS2

    base = PlantParams.from_model()
    assert rise(Truth(motor_lag_s=0.05).apply(base)) < 0.75 * rise(base)


def test_ground_effect_near_the_floor_only():
    p = Truth(ground_effect_radius_m=0.064).apply(PlantParams.from_model())
    assert p.ground_effect(1.5) == pytest.approx(1.0, abs=2e-4)  # 1.00011 at the profile altitude
    assert p.ground_effect(0.05) == pytest.approx(1.0 / (1.0 - (0.064 / 0.2) ** 2))
    assert p.ground_effect(0.0) == pytest.approx(1.0 / 0.75)  # capped at R / 4 h = 0.5
    low = Plant.hovering(p, 0.05)
    assert low.hover_thrust_norm() < Plant.hovering(p, 2.0).hover_thrust_norm()


def test_vz_sensor_lag_and_noise():
    s = VzSensor(lag_s=0.02)
    s.measure(0.0, 0.02)
    y = s.measure(1.0, 0.02)
    assert y == pytest.approx(1.0 - math.exp(-1.0))
    noisy = VzSensor(noise_mps=0.03, seed=1)
    samples = np.array([noisy.measure(0.0, 0.02) for _ in range(2000)])
    assert np.std(samples) == pytest.approx(0.03, rel=0.1)
    again = VzSensor(noise_mps=0.03, seed=1)
    assert again.measure(0.0, 0.02) == samples[0]  # seeded


def test_vz_sensor_noise_drawn_ahead_is_one_draw_per_sample():
    """The block draws give, sample by sample, what one ``Generator.normal`` call per sample gave
    (across block boundaries, a changing sample time and a changed noise level), to the bit."""
    sensor, rng = VzSensor(lag_s=0.02, noise_mps=0.01, seed=7), np.random.default_rng(7)
    vz_lagged, samples = math.nan, np.random.default_rng(0)
    for k in range(3 * VzSensor.NOISE_BLOCK + 5):
        if k == 300:
            sensor.noise_mps = 0.05
        vz, dt_s = float(samples.normal()), (0.02, 0.01, 0.0201)[k % 3]
        vz_lagged = vz if math.isnan(vz_lagged) else vz + (vz_lagged - vz) * math.exp(-dt_s / 0.02)
        assert sensor.measure(vz, dt_s) == vz_lagged + float(rng.normal(0.0, sensor.noise_mps))


def test_config_truth_reaches_the_mock_vehicle(tmp_path):
    from swarm_configs import swarm_config

    def edit(data):
        data["drones"][1]["sim"]["truth"] = {"preset": "lab", "extra_delay_s": 0.06}

    cfg = load_swarm(swarm_config(tmp_path, "leader_follower.yaml", edit=edit))
    f1 = cfg.drone("f1")
    assert truth_of(f1) == truth_preset("lab", extra_delay_s=0.06)
    opts = {o.name: o for o in vehicle_options(cfg)}
    assert opts["f1"].truth.extra_delay_s == 0.06 and opts["f1"].truth.motor_lag_s == 0.05


def test_config_rejects_an_unknown_preset_and_bad_figures(tmp_path):
    from swarm_configs import swarm_config
    from swarmctl.config import ConfigError

    def edit(data):
        data["drones"][1]["sim"]["truth"] = {"preset": "moon", "motor_lag_s": -1}

    path = swarm_config(tmp_path, "leader_follower.yaml", edit=edit)
    with pytest.raises(ConfigError) as err:
        load_swarm(path)
    text = str(err.value)
    assert "drones[1].sim.truth.preset" in text and "drones[1].sim.truth.motor_lag_s" in text
