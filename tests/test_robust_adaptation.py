"""The shipped drift guard (projection, theta_max 7) in the fast simulator, in simulated time.

Bounded over 30 simulated minutes on a follower with 60 ms of delay and a 50 ms motor lag that
its nominal model does not have -- where the paper's unguarded law drifts -- and still
converging on the static mismatches (mass +-20 %, thrust gain -20 %, +120 g). Thresholds are
small multiples of the figures measured here (docs/control.md), written beside them.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from swarm_configs import shipped_fast_controller
from swarmctl.config import FailsafeConfig
from swarmctl.control.reference import SquareWave
from swarmctl.sim.fastsim import ControllerParams, SimDrone, simulate
from swarmctl.sim.plant import GRAVITY_MPS2, PlantParams
from swarmctl.sim.truth import Truth

WINDOW = 500  # 10 s at 50 Hz
#: 100 m up, away from the floor for 30 minutes: the ceiling raised; the sync-lost landing off, so
#: that the unguarded law's drift is measured instead of landed.
HIGH = FailsafeConfig(max_altitude_m=200.0, sync_lost_rms_mps=100.0)


controller = shipped_fast_controller  # the shipped three_chain.yaml controllers, DMRAC keys replaceable


def fly(ctrl: ControllerParams, follower: PlantParams, truth: Truth, duration_s: float):
    drones = [SimDrone("L", "leader", seed=1), SimDrone("F1", "follower", "L", follower, truth, seed=2)]
    res = simulate(drones, ctrl, SquareWave(-0.3, 4.0), duration_s=duration_s, delay_ticks=1, altitude_m=100.0,
                   failsafe=HIGH)
    i = res.index("F1")
    flying = res.in_profile[i]
    e = res.sync_error_leader[i][flying]
    windows = [float(np.sqrt(np.mean(e[k:k + WINDOW] ** 2))) for k in range(0, len(e) - WINDOW + 1, WINDOW)]
    thrust = res.thrust_norm[i][flying]
    saturated = float(np.mean((thrust >= ctrl.thrust_max - 1e-9) | (thrust <= 0.05 + 1e-9)))
    return res, windows, saturated


DELAY_LAG = Truth(extra_delay_s=0.06, motor_lag_s=0.05)


@pytest.mark.parametrize("adaptation", ["composite", "gradient"])
def test_shipped_guard_is_bounded_for_30_minutes_with_delay_and_lag(adaptation):
    """Measured (10 s windows, m/s): composite (shipped) 0.156 first, 0.130 last; gradient 0.154, 0.126;
    the frozen law 0.133 (test below), the paper's unguarded law 0.40."""
    ctrl = controller(adaptation=adaptation)
    assert ctrl.adaptive.guard == "projection" and ctrl.adaptive.theta_max == 7.0
    res, windows, saturated = fly(ctrl, PlantParams(), DELAY_LAG, 1800.0)
    assert res.t[-1] >= 1799.9  # simulated time
    gains = res.gains["F1"]
    assert np.all(np.isfinite(gains))
    if adaptation == "gradient":  # about the fixed prior, inside the ellipsoid
        d = gains[:, :-1] - gains[0, :-1]
        gamma = np.array([0.05, 0.001, 0.05])  # k_x_vz, k_x_az, k_r: the shipped gamma, gamma_az
        assert float(np.max(np.sqrt(np.sum(d ** 2 / gamma, axis=1)))) <= 7.0 + 1e-6
    else:  # about the prior scheduled on an effectiveness in [0.3, 3]: within the ellipsoid of its band
        assert np.all(np.abs(gains[:, :-1]) <= np.abs(gains[0, :-1]) / 0.3 + 1.6)
    assert saturated == 0.0  # measured 0 (unguarded: 41 %)
    assert max(windows) < 0.20  # measured 0.156 / 0.154 (the first 10 s); unguarded: 0.41
    assert windows[-1] < 0.135  # measured 0.130 / 0.126: no worse than the frozen law's 0.133
    assert max(windows[-30:]) - min(windows[-30:]) < 0.01  # settled: measured spread < 1e-3


def test_the_frozen_law_in_the_same_case():
    """What "no worse than frozen gains" above is measured against: 0.133 m/s (measured 0.1327)."""
    _, windows, _ = fly(controller(gamma=1e-12, gamma_az=0.0, adaptation="gradient"), PlantParams(), DELAY_LAG,
                        300.0)
    assert 0.13 < windows[-1] < 0.136


def test_the_papers_law_drifts_in_the_same_case():
    """Without the guard the same follower drifts within 5 minutes: the test above tests something."""
    res, windows, saturated = fly(controller(drift_guard="none", adaptation="gradient"), PlantParams(), DELAY_LAG,
                                  300.0)
    assert windows[-1] > 2.0 * windows[0]  # measured 0.154 -> 0.37
    assert saturated > 0.2  # measured 0.41 by 1800 s, already > 0.3 by 300 s
    assert res.gains["F1"][-1, 2] > 1.5 * res.gains["F1"][0, 2]  # k_r: 3.34 -> > 7


BASE = PlantParams.from_model()
STATIC = {
    "mass+20%": (dataclasses.replace(BASE, mass_kg=1.2 * BASE.mass_kg), Truth(), 0.2 * BASE.mass_kg),
    "mass-20%": (dataclasses.replace(BASE, mass_kg=0.8 * BASE.mass_kg), Truth(), -0.2 * BASE.mass_kg),
    "thrust gain -20%": (BASE, Truth(thrust_gain=0.8), 0.25 * BASE.mass_kg),
    "+120 g": (dataclasses.replace(BASE, payload_kg=0.12), Truth(), 0.12),
}


@pytest.mark.parametrize("case", sorted(STATIC))
def test_shipped_guard_still_converges_on_static_mismatch(case):
    """Measured (first / last 10 s of 240 s, m/s), the shipped composite law: mass+20 % 0.026 -> 0.020,
    mass-20 % 0.024 -> 0.019, thrust gain -20 % 0.024 -> 0.021, +120 g 0.025 -> 0.021 (the gradient
    law alone: 0.036 -> 0.024, 0.022 -> 0.019, 0.039 -> 0.025, 0.039 -> 0.025); the frozen law (its
    bias set at the switch from the hover the PID found, like the adaptive one's) 0.065, 0.043, 0.062,
    0.061 after 60 s. (Until the fast simulator flew the agents' core, the law started before the PID
    had found the hover: the frozen law then kept the whole hover offset, 0.27-0.35 m/s.)"""
    plant, truth, extra_kg = STATIC[case]
    res, windows, _ = fly(controller(), plant, truth, 240.0)
    assert windows[-1] < windows[0]
    assert windows[-1] < 0.035
    # the bias learns k_b* = -d: the extra weight; thrust gain -20 %: 0.8 (u + d) with d = 0.25 m g
    assert res.gains["F1"][-1, -1] == pytest.approx(-extra_kg * GRAVITY_MPS2, rel=0.03)  # measured within 1 %
    _, frozen_windows, _ = fly(controller(gamma=1e-12, gamma_az=0.0, adaptation="gradient"), plant, truth, 60.0)
    assert windows[-1] < 0.5 * frozen_windows[-1]  # measured 0.36-0.43
