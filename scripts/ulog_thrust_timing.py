"""When does the thrust a PX4 SITL ULog records begin to act?  Three measurements on one log.

    python scripts/ulog_thrust_timing.py RUN/px4/inst0/log/<date>/<time>.ulg
    python scripts/ulog_thrust_timing.py LOG.ulg --t-start 10 --t-end 90

1. **Stamps**: the logging interval of ``vehicle_thrust_setpoint`` and of
   ``vehicle_local_position_groundtruth``, and the offset between the two in each logger pass.
2. **Lateness after arrival**: ``vehicle_attitude_setpoint`` is published by the MAVLink receiver
   when an offboard setpoint arrives (its stamp is the arrival); for each logged one, how long
   after its arrival the same thrust value first appears in ``vehicle_thrust_setpoint``.
3. **Against the physics** (SIH only): the thrust SIH applies is in its ground-truth acceleration,
   ``u_f = (g - a_z - (SIH_KDV / SIH_MASS) v_z) / (4 SIH_T_MAX / SIH_MASS)`` (tilt neglected),
   ``u_f`` the command through SIH's first-order motor lag ``SIH_T_TAU``.  The logged thrust is
   shifted by ``tau`` (held from ``stamp + tau``), lagged at 1 ms steps, and regressed on ``u_f``:
   the ``tau`` with the smallest residual is when the logged thrust begins to act relative to its
   stamp (negative: before it).

Measured on two ``swarmctl excite`` SITL flights in docs/identification.md ("Two real SITL
excitation flights").  Reads the log only; not part of the test suite.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

GRAVITY_MPS2 = 9.80665
TOPICS = ["vehicle_thrust_setpoint", "vehicle_attitude_setpoint", "vehicle_local_position_groundtruth"]


def seconds(ulog, data) -> np.ndarray:
    """Time stamps of a topic [s] from the log start."""
    return (data["timestamp"].astype(np.int64) - int(ulog.start_timestamp)) * 1e-6


def stamp_report(t_thrust_s: np.ndarray, t_truth_s: np.ndarray) -> str:
    """Median logging intervals [ms] and the thrust-minus-truth stamp offset of each logger pass."""
    n = min(t_thrust_s.size, t_truth_s.size)
    offsets, counts = np.unique(np.round(1e3 * (t_thrust_s[:n] - t_truth_s[:n]), 3), return_counts=True)
    top = ", ".join(f"{o:g} ms x {c}" for o, c in sorted(zip(offsets, counts, strict=True), key=lambda x: -x[1])[:3])
    return (f"stamps: vehicle_thrust_setpoint every {1e3 * np.median(np.diff(t_thrust_s)):.3g} ms, "
            f"ground truth every {1e3 * np.median(np.diff(t_truth_s)):.3g} ms (medians); "
            f"thrust minus truth stamp in the same logger pass: {top}")


def lateness_after_arrival_s(t_arrival_s, thrust_arrival, t_thrust_s, thrust, look_ahead: int = 3) -> np.ndarray:
    """For each arrival-stamped setpoint, how long after it the same value first appears in the thrust log [s].

    Parameters
    ----------
    t_arrival_s, thrust_arrival : ndarray
        ``vehicle_attitude_setpoint`` stamps [s] and normalized thrusts.
    t_thrust_s, thrust : ndarray
        ``vehicle_thrust_setpoint`` stamps [s] and normalized thrusts.
    look_ahead : int
        Logged thrust samples searched after each arrival.

    Returns
    -------
    ndarray
        One lateness per setpoint found [s] (setpoints whose value is not in the next
        ``look_ahead`` samples -- superseded before the logger wrote them -- are left out).
    """
    out = []
    for t, value in zip(t_arrival_s, thrust_arrival, strict=True):
        k = int(np.searchsorted(t_thrust_s, t - 1e-9))
        for i in range(k, min(k + look_ahead, t_thrust_s.size)):
            if abs(thrust[i] - value) < 1e-6:
                out.append(t_thrust_s[i] - t)
                break
    return np.asarray(out)


def lagged(t_s: np.ndarray, u: np.ndarray, tau_s: float, t_out_s: np.ndarray, lag_s: float,
           step_s: float = 1e-3) -> np.ndarray:
    """``u`` held from ``t_s + tau_s`` on, through a first-order lag ``lag_s`` (Euler, ``step_s``), at ``t_out_s``."""
    fine = np.arange(t_out_s[0] - 1.0, t_out_s[-1] + step_s, step_s)
    held = u[np.clip(np.searchsorted(t_s + tau_s, fine, side="right") - 1, 0, u.size - 1)]
    out = np.empty_like(held)
    state, a = float(held[0]), step_s / lag_s
    for i, v in enumerate(held):
        state += a * (v - state)
        out[i] = state
    return np.interp(t_out_s, fine, out)


def physics_scan(t_thrust_s, thrust, t_truth_s, az_mps2, vz_mps, params: dict,
                 taus_s) -> list[tuple[float, float, float]]:
    """``(tau [s], slope, residual rms)`` of the logged thrust shifted by each ``tau``, against SIH's thrust."""
    mass, kdv = float(params["SIH_MASS"]), float(params["SIH_KDV"])
    u_f = (GRAVITY_MPS2 - az_mps2 - kdv / mass * vz_mps) / (4.0 * float(params["SIH_T_MAX"]) / mass)
    rows = []
    for tau in taus_s:
        x = lagged(t_thrust_s, thrust, tau, t_truth_s, float(params["SIH_T_TAU"]))
        a = np.column_stack([x, np.ones_like(x)])
        coef = np.linalg.lstsq(a, u_f, rcond=None)[0]
        rows.append((float(tau), float(coef[0]), float(np.std(u_f - a @ coef))))
    return rows


