"""``swarmctl experiment 1|2|3|4|5|all``: the paper's five experiments, their figures and Table I.

What each experiment flies (:func:`flights`), with the config's controller parameters, profile and
the airframe and truth (``sim:``) of its leader for the drones it adds:

1. *Baseline controllers* -- a PID drone and an MRAC drone (eq. 6a against an on-board reference
   model), homogeneous, each alone;
2. *Communication* -- a leader (PID) and a follower (eq. 6a, hearing the leader);
3. *MRAC-PID comparison* -- 20, 60, 80, 100, 120 g added: a PID drone carrying it alone, and a
   follower carrying it behind a nominal leader;
4. *Battery life* -- the PID drone and the MRAC drone of Experiment 1 fly the profile, repeated,
   until critical battery or lost tracking;
5. *Three-drone network* -- the config's own graph (the chain leader -> f1 -> f2: eq. 10 for f2).

A backend (:mod:`swarmctl.experiment_backends`: ``fast``, ``mock`` or ``sitl``) flies each flight; every
metric is computed here from the traces, the same way for every backend (:func:`drone_metrics`):

* overshoot [%] and settling time [s] as :func:`swarmctl.report.step_metrics` (mean over the
  reference steps; settling band +-10 % of the step -- the paper does not state its band);
* synchronization error: RMS of ``v_z`` minus the in-neighbour's ``v_z`` as received [m/s];
* control variance: variance of the normalized thrust over the profile (the paper's "normalized
  forces");
* *fails*: the RMS of ``v_z - v_z,m`` over any :data:`FAIL_WINDOW_S` (half a half-period of the
  profile) above :data:`FAIL_RMS_MPS`, ``v_z,m`` the reference model's response to the reference;
  or the flight ended before its profile did (a failsafe landed it: the altitude floor, lost
  synchronization, a climb that never settled, a neighbour that landed early; an endurance flight:
  lost tracking before critical battery). Time to failure is the profile time when it happens.
  Calibrated on the fast backend (``paper_lab.yaml``): every drone that tracks stays at 0.07-0.14
  m/s; one on the ground, or moving the wrong way, is at 0.3-0.6;
* Experiment 4 also: time until the flight ended and why, energy, voltage fluctuation;
* the longest gap between two log rows [s] (the loop period in simulated time; on a real-time
  backend it shows a starved agent: the last setpoint then holds for the whole gap).

Seeds change every drone's sensor noise and its airframe: each drone an experiment adds gets a
spread of at least :data:`SEED_SPREAD` (drag, thrust response, maximum thrust), drawn from its seed;
each metric is given as mean and standard deviation over seeds. Each flight with followers is
flown three times, once per follower law (``control.follower_law``): ``dmrac`` (the adaptive law),
``frozen`` (its adaptation off) and ``pid`` (the leader's PID tracking the in-neighbour's v_z);
Table I gives the two baselines beside the MRAC. Flights of the fast backend run in parallel on all cores.
``all`` writes one report (``report.md``, ``report.json`` and the figures) beside the paper's
published numbers, with the verdict on each of the paper's claims.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path

import numpy as np

from swarmctl.config import SwarmConfig
from swarmctl.experiment_backends import BACKENDS, DroneTrace, Flight
from swarmctl.report import step_metrics

#: Experiment 3's added masses [kg].
PAYLOADS_KG = (0.02, 0.06, 0.08, 0.10, 0.12)
#: A drone *fails* when the RMS of v_z - v_z of the reference model over ... [m/s]
FAIL_RMS_MPS = 0.2
#: ... a window this long [s] (half of the half-period of the shipped profile) exceeds FAIL_RMS_MPS.
FAIL_WINDOW_S = 1.0
#: Relative airframe spread (drag, thrust response, maximum thrust) of every drone an experiment adds, at least.
SEED_SPREAD = 0.1
#: A flight ended early when its profile is shorter than ``profile.duration_s`` by more than this [s]
#: (a follower starts and ends a tick per hop after the leader).
PROFILE_SLACK_S = 0.25
#: The follower laws each flight with followers is flown with (``control.follower_law``).
FOLLOWER_LAWS = ("dmrac", "frozen", "pid")
#: Table I's key prefix of each baseline follower law (``pid`` is the PID drone's: ``pidf``, PID follower).
BASELINE_KEYS = {"frozen": "frozen", "pid": "pidf"}
#: The experiments.
EXPERIMENTS = (1, 2, 3, 4, 5)

#: The paper's published numbers (Sec. "Comparative performance", Table I).
PAPER = {
    1: {"pid": {"overshoot_pct": 25.9, "settling_time_s": 0.53},
        "mrac": {"overshoot_pct": 26.4, "settling_time_s": 0.72}},
    2: {"pid": {"overshoot_pct": 13.94, "settling_time_s": 0.55},
        "mrac": {"overshoot_pct": 6.37, "settling_time_s": 0.8}, "lag_s": 0.1},
    3: {"pid": {"overshoot_pct": 12.13, "settling_time_s": 0.64},
        "mrac": {"overshoot_pct": 6.85, "settling_time_s": 0.71}, "pid_fails_kg": 0.12},
    4: {"pid_fails_s": 190.0, "pid": {"thrust_variance": 0.0020}, "mrac": {"thrust_variance": 0.0012}},
    5: {"f2": {"overshoot_pct": 35.57, "settling_time_s": 2.12}},
}

#: Which drone of each experiment is its Table I "PID" and "MRAC" (flight, drone).
TABLE_DRONES = {1: (("baseline", "pid"), ("baseline", "mrac")), 2: (("pair", "leader"), ("pair", "f1")),
                4: (("battery", "pid"), ("battery", "mrac"))}


# ---------------------------------------------------------------------------- what is flown

def _drone(template, drone_id: str, role: str, system_id: int, payload_kg: float, seed: int):
    sim = dataclasses.replace(template.sim, payload_kg=payload_kg, seed=seed,
                              spread=max(template.sim.spread, SEED_SPREAD))
    return dataclasses.replace(template, id=drone_id, role=role, system_id=system_id, mocap_body="",
                               url=f"udpin://0.0.0.0:{14540 + system_id - 1}", sim=sim)


def flights(number: int, cfg: SwarmConfig, seed: int = 0) -> list[Flight]:
    """The flights of experiment ``number`` with ``seed`` (0: the config's own seeds).

    Drones added by an experiment copy the config's leader (its ``sim:`` airframe, truth and
    battery), with their payload and a seed of ``leader seed + 100 seed + k``.
    """
    lead = cfg.leader
    base = lead.sim.seed + 100 * seed

    # The mock flies without motion capture; on SITL the config's mocap is the vehicles' ground
    # truth (its EKF2 parameters fuse it: without it PX4's height estimate has no reference).
    mocap = cfg.mocap if cfg.backend == "sitl" else dataclasses.replace(cfg.mocap, source="none")

    def swarm(name, drones, edges, solo=None, endurance=False) -> Flight:
        return Flight(name, dataclasses.replace(cfg, drones=drones, edges=edges, mocap=mocap),
                      solo=solo or {}, endurance=endurance)

    def with_baselines(fl: Flight) -> list[Flight]:
        """The flight, then the same with each baseline follower law (its name suffixed)."""
        out = [fl]
        for law in FOLLOWER_LAWS[1:]:
            out.append(dataclasses.replace(fl, name=f"{fl.name}-{law}", cfg=dataclasses.replace(
                fl.cfg, control=dataclasses.replace(fl.cfg.control, follower_law=law))))
        return out

    if number in (1, 4):
        pid, mrac = _drone(lead, "pid", "leader", 1, 0.0, base), _drone(lead, "mrac", "follower", 2, 0.0, base + 1)
        name = "baseline" if number == 1 else "battery"
        fl = swarm(name, [pid, mrac], ["pid -> mrac"], {"pid": "pid", "mrac": "mrac"}, endurance=number == 4)
        return with_baselines(fl)[:2] if number == 1 else [fl]  # the PID drone is its own PID baseline
    if number == 2:
        return with_baselines(swarm("pair", [_drone(lead, "leader", "leader", 1, 0.0, base),
                                             _drone(lead, "f1", "follower", 2, 0.0, base + 1)], ["leader -> f1"]))
    if number == 3:
        out = []
        for k, kg in enumerate(PAYLOADS_KG):
            g = f"{kg * 1000:.0f}g"
            out.append(swarm(f"pid-{g}", [_drone(lead, "pid", "leader", 1, kg, base + 10 * k)], [], {"pid": "pid"}))
            out += with_baselines(swarm(f"mrac-{g}", [_drone(lead, "leader", "leader", 1, 0.0, base + 10 * k + 1),
                                                      _drone(lead, "f1", "follower", 2, kg, base + 10 * k + 2)],
                                        ["leader -> f1"]))
        return out
    if number == 5:
        drones = [dataclasses.replace(d, sim=dataclasses.replace(d.sim, seed=d.sim.seed + 100 * seed))
                  for d in cfg.drones]
        return with_baselines(swarm("chain", drones, list(cfg.edges)))
    raise ValueError(f"no experiment {number!r}; the paper has {EXPERIMENTS}")


# ---------------------------------------------------------------------------- metrics

def reference_response(cfg: SwarmConfig, t_s: np.ndarray, r_mps: np.ndarray) -> np.ndarray:
    """``v_z`` of the config's reference model (eq. 2) driven by ``r`` at the times ``t_s`` [m/s]."""
    from swarmctl.control.dmrac import ReferenceModel

    d = cfg.control.dmrac
    ref = ReferenceModel(np.array(d.a_m), np.array(d.b_m))
    x = np.zeros(2)
    out = np.zeros(len(t_s))
    for k in range(len(t_s)):
        if k:
            x = ref.step(x, r_mps[k - 1], max(float(t_s[k] - t_s[k - 1]), 1e-4))
        out[k] = x[0]
    return out


