"""How much the fast simulator's results moved between two code versions.

Simulates five cases and saves every series of their results; then compares two such files:

* ``chain``: the benchmark's three-drone chain, 60 s (nominal truth, no battery);
* ``lab_batt_delay``: the chain on the lab truth with batteries, one tick of delay, from the
  takeoff, the sigma guard, 30 s;
* ``proj_zeros``: the projection guard (radius 25: zero inside) started from zero parameters, lab truth, 20 s;
* ``endurance``: a solo MRAC drone (e-modification) on a small battery to its critical charge;
* ``pid_solo_100hz``: a solo PID drone at 100 Hz on a 2 ms plant substep, with a battery.

Run, once per checkout, then compare::

    PYTHONPATH=<before>/src python bench/bench_fastsim_diff.py save before.npz
    PYTHONPATH=<after>/src python bench/bench_fastsim_diff.py save after.npz
    python bench/bench_fastsim_diff.py compare before.npz after.npz

``compare`` prints, per case, "identical" or the largest absolute difference of any series
(NaN patterns, boolean series, the endurance end and the lengths must match exactly).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import numpy as np


def cases() -> dict:
    """The five cases: name -> function returning a :class:`swarmctl.sim.fastsim.SimResult`."""
    from swarmctl.control.dmrac import AdaptiveConfig
    from swarmctl.control.pid import PIDGains
    from swarmctl.control.reference import SquareWave
    from swarmctl.control.tuning import design_pid
    from swarmctl.sim.battery import BatteryParams
    from swarmctl.sim.fastsim import ControllerParams, EnduranceLimits, SimDrone, simulate
    from swarmctl.sim.plant import PAPER_VZ_DELAY_S, PAPER_VZ_DEN, PAPER_VZ_NUM, PlantParams
    from swarmctl.sim.truth import truth_preset

    res = design_pid(PAPER_VZ_NUM, PAPER_VZ_DEN, PAPER_VZ_DELAY_S)
    gains = PIDGains(res.kp, res.ki, res.kd, res.tau_f)

    def ctrl(**kw):
        return ControllerParams(gains, AdaptiveConfig.second_order(10.0, 0.8, **kw))

    def chain(truth=None, seeds=(0, 0, 0)):
        rng = np.random.default_rng(3)
        t = {} if truth is None else {"truth": truth}
        return [SimDrone("L", "leader", **t, seed=seeds[0]),
                SimDrone("F1", "follower", "L", PlantParams().with_spread(rng, 0.2), **t, seed=seeds[1]),
                SimDrone("F2", "follower", "F1", PlantParams(payload_kg=0.06).with_spread(rng, 0.2), **t,
                         seed=seeds[2])]

    lab = truth_preset("lab")
    square = SquareWave(0.5, 4.0)
    return {
        "chain": lambda: simulate(chain(), ctrl(), square, 50.0, 60.0),
        "lab_batt_delay": lambda: simulate(chain(lab, (1, 2, 3)), ctrl(guard="sigma"), square, 50.0, 30.0,
                                           delay_ticks=1, battery=BatteryParams(), takeoff=True),
        "proj_zeros": lambda: simulate(chain(lab, (1, 2, 3)), ControllerParams(
            gains, AdaptiveConfig.second_order(10.0, 0.8, guard="projection", theta_max=25.0), theta0="zeros"),
            square, 50.0, 20.0, takeoff=True),
        "endurance": lambda: simulate([SimDrone("M", "leader", truth=lab, solo_law="mrac", seed=5)],
                                      ctrl(guard="e_mod"), square, 50.0, 900.0,
                                      battery=BatteryParams(capacity_ah=0.2), takeoff=True,
                                      endurance=EnduranceLimits()),
        "pid_solo_100hz": lambda: simulate([SimDrone("P", "leader", truth=lab, seed=7)], ctrl(), SquareWave(0.3, 2.0),
                                           100.0, 20.0, plant_substep_s=0.002, battery=BatteryParams()),
    }


def save(path: str) -> None:
    """Simulate every case and save its series to ``path`` (``.npz``)."""
    arrays = {}
    for name, run in cases().items():
        t0 = time.perf_counter()
        res = run()
        print(f"{name}: {len(res.t)} ticks in {time.perf_counter() - t0:.3f} s, ended {res.ended}")
        for key, value in vars(res).items():
            if isinstance(value, np.ndarray):
                arrays[f"{name}/{key}"] = value
        for drone, g in res.gains.items():
            arrays[f"{name}/gains/{drone}"] = g
        arrays[f"{name}/ended"] = np.array(repr(res.ended))
    np.savez(path, **arrays)


def compare(path_a: str, path_b: str) -> int:
    """Print the differences of two saved files; 1 if a length, pattern or text differs."""
    a, b = np.load(path_a), np.load(path_b)
    worst: dict[str, float] = {}
    status = 0
    for key in a.files:
        case = key.split("/")[0]
        worst.setdefault(case, 0.0)
        x, y = a[key], b[key]
        if x.dtype.kind in "US" or x.dtype == bool or x.shape != y.shape:
            if x.shape != y.shape or not np.array_equal(x, y):
                print(f"{key}: differs ({x!r:.60} / {y!r:.60})")
                status = 1
            continue
        if not np.array_equal(x, y, equal_nan=True):
            if not np.array_equal(np.isnan(x), np.isnan(y)):
                print(f"{key}: NaN pattern differs")
                status = 1
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                worst[case] = max(worst[case], float(np.nanmax(np.abs(x - y))))
    for case, w in worst.items():
        print(f"{case}: {'identical' if w == 0.0 else f'max abs difference {w:.3g}'}")
    return status


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("save").add_argument("path")
    cmp = sub.add_parser("compare")
    cmp.add_argument("before")
    cmp.add_argument("after")
    args = parser.parse_args(argv)
    if args.command == "save":
        save(args.path)
        return 0
    return compare(args.before, args.after)


if __name__ == "__main__":
    sys.exit(main())
