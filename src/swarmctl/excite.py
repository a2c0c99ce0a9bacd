"""``swarmctl excite --graph FILE --id DRONE``: the identification flight (paper Sec. "System
Identification").

The drone climbs to the profile's start altitude and holds it with its closed altitude loop
(altitude P -> v_z PID), while a pseudo-random binary sequence is added to the vertical force the
loop commands (``dF_z`` [N], NED). Every failsafe of a normal flight stays armed (altitude and
velocity bounds, telemetry, mocap, battery, Ctrl-C lands). Every control tick is logged to
``<drone>.csv`` with the commanded force ``u_n`` (loop + excitation), the excitation ``exc_n``,
the normalized thrust and the measured ``vz_mps``, in mode ``excite``; ``swarmctl identify`` reads
it. The data are closed-loop: the loop reacts to what the excitation does, which is why the
identification uses a closed-loop method (PBSID_opt).

Band: a PRBS switching at most every ``T_c`` has a flat spectrum up to about ``0.44 / T_c`` Hz
(-3 dB). The default ``T_c`` puts that edge at ``--band-max-rps`` (20 rad/s: the paper's
identification covers 0-10 rad/s and its verification 2-20 rad/s; the loop shaping needs the
model around the 5 rad/s crossover). The lowest frequency is set by the length of the flight.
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
from swarmctl.control.reference import PRBS
from swarmctl.control.thrust import GRAVITY_MPS2
from swarmctl.ident.excitation import prbs_band_rps, prbs_clock_period_s

#: Default excitation amplitude as a fraction of the nominal hover force ``m_nom g``.
DEFAULT_AMPLITUDE_FRACTION = 0.12

#: The excitation counts as flown when it lasted at least this fraction of ``--duration``.
COMPLETE_FRACTION = 0.95


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl excite``."""
    parser.add_argument("--graph", required=True, metavar="FILE", help="swarm config YAML")
    parser.add_argument("--id", required=True, help="which drone of the config flies the excitation")
    parser.add_argument("--duration", type=float, default=60.0, metavar="S",
                        help="length of the excitation [s] (default 60)")
    parser.add_argument("--amplitude-n", type=float, default=None, metavar="N",
                        help=f"PRBS amplitude on dF_z [N] (default {DEFAULT_AMPLITUDE_FRACTION:g} x m_nom g)")
    parser.add_argument("--band-max-rps", type=float, default=20.0, metavar="RAD_S",
                        help="upper edge of the excited band [rad/s] (sets the PRBS clock; default 20)")
    parser.add_argument("--seed", type=int, default=1, help="PRBS seed (default 1)")
    parser.add_argument("--broker", default=None, metavar="URL", help="MQTT broker (default: the config's/embedded)")
    parser.add_argument("--runs", default="runs", metavar="DIR", help="parent folder of run folders")
    parser.add_argument("--yes", action="store_true", help="backend hardware: arm without asking")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def design_prbs(cfg: SwarmConfig, duration_s: float, amplitude_n: float | None, band_max_rps: float,
                seed: int) -> PRBS:
    """The excitation: a PRBS whose clock is the loop period rounded so its -3 dB edge is at
    ``band_max_rps``, amplitude ``amplitude_n`` [N] (default a fraction of ``m_nom g``).

    Raises
    ------
    ValueError
        A non-positive duration, amplitude or band, or a band above what the loop rate can carry.
    """
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ValueError(f"--duration must be > 0 s, got {duration_s!r}")
    if not (band_max_rps > 0 and math.isfinite(band_max_rps)):
        raise ValueError(f"--band-max-rps must be > 0, got {band_max_rps!r}")
    dt = 1.0 / cfg.loop_rate_hz
    clock = max(1, round(prbs_clock_period_s(band_max_rps) / dt)) * dt
    if prbs_band_rps(clock) < 0.8 * band_max_rps:  # the clock cannot be shorter than one loop period
        raise ValueError(f"--band-max-rps {band_max_rps:g} rad/s needs a PRBS clock below one loop period "
                         f"({dt * 1e3:g} ms at {cfg.loop_rate_hz:g} Hz)")
    if amplitude_n is None:
        amplitude_n = DEFAULT_AMPLITUDE_FRACTION * cfg.control.thrust.mass_nominal_kg * GRAVITY_MPS2
    if not (amplitude_n > 0 and math.isfinite(amplitude_n)):
        raise ValueError(f"--amplitude-n must be > 0 N, got {amplitude_n!r}")
    return PRBS(amplitude=float(amplitude_n), clock_period_s=clock, duration_s=float(duration_s), seed=seed)


def run(args: argparse.Namespace) -> int:
    """Fly the excitation; the exit status of :mod:`swarmctl.outcome` (0: flew it whole and landed;
    2 also on bad input)."""
    from swarmctl.cli_checks import confirm_real_vehicles
    from swarmctl.fly import run_and_report

    cfg = load_swarm(args.graph)
    cfg.drone(args.id)  # KeyError names the known ids
    try:
        prbs = design_prbs(cfg, args.duration, args.amplitude_n, args.band_max_rps, args.seed)
    except ValueError as err:
        print(f"swarmctl excite: {err}", file=sys.stderr)
        return 2
    if not confirm_real_vehicles("swarmctl excite", cfg, yes=args.yes, dry_run=False):
        return 2
    return run_and_report("swarmctl excite", cfg, Path(args.runs), args.json, lambda run_dir: excite(
        cfg, args.id, prbs, run_dir, args.broker, progress=not args.quiet))