def first_failure_s(t_s: np.ndarray, error: np.ndarray, bound_mps: float = FAIL_RMS_MPS,
                    window_s: float = FAIL_WINDOW_S) -> float | None:
    """Time [s] at the end of the first window of ``window_s`` whose RMS ``error`` exceeds
    ``bound_mps``, or None if none does (windows end from ``t_s[0] + window_s`` on)."""
    ok = np.isfinite(error)
    t, e = np.asarray(t_s, float)[ok], np.asarray(error, float)[ok]
    if len(t) < 2:
        return None
    c = np.concatenate([[0.0], np.cumsum(e * e)])
    start = np.searchsorted(t, t - window_s + 1e-9)
    n = np.arange(1, len(t) + 1) - start
    rms = np.sqrt((c[1:] - c[start]) / n)
    bad = np.flatnonzero((t >= t[0] + window_s - 1e-9) & (rms > bound_mps))
    return float(t[bad[0]]) if len(bad) else None


def lag_s(t_s: np.ndarray, y: np.ndarray, y_ahead: np.ndarray, max_lag_s: float = 0.5) -> float | None:
    """Delay [s] of ``y`` behind ``y_ahead`` (both sampled at ``t_s``): the shift that best aligns them."""
    ok = np.isfinite(y) & np.isfinite(y_ahead)
    if ok.sum() < 10:
        return None
    dt = float(np.median(np.diff(t_s)))
    a, b = y[ok] - np.mean(y[ok]), y_ahead[ok] - np.mean(y_ahead[ok])
    shifts = range(0, max(1, round(max_lag_s / dt)) + 1)
    err = [float(np.mean((a[k:] - b[:len(b) - k]) ** 2)) for k in shifts]
    return float(int(np.argmin(err)) * dt)


