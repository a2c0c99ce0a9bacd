"""Fast simulator: the real controller objects on the lead's plant, whole graphs, delays."""

from __future__ import annotations

import numpy as np
import pytest

from swarmctl.control.dmrac import AdaptiveConfig
from swarmctl.control.pid import PIDGains
from swarmctl.control.reference import Constant, SquareWave
from swarmctl.control.tuning import design_pid
from swarmctl.sim.fastsim import ControllerParams, SimDrone, simulate
from swarmctl.sim.plant import PAPER_VZ_DELAY_S, PAPER_VZ_DEN, PAPER_VZ_NUM, PlantParams

_RES = design_pid(PAPER_VZ_NUM, PAPER_VZ_DEN, PAPER_VZ_DELAY_S)
PID_GAINS = PIDGains(_RES.kp, _RES.ki, _RES.kd, _RES.tau_f)


def ctrl(**kw) -> ControllerParams:
    bias = kw.pop("bias", True)
    return ControllerParams(PID_GAINS, AdaptiveConfig.second_order(10.0, 0.8, bias=bias), **kw)


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def chain(spread: float = 0.2, seed: int = 3) -> list[SimDrone]:
    rng = np.random.default_rng(seed)
    return [
        SimDrone("L", "leader"),
        SimDrone("F1", "follower", "L", PlantParams().with_spread(rng, spread)),
        SimDrone("F2", "follower", "F1", PlantParams(payload_kg=0.06).with_spread(rng, spread)),
    ]


def test_hover_start_holds_without_takeoff():
    res = simulate([SimDrone("L", "leader")], ctrl(), Constant(0.0), duration_s=5.0,
                   altitude_m=3.0)
    assert np.max(np.abs(res.vz)) < 1e-6
    assert res.z[0, -1] == pytest.approx(-3.0, abs=1e-6)
    assert res.thrust_norm[0, 0] == pytest.approx(0.5, abs=1e-3)


def test_three_drone_chain_synchronizes_on_heterogeneous_plants():
    res = simulate(chain(), ctrl(), SquareWave(0.5, 4.0), loop_rate_hz=50.0, duration_s=60.0)
    assert res.vz.shape == (3, 3000) and res.t.shape == (3000,)
    n10 = 500
    lead = res.index("L")
    # leader tracks the square wave (lag of a 6 rad/s loop only)
    assert rms(res.vz[lead, -n10:] - res.r[-n10:]) < 0.3  # transitions dominate
    for d in ("F1", "F2"):
        i = res.index(d)
        e = res.sync_error_neighbour[i]
        assert rms(e[-n10:]) < 0.03  # m/s against 1 m/s steps
        assert rms(e[-n10:]) <= rms(e[:n10])
        assert rms(res.sync_error_leader[i, -n10:]) < 0.05
        assert np.all(np.isfinite(res.gains[d]))
    assert np.all((res.thrust_norm >= 0.05 - 1e-12) & (res.thrust_norm <= 0.95 + 1e-12))
    assert res.rejected == {"L": 0, "F1": 0, "F2": 0}
    assert res.gain_norm[lead].max() == 0.0


@pytest.mark.parametrize("bias", [True, False])
def test_payload_steady_error_needs_bias(bias):
    """100 g unknown payload; square wave then hover. Only the bias term removes the error."""
    drones = [SimDrone("L", "leader"), SimDrone("F1", "follower", "L", PlantParams(payload_kg=0.1))]
    res = simulate(drones, ctrl(bias=bias), SquareWave(0.5, 4.0, duration_s=40.0),
                   duration_s=60.0, altitude_m=100.0)
    i = res.index("F1")
    steady = abs(float(np.mean(res.sync_error_leader[i, -250:])))
    assert res.z[i, -1] < 0.0  # still airborne (NED)
    if bias:
        assert steady < 2e-3
        assert res.gains["F1"][-1, -1] == pytest.approx(-0.1 * 9.80665, rel=0.05)
    else:
        assert steady > 0.02


def test_communication_delay_degrades_but_stays_bounded():
    errs = []
    for delay_s in (0.0, 0.1):
        res = simulate(chain(), ctrl(), SquareWave(0.5, 4.0), duration_s=30.0, delay_s=delay_s)
        i = res.index("F2")
        errs.append(rms(res.sync_error_neighbour[i, -500:]))
        assert np.all(np.isfinite(res.u))
    assert errs[1] > errs[0]
    assert errs[1] < 0.3


def test_bumpless_start_with_payload_holds_hover():
    drones = [SimDrone("L", "leader", plant_params=PlantParams(payload_kg=0.05)),
              SimDrone("F1", "follower", "L", PlantParams(payload_kg=0.1))]
    res = simulate(drones, ctrl(bumpless=True), Constant(0.0), duration_s=3.0)
    assert np.max(np.abs(res.vz)) < 1e-3


def test_battery_sag_is_compensated():
    res = simulate(chain(spread=0.0), ctrl(), SquareWave(0.5, 4.0), duration_s=20.0,
                   battery=True)
    assert np.all(np.isfinite(res.vz))
    assert rms(res.sync_error_neighbour[res.index("F2"), -250:]) < 0.05


def test_invalid_graphs_rejected():
    with pytest.raises(ValueError, match="leader"):
        simulate([SimDrone("A", "follower", "B"), SimDrone("B", "follower", "A")], ctrl(),
                 Constant(0.0), duration_s=1.0)
    with pytest.raises(ValueError, match=r"unknown drone .X."):
        simulate([SimDrone("L", "leader"), SimDrone("F", "follower", "X")], ctrl(),
                 Constant(0.0), duration_s=1.0)
    with pytest.raises(ValueError, match="cycle"):
        simulate([SimDrone("L", "leader"), SimDrone("A", "follower", "B"),
                  SimDrone("B", "follower", "A")], ctrl(), Constant(0.0), duration_s=1.0)
