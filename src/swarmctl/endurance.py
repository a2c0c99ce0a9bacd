"""``swarmctl endurance --graph FILE``: the battery-endurance experiment (paper Experiment 4).

Each chosen drone flies the square-wave profile, repeated, until its battery reaches the
critical threshold or its tracking fails (|v_z - v_z of the reference model| above a bound
for a time), then lands. ``--controller pid`` flies the config's leader with its PID,
``dmrac`` the first follower with the adaptive law (eq. 6a) against an on-board reference
model, ``both`` the two side by side, independently, as in the paper.

Every control tick (the loop rate, 50 Hz by default; battery telemetry raised to 10 Hz) is
appended to ``<drone>.csv``, flushed at least every second: a crash, even SIGKILL, loses at
most the last second and leaves the file readable. The summary gives time to failure or to
critical battery, energy used, variance of the control action and voltage-fluctuation
statistics; the plots show voltage and force over time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from swarmctl.config import SwarmConfig, load_swarm
from swarmctl.flight_log import read_log

#: Moving-average window for the voltage-fluctuation statistics [s].
FLUCTUATION_WINDOW_S = 5.0

#: How an endurance flight ends as the experiment means it to (the landing reasons the agent
#: writes, :meth:`swarmctl.agent.Agent._check_endurance`); any other landing is a failsafe.
END_REASONS = ("critical battery", "tracking failed", "endurance cap")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl endurance``."""
    parser.add_argument("--graph", required=True, metavar="FILE", help="swarm config YAML")
    parser.add_argument("--controller", choices=("pid", "dmrac", "both"), default="both",
                        help="pid: the leader alone; dmrac: the first follower alone; both: side by side")
    parser.add_argument("--broker", default=None, metavar="URL", help="MQTT broker (default: embedded)")
    parser.add_argument("--runs", default="runs", metavar="DIR", help="parent folder of run folders")
    parser.add_argument("--critical", type=float, default=0.07, metavar="FRACTION",
                        help="land at this remaining charge (PX4 BAT_CRIT_THR default 0.07)")
    parser.add_argument("--tracking-error", type=float, default=0.3, metavar="MPS",
                        help="tracking fails above this |v_z error| [m/s] ...")
    parser.add_argument("--tracking-time", type=float, default=3.0, metavar="S", help="... held this long [s]")
    parser.add_argument("--max-duration", type=float, default=3600.0, metavar="S", help="safety cap [s]")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def chosen_drones(cfg: SwarmConfig, controller: str) -> dict[str, str]:
    """drone id -> solo law ('pid' | 'mrac') for the ``--controller`` choice."""
    followers = [d.id for d in cfg.drones if d.role == "follower"]
    if controller in ("dmrac", "both") and not followers:
        raise SystemExit(f"swarmctl endurance: {cfg.path} has no follower to fly the DMRAC")
    out = {}
    if controller in ("pid", "both"):
        out[cfg.leader.id] = "pid"
    if controller in ("dmrac", "both"):
        out[followers[0]] = "mrac"
    return out


def run(args: argparse.Namespace) -> int:
    """Fly the endurance experiment; the exit status of :mod:`swarmctl.outcome` (0: every drone
    flew until its end condition — critical battery, tracking failure, the cap — and landed)."""
    from swarmctl.agent import EnduranceLimits
    from swarmctl.fly import run_and_report

    cfg = load_swarm(args.graph)
    drones = chosen_drones(cfg, args.controller)
    limits = EnduranceLimits(args.critical, args.tracking_error, args.tracking_time, args.max_duration)
    return run_and_report("swarmctl endurance", cfg, Path(args.runs), args.json, lambda run_dir: endurance(
        cfg, drones, limits, run_dir, args.broker, progress=not args.quiet))


async def endurance(cfg: SwarmConfig, drones: dict[str, str], limits, run_dir: Path, broker: str | None,
                    progress: bool = True) -> dict:
    """Fly ``drones`` (id -> solo law) until their end conditions; summary written to ``run_dir``."""
    from swarmctl.agent import Agent
    from swarmctl.fly import flight_environment, run_agents

    async with flight_environment(cfg, run_dir, broker) as url:
        agents = [Agent(cfg, d, url, run_dir, solo=law, endurance=limits) for d, law in drones.items()]
        results = await run_agents(agents, "swarmctl endurance", _progress(agents) if progress else None)
    return summarize(run_dir, cfg, drones, results)


async def _progress(agents) -> None:
    t0 = time.monotonic()
    while True:
        await asyncio.sleep(1.0)
        parts = []
        for a in agents:
            st = a.link.state
            rem = f"{st.battery_remaining:.0%}" if math.isfinite(st.battery_remaining) else "-"
            parts.append(f"{a.drone.id}({a.law_kind}):{a.mode} {st.battery_v:.2f} V {rem}")
        print(f"\r[{time.monotonic() - t0:7.1f} s] " + " | ".join(parts), end="   ", file=sys.stderr, flush=True)