def drone_metrics(tr: DroneTrace, cfg: SwarmConfig, leader: DroneTrace | None = None,
                  endurance: bool = False) -> dict:
    """Every metric of one drone's trace (module docstring for the definitions).

    ``leader``: the swarm leader's trace, for a follower's RMS error to it and its lag behind it
    (the shift of ``v_z`` that best matches the leader's, searched up to 0.5 s). ``endurance``: an
    endurance flight (its profile ends at critical battery, not at ``profile.duration_s``).
    """
    from swarmctl.endurance import voltage_fluctuation

    t, vz, r = tr.t_s, tr.vz_mps, tr.r_mps
    if len(t) < 3:
        return {"law": tr.law, "error": "no profile in the log", "end": tr.end, "fails": True,
                "time_to_failure_s": 0.0, "failure": f"no profile: {tr.end}"}
    over, settle, steps = step_metrics(t, vz, r)
    err = vz - reference_response(cfg, t, r)
    fail_t = first_failure_s(t, err)
    failure = None if fail_t is None else (
        f"v_z error to the reference model {FAIL_RMS_MPS:g} m/s RMS over {FAIL_WINDOW_S:g} s at {fail_t:.1f} s")
    short = (tr.end.startswith("tracking failed") if endurance else
             float(t[-1] - t[0]) < cfg.profile.duration_s - PROFILE_SLACK_S)
    if short and (fail_t is None or fail_t > float(t[-1])):
        fail_t, failure = float(t[-1]), f"ended at {t[-1]:.1f} s of the profile: {tr.end}"
    thrust = tr.thrust_norm
    lim = cfg.control.thrust
    power = np.where(np.isfinite(tr.battery_v * tr.battery_current_a), tr.battery_v * tr.battery_current_a, 0.0)
    out = {
        "law": tr.law, "end": tr.end, "profile_s": float(t[-1] - t[0]), "steps": steps,
        "overshoot_pct": over, "settling_time_s": settle,
        "rms_tracking_mps": float(np.sqrt(np.mean(err ** 2))),
        "fails": fail_t is not None, "time_to_failure_s": fail_t, "failure": failure,
        "thrust_variance": float(np.var(thrust)), "thrust_mean": float(np.mean(thrust)),
        "thrust_p5": float(np.percentile(thrust, 5)), "thrust_p95": float(np.percentile(thrust, 95)),
        "saturated_fraction": float(np.mean((thrust >= lim.thrust_max - 1e-6) | (thrust <= lim.thrust_min + 1e-6))),
        "energy_wh": float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t)) / 3600.0),
        "voltage_fluctuation_std_v": voltage_fluctuation(t, tr.battery_v)["std_v"],
        "gain_norm_end": float(tr.gain_norm[-1]),
        "max_tick_gap_s": float(np.max(np.diff(t))),
    }
    nb = np.isfinite(tr.nb_vz_mps)
    if nb.any():
        e = (vz - tr.nb_vz_mps)[nb]
        half = len(e) // 2
        out["rms_sync_neighbour_mps"] = float(np.sqrt(np.mean(e ** 2)))
        out["rms_sync_first_half_mps"] = float(np.sqrt(np.mean(e[:half] ** 2)))
        out["rms_sync_second_half_mps"] = float(np.sqrt(np.mean(e[half:] ** 2)))
    if leader is not None and len(leader.t_s) > 2:
        inside = (t >= leader.t_s[0]) & (t <= leader.t_s[-1])
        lead_vz = np.where(inside, np.interp(t, leader.t_s, leader.vz_mps), np.nan)
        e = (vz - lead_vz)[inside]
        out["rms_sync_leader_mps"] = float(np.sqrt(np.mean(e ** 2))) if len(e) else None
        out["lag_to_leader_s"] = lag_s(t, vz, lead_vz)
    return out