async def excite(cfg: SwarmConfig, drone_id: str, prbs: PRBS, run_dir: Path, broker: str | None,
                 progress: bool = True) -> dict:
    """Fly ``drone_id`` with the excitation; the summary (also in ``run_dir``)."""
    from swarmctl.agent import Agent
    from swarmctl.fly import flight_environment, run_agents

    async with flight_environment(cfg, run_dir, broker) as url:
        agent = Agent(cfg, drone_id, url, run_dir, solo="excite", excitation=prbs)
        results = await run_agents([agent], "swarmctl excite", _progress(agent, prbs) if progress else None)
    return summarize(run_dir, cfg, drone_id, prbs, results)


async def _progress(agent, prbs: PRBS) -> None:
    t0 = time.monotonic()
    while True:
        await asyncio.sleep(1.0)
        st = agent.link.state
        done = ""
        core = agent.core
        if agent.mode == "excite" and core.profile_t0 is not None:
            done = f" {min(100.0, 100 * (time.monotonic() - core.profile_t0) / prbs.duration_s):3.0f} %"
        exc = core.exc_n if core is not None else 0.0
        print(f"\r[{time.monotonic() - t0:6.1f} s] {agent.drone.id}:{agent.mode}{done} alt {-st.z_m:.2f} m "
              f"vz {st.vz_mps:+.2f} m/s exc {exc:+.2f} N", end="   ", file=sys.stderr, flush=True)


def summarize(run_dir: Path, cfg: SwarmConfig, drone_id: str, prbs: PRBS, results: dict) -> dict:
    """What the excitation flight recorded; writes summary.json and summary.md."""
    from swarmctl.flight_log import read_log
    from swarmctl.report import _clean

    res = results.get(drone_id, {})
    cols = read_log(run_dir / f"{drone_id}.csv")
    mode = np.asarray(cols.get("mode", []))
    sel = mode == "excite"
    entry = {"mode": res.get("mode", "unknown"), "reason": res.get("reason", ""),
             "landed": bool(res.get("landed", False)), "crashed": bool(res.get("crashed", False)),
             "took_off": bool(cols.get("t_s")), "excite_samples": int(sel.sum())}
    if sel.sum() > 1:
        t = np.asarray(cols["t_s"])[sel]
        vz = np.asarray(cols["vz_mps"])[sel]
        u = np.asarray(cols["u_n"])[sel]
        alt = -np.asarray(cols["z_m"])[sel]
        entry.update({"excite_duration_s": float(t[-1] - t[0]), "rate_hz": float((len(t) - 1) / (t[-1] - t[0])),
                      "vz_std_mps": float(np.nanstd(vz)), "u_std_n": float(np.nanstd(u)),
                      "altitude_range_m": [float(np.nanmin(alt)), float(np.nanmax(alt))],
                      "thrust_mean": float(np.nanmean(np.asarray(cols["thrust_norm"])[sel]))})
    entry["completed"] = entry.get("excite_duration_s", 0.0) >= COMPLETE_FRACTION * prbs.duration_s
    summary = _clean({"swarm": cfg.swarm, "experiment": "excite", "drone": drone_id,
                      "excitation": {"kind": "prbs", "amplitude_n": prbs.amplitude,
                                     "clock_period_s": prbs.clock_period_s, "duration_s": prbs.duration_s,
                                     "seed": prbs.seed,
                                     "band_edge_rps": prbs_band_rps(prbs.clock_period_s)},
                      "drones": {drone_id: entry}, "log": str(run_dir / f"{drone_id}.csv"),
                      "all_landed": entry["landed"] and entry["mode"] == "landed"})
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    (run_dir / "summary.md").write_text(_markdown(summary))
    return summary


def _markdown(s: dict) -> str:
    e = s["drones"][s["drone"]]
    x = s["excitation"]
    lines = [f"# Excitation flight: {s['drone']} of {s['swarm']}", "",
             f"PRBS on dF_z: amplitude {x['amplitude_n']:.3g} N, clock {x['clock_period_s'] * 1e3:.0f} ms "
             f"(flat to ~{x['band_edge_rps']:.1f} rad/s), {x['duration_s']:g} s, seed {x['seed']}.", "",
             f"- ended: {e['mode']} ({e['reason']})",
             f"- excitation samples: {e['excite_samples']}"
             + (f" over {e['excite_duration_s']:.1f} s at {e['rate_hz']:.1f} Hz" if "rate_hz" in e else ""),
             ]
    if "vz_std_mps" in e:
        lo, hi = e["altitude_range_m"]
        lines += [f"- v_z std {e['vz_std_mps']:.3f} m/s, dF_z std {e['u_std_n']:.3f} N, mean thrust "
                  f"{e['thrust_mean']:.3f}, altitude {lo:.2f}..{hi:.2f} m"]
    lines += ["", f"Next: `swarmctl identify {s['log']}`", ""]
    return "\n".join(lines)