def voltage_fluctuation(t_s: np.ndarray, v: np.ndarray, window_s: float = FLUCTUATION_WINDOW_S) -> dict:
    """Statistics of the voltage about its moving average (the paper's "voltage fluctuations").

    Parameters
    ----------
    t_s, v : ndarray, shape (N,)
        Time [s] and battery voltage [V].
    window_s : float
        Moving-average window [s].

    Returns
    -------
    dict
        ``std_v``: standard deviation of V minus its moving average [V]; ``p2p_v``: 99th minus
        1st percentile of that residual [V]; ``max_step_v``: largest change between samples [V].
    """
    ok = np.isfinite(v)
    t_s, v = t_s[ok], v[ok]
    if len(v) < 3:
        return {"std_v": math.nan, "p2p_v": math.nan, "max_step_v": math.nan}
    dt = max(float(np.median(np.diff(t_s))), 1e-3)
    n = max(1, round(window_s / dt))
    kernel = np.ones(n) / n
    trend = np.convolve(np.pad(v, (n // 2, n - 1 - n // 2), mode="edge"), kernel, mode="valid")
    resid = v - trend
    return {"std_v": float(np.std(resid)), "p2p_v": float(np.percentile(resid, 99) - np.percentile(resid, 1)),
            "max_step_v": float(np.max(np.abs(np.diff(v))))}


def landing_reason(run_dir: Path, drone_id: str) -> str:
    """Why the drone's agent first switched to ``land`` (its event log), "" if it never did."""
    from swarmctl.flight_log import read_events

    path = Path(run_dir) / f"{drone_id}.events.jsonl"
    events = read_events(path) if path.exists() else []
    return next((e.get("reason", "") for e in events if e.get("event") == "mode" and e.get("new") == "land"), "")


def summarize(run_dir: Path, cfg: SwarmConfig, drones: dict[str, str], results: dict) -> dict:
    """Per-drone endurance metrics from the logs; writes summary.json, summary.md, voltage_force.png."""
    out = {}
    logs = {}
    for d, law in drones.items():
        cols = read_log(run_dir / f"{d}.csv")
        logs[d] = cols
        res = results.get(d, {})
        entry = {"controller": "PID" if law == "pid" else "DMRAC (eq. 6a, on-board reference model)",
                 "mode": res.get("mode", "unknown"), "reason": res.get("reason", ""),
                 "landed": bool(res.get("landed", False)), "crashed": bool(res.get("crashed", False)),
                 "took_off": bool(cols.get("t_s")),
                 "completed": landing_reason(run_dir, d).startswith(END_REASONS)}
        if cols.get("t_s"):
            t = np.asarray(cols["t_s"])
            mode = np.asarray(cols["mode"])
            prof = mode == "profile"
            v, i = np.asarray(cols["battery_v"]), np.asarray(cols["battery_current_a"])
            power = np.where(np.isfinite(v * i), v * i, 0.0)
            energy_wh = float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t)) / 3600.0)
            thrust = np.asarray(cols["thrust_norm"])[prof]
            entry.update({
                "time_to_end_s": float(t[prof][-1] - t[prof][0]) if prof.sum() > 1 else 0.0,
                "energy_wh": energy_wh,
                "thrust_variance": float(np.var(thrust)) if len(thrust) else math.nan,
                "thrust_mean": float(np.mean(thrust)) if len(thrust) else math.nan,
                "min_battery_v": float(np.nanmin(v)) if np.any(np.isfinite(v)) else math.nan,
                "final_remaining": float(np.asarray(cols["battery_remaining"])[-1]),
                "voltage_fluctuation": voltage_fluctuation(t[prof], v[prof]),
                "log_rows": len(t),
            })
        out[d] = entry
    summary = {"swarm": cfg.swarm, "experiment": "endurance", "drones": out,
               "all_landed": all(e["landed"] for e in out.values())}
    from swarmctl.report import _clean

    summary = _clean(summary)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    (run_dir / "summary.md").write_text(_markdown(summary))
    _plot(run_dir, logs, drones)
    return summary


def _markdown(summary: dict) -> str:
    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    lines = [f"# Endurance: {summary['swarm']}", "",
             "| drone | controller | end | time s | energy Wh | var thrust | min V | V fluct. std |",
             "|---|---|---|---|---|---|---|---|"]
    for d, e in summary["drones"].items():
        fl = e.get("voltage_fluctuation") or {}
        lines.append(f"| {d} | {e['controller']} | {e['mode']} | {f(e.get('time_to_end_s'), '.1f')} | "
                     f"{f(e.get('energy_wh'), '.3f')} | {f(e.get('thrust_variance'), '.5f')} | "
                     f"{f(e.get('min_battery_v'), '.2f')} | {f(fl.get('std_v'), '.4f')} |")
    lines += ["", *[f"- {d}: {e['reason']}" for d, e in summary["drones"].items()], ""]
    return "\n".join(lines)


def _plot(run_dir: Path, logs: dict, drones: dict) -> None:
    """``voltage_force.{png,svg,pdf}``: normalized force and battery voltage of each drone (the
    figure conventions of :mod:`swarmctl.run_plots`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from swarmctl.run_plots import FORMATS, PNG_DPI, WIDTH_IN

    fig, (ax_f, ax_v) = plt.subplots(2, 1, figsize=(WIDTH_IN, 5.0), sharex=True, layout="constrained")
    fig.suptitle(f"{Path(run_dir).name}: endurance, force and battery voltage", fontsize=10)
    t0 = min((c["t_s"][0] for c in logs.values() if c.get("t_s")), default=0.0)
    for d, cols in logs.items():
        if not cols.get("t_s"):
            continue
        t = np.asarray(cols["t_s"]) - t0
        label = f"{d} ({'PID' if drones[d] == 'pid' else 'DMRAC'})"
        ax_f.plot(t, cols["thrust_norm"], lw=0.8, label=label)
        ax_v.plot(t, cols["battery_v"], lw=0.8)
    ax_f.set_ylabel("normalized force [0..1]")
    ax_v.set_ylabel("battery voltage [V]")
    ax_v.set_xlabel("time [s]")
    for ax in (ax_f, ax_v):
        ax.grid(True, alpha=0.3)
    fig.legend(loc="outside lower center", ncols=max(1, len(logs)), frameon=False, fontsize=8)
    for fmt in FORMATS:
        fig.savefig(run_dir / f"voltage_force.{fmt}", dpi=PNG_DPI if fmt == "png" else None)
    plt.close(fig)