def _stats(values: list) -> dict:
    """Mean, standard deviation and count of the finite numbers among ``values`` (booleans: fraction)."""
    vals = [float(v) for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    if not vals:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(np.mean(vals)), "std": float(np.std(vals)), "n": len(vals)}


def aggregate(per_seed: list[dict]) -> dict:
    """``{flight: {drone: {metric: stats}}}`` over seeds from per-seed ``{flight: {drone: metrics}}``."""
    out: dict = {}
    for res in per_seed:
        for fl, drones in res.items():
            for d, m in drones.items():
                slot = out.setdefault(fl, {}).setdefault(d, {})
                for k, v in m.items():
                    if isinstance(v, (int, float, bool)) or v is None or k in ("law", "end"):
                        slot.setdefault(k, []).append(v)
    for drones in out.values():
        for d, m in drones.items():
            drones[d] = {k: (v if k in ("law", "end") else _stats(v)) for k, v in m.items()}
    return out


# ---------------------------------------------------------------------------- running

def _fly_job(job):
    backend, flight, out_dir = job
    return BACKENDS[backend](flight, out_dir)


def run_experiments(numbers, cfg: SwarmConfig, backend: str = "fast", seeds: int = 1,
                    out_dir: Path | None = None, processes: int | None = None) -> dict:
    """Fly ``numbers`` with ``seeds`` seeds on ``backend``; per-seed metrics, statistics and traces.

    Returns
    -------
    dict
        ``{number: {"flights": [...], "per_seed": [{flight: {drone: metrics}}], "stats": ...}}``
        and, under ``"_traces"``, the seed-0 traces ``{number: {flight: {drone: DroneTrace}}}``.
    """
    jobs, keys = [], []
    for n in numbers:
        for s in range(seeds):
            for fl in flights(n, cfg, s):
                where = Path(out_dir or ".") / "flights" / f"exp{n}" / f"seed{s}" / fl.name
                jobs.append((backend, fl, where))
                keys.append((n, s, fl))
    t0 = time.perf_counter()
    if backend == "fast" and len(jobs) > 1:
        import multiprocessing

        with multiprocessing.get_context("fork").Pool(processes or os.cpu_count()) as pool:
            results = pool.map(_fly_job, jobs, chunksize=1)
    else:
        results = [_fly_job(j) for j in jobs]
    wall_s = time.perf_counter() - t0
    out: dict = {"_traces": {}, "_wall_s": wall_s, "_flights": len(jobs)}
    for (n, s, fl), traces in zip(keys, results, strict=True):
        e = out.setdefault(n, {"per_seed": [{} for _ in range(seeds)]})
        lead = fl.cfg.leader.id
        e["per_seed"][s][fl.name] = {
            d: drone_metrics(tr, cfg, traces[lead] if d != lead and d not in fl.solo and lead not in fl.solo else None,
                             endurance=fl.endurance)
            for d, tr in traces.items()}
        if s == 0:
            out["_traces"].setdefault(n, {})[fl.name] = traces
    for n in numbers:
        out[n]["stats"] = aggregate(out[n]["per_seed"])
    return out


