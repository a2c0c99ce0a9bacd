"""Flight metrics as the paper reports them, the run summary, and the plots.

Metrics (computed over the ``profile`` part of each drone's tick log):

* overshoot [%]: for every step of the reference, the largest excursion of v_z beyond the new
  reference value, in the direction of the step, relative to the step size; averaged over steps;
* settling time [s]: time after a step until v_z enters and stays in a band of +-10 % of the
  step size around the new value (the paper's "stabilization time"; the band is ours: the paper
  does not state it); averaged over steps that settle;
* RMS synchronization error [m/s] to the in-neighbour (as received at each tick, so it includes
  the bus delay) and to the leader (leader's logged v_z interpolated at the follower's tick
  times), over the whole profile, its first half and its second half;
* variance of the control action: of the normalized thrust (the paper's "normalized forces")
  and of dF_z [N^2];
* minimum battery voltage [V].
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from swarmctl.flight_log import read_log
from swarmctl.live_graph import read_live_graph

SETTLING_BAND = 0.10

#: Tolerance of "flew its whole profile" [s]: the leader's profile lasted the configured duration
#: minus this, and every follower was still in its profile this close to the leader's end (a
#: follower may enter late, while its chain reaches it, but must not leave early).
PROFILE_SLACK_S = 1.0


def _arr(cols: dict, name: str) -> np.ndarray:
    return np.asarray(cols.get(name, []), dtype=float)


def _delay_quantiles(delay_s: np.ndarray) -> dict:
    """``nb_delay_p50_s``, ``nb_delay_p99_s``, ``nb_delay_max_s`` of the in-neighbour state a
    follower flew on, tick by tick [s] (NaN without samples)."""
    if not len(delay_s):
        return {"nb_delay_p50_s": math.nan, "nb_delay_p99_s": math.nan, "nb_delay_max_s": math.nan}
    p50, p99 = np.quantile(delay_s, [0.5, 0.99])
    return {"nb_delay_p50_s": float(p50), "nb_delay_p99_s": float(p99), "nb_delay_max_s": float(np.max(delay_s))}


def step_metrics(t: np.ndarray, y: np.ndarray, r: np.ndarray) -> tuple[float, float, int]:
    """Mean overshoot [%], mean settling time [s] and number of steps of ``y`` tracking ``r``.

    Parameters
    ----------
    t, y, r : ndarray, shape (N,)
        Time [s], response and reference (same units).
    """
    if len(t) < 3:
        return math.nan, math.nan, 0
    edges = np.flatnonzero(np.abs(np.diff(r)) > 1e-9) + 1
    bounds = [*edges.tolist(), len(t)]
    overs, settles = [], []
    for k, start in enumerate(bounds[:-1]):
        end = bounds[k + 1]
        r_old, r_new = r[start - 1], r[start]
        size = r_new - r_old
        seg_y, seg_t = y[start:end], t[start:end]
        if len(seg_y) < 3 or abs(size) < 1e-6:
            continue
        excess = (seg_y - r_new) * np.sign(size)
        overs.append(max(0.0, float(np.max(excess))) / abs(size) * 100.0)
        outside = np.flatnonzero(np.abs(seg_y - r_new) > SETTLING_BAND * abs(size))
        if len(outside) == 0:
            settles.append(0.0)
        elif outside[-1] < len(seg_y) - 1:
            settles.append(float(seg_t[outside[-1] + 1] - seg_t[0]))
    def mean(v):
        return (float(np.mean(v)) if v else math.nan)
    return mean(overs), mean(settles), len(overs)


#: A flight whose ticks ran this late (p99 of the interval between ticks over the loop period) was
#: starved of CPU: its quality figures say what the machine did, not what the controllers can.
STARVED_P99_RATIO = 1.25


def tick_timing(tick_dt_s: np.ndarray, period_s: float) -> dict:
    """How regularly a drone's loop ticked in its profile: ``tick_p50_ms``, ``tick_p99_ms``,
    ``tick_max_ms`` of the interval between ticks, ``ticks_late`` (more than 1.5 periods), and
    ``starved`` (p99 above :data:`STARVED_P99_RATIO` periods)."""
    dt = tick_dt_s[np.isfinite(tick_dt_s) & (tick_dt_s > 0)]
    if not len(dt):
        return {"tick_p50_ms": math.nan, "tick_p99_ms": math.nan, "tick_max_ms": math.nan, "ticks_late": 0,
                "starved": False}
    p50, p99 = np.quantile(dt, [0.5, 0.99])
    return {"tick_p50_ms": 1e3 * float(p50), "tick_p99_ms": 1e3 * float(p99), "tick_max_ms": 1e3 * float(np.max(dt)),
            "ticks_late": int(np.sum(dt > 1.5 * period_s)), "starved": bool(p99 > STARVED_P99_RATIO * period_s)}


def _rms(v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v ** 2))) if len(v) else math.nan


def _halves(t: np.ndarray, e: np.ndarray) -> tuple[float, float]:
    if len(t) < 2:
        return math.nan, math.nan
    mid = t[0] + (t[-1] - t[0]) / 2
    return _rms(e[t < mid]), _rms(e[t >= mid])


def summarize(run_dir: Path, cfg, results: dict | None = None, formats: tuple[str, ...] | None = None) -> dict:
    """Compute the per-drone metrics from the logs in ``run_dir``; write summary.json/.md and plots.

    Parameters
    ----------
    run_dir : Path
        Folder with ``<drone>.csv`` logs.
    cfg : SwarmConfig
        The flown swarm.
    results : dict, optional
        drone id -> :class:`swarmctl.agent.AgentResult`-like dict (mode, reason, landed).
    formats : tuple of str, optional
        Figure formats (default :data:`swarmctl.run_plots.FORMATS`: png, svg, pdf); empty: none.
    """
    from swarmctl.graph import SwarmGraph

    run_dir = Path(run_dir)
    graph = SwarmGraph.from_config(cfg)
    leader = cfg.leader.id
    logs = {d.id: read_log(run_dir / f"{d.id}.csv") for d in cfg.drones if (run_dir / f"{d.id}.csv").exists()}
    lead = logs.get(leader, {})
    lead_mode = np.asarray(lead.get("mode", []))
    lead_t = _arr(lead, "t_s")[lead_mode == "profile"] if len(lead_mode) else np.array([])
    lead_vz = _arr(lead, "vz_mps")[lead_mode == "profile"] if len(lead_mode) else np.array([])
    drones = {}
    for d in cfg.drones:
        cols = logs.get(d.id)
        entry: dict = {"role": d.role, "hears": graph.in_neighbours(d.id), "law": graph.law(d.id)}
        if results and d.id in results:
            entry.update(results[d.id])
        entry["took_off"] = bool(cols and cols.get("t_s"))  # tick rows are written only once armed
        if not entry["took_off"]:
            entry["error"] = "no log rows"
            drones[d.id] = entry
            continue
        mode = np.asarray(cols["mode"])
        prof = mode == "profile"
        t, vz, r = _arr(cols, "t_s")[prof], _arr(cols, "vz_mps")[prof], _arr(cols, "r_mps")[prof]
        over, settle, steps = step_metrics(t, vz, r)
        thrust, u = _arr(cols, "thrust_norm")[prof], _arr(cols, "u_n")[prof]
        bat = _arr(cols, "battery_v")
        entry.update({
            "profile_s": float(t[-1] - t[0]) if len(t) > 1 else 0.0,
            "log_rows": len(cols["t_s"]),
            "overshoot_pct": over, "settling_time_s": settle, "steps": steps,
            "thrust_variance": float(np.var(thrust)) if len(thrust) else math.nan,
            "u_variance_n2": float(np.var(u)) if len(u) else math.nan,
            "min_battery_v": float(np.nanmin(bat)) if np.any(np.isfinite(bat)) else math.nan,
            "hold_ticks": int(np.sum(mode == "hold")),
            **tick_timing(_arr(cols, "tick_dt_s")[prof], 1.0 / cfg.loop_rate_hz),
        })
        if d.role == "follower":
            delay = _arr(cols, "nb_delay_s")[prof] if "nb_delay_s" in cols else np.array([])  # older logs: none
            entry.update(_delay_quantiles(delay[np.isfinite(delay)]))
            e_nb = _arr(cols, "sync_err_mps")[prof]
            entry["rms_sync_neighbour_mps"] = _rms(e_nb)
            entry["rms_sync_neighbour_first_half_mps"], entry["rms_sync_neighbour_second_half_mps"] = _halves(t, e_nb)
            if len(lead_t) > 1 and len(t):
                inside = (t >= lead_t[0]) & (t <= lead_t[-1])
                e_l = np.full(len(t), np.nan)
                e_l[inside] = vz[inside] - np.interp(t[inside], lead_t, lead_vz)
                entry["rms_sync_leader_mps"] = _rms(e_l)
                entry["rms_sync_leader_first_half_mps"], entry["rms_sync_leader_second_half_mps"] = _halves(t, e_l)
        drones[d.id] = entry
    summary = {"swarm": cfg.swarm, "config": cfg.path, "run_dir": str(run_dir),
               "loop_rate_hz": cfg.loop_rate_hz, "profile": {
                   "kind": cfg.profile.kind, "amplitude_mps": cfg.profile.amplitude_mps,
                   "period_s": cfg.profile.period_s, "duration_s": cfg.profile.duration_s},
               "settling_band": SETTLING_BAND, "drones": drones}
    lead_start = float(lead_t[0]) if len(lead_t) else math.nan
    summary["graph_changes"] = sorted(
        ({"drone": name, **c, "t_profile_s": c["t_s"] - lead_start}
         for name, cs in read_live_graph(run_dir, cfg).items() for c in cs), key=lambda c: c["t_s"])
    if any((run_dir / "px4" / f"{d.id}.truth.csv").exists() for d in cfg.drones):
        from swarmctl.sitl.assess import assess_run

        summary["ground_truth"] = assess_run(run_dir, cfg)
    (run_dir / "summary.json").write_text(json.dumps(_clean(summary), indent=2))
    (run_dir / "summary.md").write_text(markdown(summary))
    from swarmctl.run_plots import FORMATS, plot_run

    formats = FORMATS if formats is None else formats
    if formats:
        plot_run(run_dir, cfg, logs, formats)
    return _clean(summary)


def _ms(seconds: float | None) -> float | None:
    return None if seconds is None else 1e3 * seconds


def _clean(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def markdown(summary: dict) -> str:
    """The summary as a Markdown table."""
    def f(v, fmt):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)

    lines = [f"# Flight summary: {summary['swarm']}", "",
             f"Config `{summary['config']}`, loop {summary['loop_rate_hz']:g} Hz, profile "
             f"{summary['profile']['kind']} ±{summary['profile']['amplitude_mps']:g} m/s, period "
             f"{summary['profile']['period_s']:g} s, {summary['profile']['duration_s']:g} s. Settling band "
             f"±{summary['settling_band']:.0%} of the step.", "",
             "| drone | role | law | end | overshoot % | settling s | RMS sync nb m/s (1st/2nd half) | "
             "RMS sync leader m/s | var thrust | min V |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, d in summary["drones"].items():
        nb = (f"{f(d.get('rms_sync_neighbour_mps'), '.3f')} ({f(d.get('rms_sync_neighbour_first_half_mps'), '.3f')}"
              f"/{f(d.get('rms_sync_neighbour_second_half_mps'), '.3f')})") if d["role"] == "follower" else "-"
        lines.append(f"| {name} | {d['role']} | {d['law']} | {d.get('mode', '-')} | "
                     f"{f(d.get('overshoot_pct'), '.1f')} | {f(d.get('settling_time_s'), '.2f')} | {nb} | "
                     f"{f(d.get('rms_sync_leader_mps'), '.3f')} | {f(d.get('thrust_variance'), '.5f')} | "
                     f"{f(d.get('min_battery_v'), '.2f')} |")
    reasons = [f"- {n}: {d.get('mode', '?')} — {d.get('reason', '')}" for n, d in summary["drones"].items()]
    delays = [f"- {n}: p50 {f(_ms(d.get('nb_delay_p50_s')), '.0f')} / p99 {f(_ms(d.get('nb_delay_p99_s')), '.0f')} / "
              f"max {f(_ms(d.get('nb_delay_max_s')), '.0f')} ms" for n, d in summary["drones"].items()
              if d.get("nb_delay_p50_s") is not None]
    if delays:
        reasons += ["", "## Age of the in-neighbour state flown on (receiver's wall clock minus sender's stamp)", "",
                    *delays]
    timing = [f"- {n}: p50 {f(d.get('tick_p50_ms'), '.1f')} / p99 {f(d.get('tick_p99_ms'), '.1f')} / max "
              f"{f(d.get('tick_max_ms'), '.1f')} ms, {d.get('ticks_late', 0)} ticks late"
              + (" -- STARVED: its figures measure the machine, not the controllers" if d.get("starved") else "")
              for n, d in summary["drones"].items() if d.get("tick_p50_ms") is not None]
    if timing:
        reasons += ["", f"## Tick timing in the profile (period {1e3 / summary['loop_rate_hz']:.0f} ms)", "", *timing]
    truth = []
    if summary.get("ground_truth"):
        truth = ["", "## Ground truth (SIH, not what the agents measured)", "",
                 "| drone | max altitude drift per period m | horizontal drift m (with PX4's landing) | "
                 "true sync RMS m/s (1st/2nd half) |",
                 "|---|---|---|---|"]
        for name, g in summary["ground_truth"].items():
            sync = "-" if g.get("true_sync_rms_mps") is None else (
                f"{f(g['true_sync_rms_mps'], '.3f')} ({f(g.get('true_sync_rms_first_half_mps'), '.3f')}/"
                f"{f(g.get('true_sync_rms_second_half_mps'), '.3f')})")
            if g.get("true_sync_rms_before_change_mps") is not None:
                sync += (f"; before/after its graph changed {f(g['true_sync_rms_before_change_mps'], '.3f')}/"
                         f"{f(g.get('true_sync_rms_after_change_mps'), '.3f')}")
            landing = f(g.get('horizontal_drift_with_landing_m'), '.3f')
            truth.append(f"| {name} | {f(g.get('max_abs_altitude_drift_m'), '.3f')} | "
                         f"{f(g.get('horizontal_drift_m'), '.3f')} ({landing}) | {sync} |")
    changes = [f"- {f(c.get('t_profile_s'), '.2f')} s into the profile: {c['drone']} "
               + (f"follows {c['neighbour']}" if c["event"] == "attach" else "takes the lead")
               + f" (was {c.get('previous') or '-'}): {c.get('reason', '')}" for c in summary.get("graph_changes", [])]
    if changes:
        changes = ["", "## Graph changes (the live graph: re-attachments, successions)", "", *changes]
    return "\n".join([*lines, "", "## How each drone ended", *reasons, *changes, *truth, ""])



def flew_whole_profile(run_dir: Path, cfg) -> dict[str, bool]:
    """Per drone: did it fly the whole profile? From the tick logs (``mode`` and ``t_s`` columns).

    The leader must have been in ``profile`` for ``profile.duration_s`` (less
    :data:`PROFILE_SLACK_S`); a follower must have still been in ``profile`` within
    :data:`PROFILE_SLACK_S` of the leader's last profile tick. When a successor took the lead
    (:mod:`swarmctl.live_graph`), the profile ends with the successor's last profile tick.
    """
    spans: dict[str, tuple[float, float] | None] = {}
    for d in cfg.drones:
        path = Path(run_dir) / f"{d.id}.csv"
        cols = read_log(path) if path.exists() else {}
        t = [float(ts) for ts, m in zip(cols.get("t_s", []), cols.get("mode", []), strict=True) if m == "profile"]
        spans[d.id] = (t[0], t[-1]) if t else None
    lead = spans.get(cfg.leader.id)
    heirs = [name for name, cs in read_live_graph(run_dir, cfg).items() if any(c["event"] == "lead" for c in cs)]
    if lead is not None and heirs:  # a successor ended the leader's profile: its end is the profile's
        lead = (lead[0], max([lead[1], *(span[1] for h in heirs if (span := spans.get(h)))]))
    if lead is None or lead[1] - lead[0] < cfg.profile.duration_s - PROFILE_SLACK_S:
        return dict.fromkeys(spans, False)
    return {name: span is not None and span[1] >= lead[1] - PROFILE_SLACK_S for name, span in spans.items()}


def flight_summary(run_dir: Path, cfg, results: dict, dry_run: bool = False,
                   formats: tuple[str, ...] | None = None) -> dict:
    """The summary of a ``swarmctl fly`` run (:func:`summarize`, then per drone ``flew_profile`` =
    ``completed``, and ``all_landed`` / ``all_flew_profile``), written to ``summary.json``.

    A drone that failed before takeoff is on the ground and disarmed, but it did not land: it
    counts against ``all_landed``. In a dry run nothing flies and every drone must be ``checked``.
    ``formats``: the figures' (:func:`summarize`).
    """
    summary = summarize(run_dir, cfg, results, formats)
    for name, flew in flew_whole_profile(run_dir, cfg).items():
        summary["drones"][name]["flew_profile"] = summary["drones"][name]["completed"] = flew
    summary["all_landed"] = len(results) == len(cfg.drones) and all(
        r.get("landed") and r.get("mode") == "landed" for r in results.values())
    summary["all_flew_profile"] = all(e["flew_profile"] for e in summary["drones"].values())
    if dry_run:
        summary["dry_run"] = True
        summary["all_landed"] = len(results) == len(cfg.drones) and all(
            r.get("landed") and r.get("mode") == "checked" for r in results.values())
        summary["all_flew_profile"] = summary["all_landed"]
    (Path(run_dir) / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
