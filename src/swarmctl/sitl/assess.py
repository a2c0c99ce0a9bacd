"""How well a PX4 SITL flight flew, judged on SIH's ground truth, not on what the agents measured.

A SITL run folder holds each drone's tick log (``<drone>.csv``, wall-clock ``t_s``, ``mode``) and
the truth the SITL fleet recorded (``px4/<drone>.truth.csv``, :data:`swarmctl.sitl.truth.
TRUTH_COLUMNS`, same wall clock). :func:`assess_drone` is pure (arrays in, numbers out);
:func:`assess_run` reads a run folder.

Measures (NED: altitude = -down):

* ``altitude_drift_m``: true altitude at the end of each full period of the square-wave profile
  minus the true altitude at the profile's start (the profile returns to its start altitude
  after every period, so a loop flying on a biased v_z drifts here);
* ``horizontal_drift_m``: largest true horizontal distance from the take-off point while the agent
  flies it (airborne, up to the end of its profile; ``horizontal_drift_with_landing_m`` includes
  PX4's own landing, whose position control is PX4's, not swarmctl's);
* ``true_sync_rms_mps``: RMS of the true v_z minus the in-neighbour's true v_z over the profile,
  whole and per half (the agents' own figure includes their measurement noise); the in-neighbour
  is the one followed at each moment (:mod:`swarmctl.live_graph`), and a follower whose graph
  changed also gets the RMS before its first change and from 1 s after its last
  (``true_sync_rms_before_change_mps``, ``true_sync_rms_after_change_mps``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from swarmctl.live_graph import neighbour_at, read_live_graph, segments

__all__ = ["assess_drone", "assess_run"]


def _interp(t_grid, t, y):
    return np.interp(t_grid, t, y, left=np.nan, right=np.nan)


def assess_drone(truth: dict, profile_t0_s: float, profile_t1_s: float, period_s: float,
                 takeoff_t_s: float, neighbour_truth: dict | None = None, grid_hz: float = 50.0) -> dict:
    """Ground-truth measures of one drone's flight.

    Parameters
    ----------
    truth : dict of str to ndarray
        Its recorded truth: ``t_s`` [s], ``north_m``, ``east_m``, ``down_m`` [m], ``vd_mps`` [m/s].
    profile_t0_s, profile_t1_s : float
        Start and end of its profile [s, wall clock].
    period_s : float
        Period of the square wave [s].
    takeoff_t_s : float
        A time before take-off (the vehicle on the ground) [s].
    neighbour_truth : dict or None
        The in-neighbour's truth (followers).
    grid_hz : float
        Resampling rate of the comparisons [Hz].

    Returns
    -------
    dict
        ``altitude_drift_m`` (list, one per completed period), ``max_abs_altitude_drift_m``,
        ``horizontal_drift_m``, ``horizontal_drift_with_landing_m``, and for a follower ``true_sync_rms_mps`` /
        ``true_sync_rms_first_half_mps`` / ``true_sync_rms_second_half_mps``.
    """
    t = np.asarray(truth["t_s"], float)
    alt = -np.asarray(truth["down_m"], float)
    n_periods = math.floor((profile_t1_s - profile_t0_s) / period_s + 0.02)  # the log ends within a tick
    alt0 = float(_interp([profile_t0_s], t, alt)[0])
    ends = np.minimum(profile_t0_s + period_s * np.arange(1, n_periods + 1), profile_t1_s)
    drift = [float(a - alt0) for a in _interp(ends, t, alt)]
    ne = np.column_stack([truth["north_m"], truth["east_m"]]).astype(float)
    home = np.array([_interp([takeoff_t_s], t, ne[:, k])[0] for k in range(2)])
    air = alt > 0.2

    def horizontal(mask):
        return float(np.max(np.hypot(*(ne[mask] - home).T))) if mask.any() else math.nan

    out = {"altitude_drift_m": drift,
           "max_abs_altitude_drift_m": float(np.max(np.abs(drift))) if drift else math.nan,
           "horizontal_drift_m": horizontal(air & (t <= profile_t1_s)),
           "horizontal_drift_with_landing_m": horizontal(air)}
    if neighbour_truth is not None:
        grid = np.arange(profile_t0_s, profile_t1_s, 1.0 / grid_hz)
        own = _interp(grid, t, np.asarray(truth["vd_mps"], float))
        nb = _interp(grid, np.asarray(neighbour_truth["t_s"], float), np.asarray(neighbour_truth["vd_mps"], float))
        err = own - nb
        ok = np.isfinite(err)
        half = grid < profile_t0_s + 0.5 * (profile_t1_s - profile_t0_s)

        def rms(mask):
            m = mask & ok
            return float(np.sqrt(np.mean(err[m] ** 2))) if m.any() else math.nan

        out.update({"true_sync_rms_mps": rms(np.ones_like(ok)), "true_sync_rms_first_half_mps": rms(half),
                    "true_sync_rms_second_half_mps": rms(~half)})
    return out


def assess_run(run_dir: Path, cfg) -> dict:
    """:func:`assess_drone` for every drone of a SITL run folder that has a recorded truth.

    Returns
    -------
    dict
        drone id -> measures (drones without a truth file or without a profile are left out).
    """
    from swarmctl.flight_log import read_log
    from swarmctl.graph import SwarmGraph

    run_dir = Path(run_dir)
    graph = SwarmGraph.from_config(cfg)
    truths, windows = {}, {}
    for d in cfg.drones:
        path = run_dir / "px4" / f"{d.id}.truth.csv"
        log_path = run_dir / f"{d.id}.csv"
        if not (path.exists() and log_path.exists()):
            continue
        truths[d.id] = {k: np.asarray(v, float) for k, v in read_log(path).items()}
        cols = read_log(log_path)
        t = np.asarray(cols["t_s"], float)
        prof = np.asarray(cols["mode"]) == "profile"
        if prof.sum() > 1:
            windows[d.id] = (float(t[prof][0]), float(t[prof][-1]), float(t[0]))
    live = read_live_graph(run_dir, cfg)
    out = {}
    for d in cfg.drones:
        if d.id not in truths or d.id not in windows:
            continue
        t0, t1, first = windows[d.id]
        nb = graph.in_neighbours(d.id)
        nb_truth = truths.get(nb[0]) if nb else None
        if d.id in live:  # the in-neighbour it followed at each moment
            nb_truth = _spliced(truths, truths[d.id]["t_s"], segments(nb[0] if nb else None, live[d.id]))
        out[d.id] = assess_drone(truths[d.id], t0, t1, cfg.profile.period_s, first, nb_truth)
        if d.id in live and nb_truth is not None:
            t_first, t_last = live[d.id][0]["t_s"], live[d.id][-1]["t_s"] + 1.0
            out[d.id]["true_sync_rms_before_change_mps"] = assess_drone(
                truths[d.id], t0, min(t1, t_first), cfg.profile.period_s, first, nb_truth).get("true_sync_rms_mps")
            if t_last < t1:
                out[d.id]["true_sync_rms_after_change_mps"] = assess_drone(
                    truths[d.id], t_last, t1, cfg.profile.period_s, first, nb_truth).get("true_sync_rms_mps")
    return out


def _spliced(truths: dict, t_s, segs) -> dict:
    """A neighbour "truth" on the times ``t_s``: the true v_z of the drone followed at each time
    (nan while it led or where that drone has no truth)."""
    t = np.asarray(t_s, float)
    who = neighbour_at(segs, t)
    vd = np.full(len(t), np.nan)
    for name in {n for n in who if n is not None}:
        if name in truths:
            m = who == name
            vd[m] = _interp(t[m], truths[name]["t_s"], np.asarray(truths[name]["vd_mps"], float))
    return {"t_s": t, "vd_mps": vd}