def _table_drones(n: int, metrics: dict) -> tuple[tuple[str, str], tuple[str, str]]:
    """(flight, drone) of experiment ``n``'s Table I "PID" and "MRAC" (5: the deepest follower)."""
    if n == 5:
        followers = sorted(d for d in metrics.get("chain", {}) if d != "leader")
        return ("chain", "leader"), ("chain", followers[-1] if followers else "leader")
    return TABLE_DRONES[n]


def table_row(n: int, metrics: dict) -> dict:
    """Experiment ``n``'s Table I row from one seed's ``{flight: {drone: metrics}}``.

    PID and MRAC overshoot, settling time, thrust variance, time to failure and profile length,
    the MRAC drone's RMS sync error, and whether each fails (Experiment 3: averages over the
    payloads, and the payloads at which each fails).
    """
    def pick(flight, drone, key):
        return metrics.get(flight, {}).get(drone, {}).get(key)

    def baselines(row: dict, flight: str, drone: str) -> dict:
        """The MRAC drone flown frozen (``frozen_*``) and as a PID follower (``pidf_*``): the flight's
        baseline variants."""
        for law in FOLLOWER_LAWS[1:]:
            for k in ("overshoot_pct", "settling_time_s", "rms_sync_neighbour_mps", "rms_sync_leader_mps", "fails"):
                row[f"{BASELINE_KEYS[law]}_{k}"] = pick(f"{flight}-{law}", drone, k)
        return row

    if n == 3:
        def over_payloads(prefix, drone, key):
            vals = [pick(f"{prefix}-{kg * 1000:.0f}g", drone, key) for kg in PAYLOADS_KG]
            vals = [v for v in vals if v is not None]
            return float(np.mean(vals)) if vals else None
        who = {"pid": ("pid", "pid"), "mrac": ("mrac", "f1")}
        row = {f"{law}_{k}": over_payloads(p, d, k) for law, (p, d) in who.items()
               for k in ("overshoot_pct", "settling_time_s", "thrust_variance")}
        row["mrac_sync_mps"] = over_payloads("mrac", "f1", "rms_sync_neighbour_mps")
        for law, (p, d) in who.items():
            row[f"{law}_fails_at"] = [f"{kg * 1000:.0f} g" for kg in PAYLOADS_KG
                                      if pick(f"{p}-{kg * 1000:.0f}g", d, "fails")]
        for law in FOLLOWER_LAWS[1:]:
            key = BASELINE_KEYS[law]
            for k in ("overshoot_pct", "settling_time_s", "rms_sync_neighbour_mps", "rms_sync_leader_mps"):
                vals = [pick(f"mrac-{kg * 1000:.0f}g-{law}", "f1", k) for kg in PAYLOADS_KG]
                vals = [v for v in vals if v is not None]
                row[f"{key}_{k}"] = float(np.mean(vals)) if vals else None
            row[f"{key}_fails_at"] = [f"{kg * 1000:.0f} g" for kg in PAYLOADS_KG
                                      if pick(f"mrac-{kg * 1000:.0f}g-{law}", "f1", "fails")]
        return row
    pid, mrac = _table_drones(n, metrics)
    row = {f"{law}_{k}": pick(*who, k) for law, who in (("pid", pid), ("mrac", mrac))
           for k in ("overshoot_pct", "settling_time_s", "thrust_variance", "time_to_failure_s", "profile_s",
                     "fails")}
    row["mrac_sync_mps"] = pick(*mrac, "rms_sync_neighbour_mps")
    return baselines(row, *mrac)