def main(argv: list[str] | None = None) -> int:
    """Print the three measurements of the module docstring for one ULog."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("ulog", help="PX4 SITL ULog (.ulg)")
    ap.add_argument("--t-start", type=float, default=10.0, help="first time used [s from log start] (default 10)")
    ap.add_argument("--t-end", type=float, default=90.0, help="last time used [s from log start] (default 90)")
    args = ap.parse_args(argv)
    from pyulog import ULog

    try:
        ulog = ULog(args.ulog, message_name_filter_list=TOPICS)
        th, att, gt = (ulog.get_dataset(name).data for name in TOPICS)
    except (OSError, ValueError, IndexError, KeyError) as err:
        print(f"{args.ulog}: cannot read {', '.join(TOPICS)} ({err})", file=sys.stderr)
        return 2
    t_th, thrust = seconds(ulog, th), -th["xyz[2]"].astype(float)
    t_att, thrust_att = seconds(ulog, att), -att["thrust_body[2]"].astype(float)
    t_gt = seconds(ulog, gt)
    print(stamp_report(t_th, t_gt))

    lo, hi = args.t_start, args.t_end
    win = (t_att > lo) & (t_att < hi)
    late = 1e3 * lateness_after_arrival_s(t_att[win], thrust_att[win], t_th, thrust)
    values, counts = np.unique(np.round(late), return_counts=True)
    print(f"lateness after arrival ({lo:g}..{hi:g} s): {late.size} of {int(win.sum())} arrival-stamped setpoints "
          f"found in the thrust log; mean {late.mean():.1f} ms; "
          + ", ".join(f"{v:g} ms x {c}" for v, c in zip(values, counts, strict=True)))

    params = ulog.initial_parameters
    if not all(k in params for k in ("SIH_MASS", "SIH_KDV", "SIH_T_MAX", "SIH_T_TAU")):
        print("no SIH parameters in the log: physics scan skipped")
        return 0
    g = (t_gt > lo) & (t_gt < hi)
    rows = physics_scan(t_th, thrust, t_gt[g], gt["az"][g].astype(float), gt["vz"][g].astype(float), params,
                        np.arange(-0.032, 0.0161, 0.004))
    best = min(rows, key=lambda r: r[2])
    print("against the physics (tau: logged thrust held from stamp + tau):")
    for tau, slope, rms in rows:
        mark = "  <- best" if tau == best[0] else ""
        print(f"  tau {1e3 * tau:+5.0f} ms  slope {slope:.4f}  residual rms {rms:.5f}{mark}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