def table_stats(n: int, per_seed: list[dict]) -> dict:
    """Table I row of experiment ``n`` over seeds: numbers as ``{mean, std, n}`` (booleans: the
    fraction of seeds), lists of payloads merged (those at which any seed failed)."""
    rows = [table_row(n, m) for m in per_seed]
    out = {}
    for key in rows[0]:
        vals = [r[key] for r in rows]
        if isinstance(vals[0], list):
            out[key] = [p for p in (f"{kg * 1000:.0f} g" for kg in PAYLOADS_KG) if any(p in v for v in vals)]
        else:
            out[key] = _stats(vals)
    return out


def override(cfg: SwarmConfig, truth: str | None = None, duration_s: float | None = None) -> SwarmConfig:
    """``cfg`` with every drone's truth preset replaced (its overrides dropped) and/or the profile length."""
    from swarmctl.config import ConfigError, TruthConfig
    from swarmctl.sim.truth import TRUTH_PRESETS

    if truth is not None:
        if truth not in TRUTH_PRESETS:
            raise ConfigError([("--truth", f"unknown preset {truth!r}; known: {', '.join(TRUTH_PRESETS)}")], cfg.path)
        cfg = dataclasses.replace(cfg, drones=[dataclasses.replace(d, sim=dataclasses.replace(
            d.sim, truth=TruthConfig(preset=truth))) for d in cfg.drones])
    if duration_s is not None:
        cfg = dataclasses.replace(cfg, profile=dataclasses.replace(cfg.profile, duration_s=duration_s))
    return cfg

