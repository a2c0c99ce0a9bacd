"""The report of ``swarmctl experiment``: Table I beside the paper's (with the adaptation-off and
PID-follower baselines), per-experiment tables, the paper's figures, and a verdict on each of the
paper's claims computed from the run (why the model differs is analysed in docs/results.md, on the
numbers: the tool does not print explanations it did not measure).

Written to the report folder: ``report.md``, ``report.json`` (every metric, per seed and as
statistics) and one PNG per figure of the paper (seed 0).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from swarmctl.config import SwarmConfig
from swarmctl.experiments import (
    FAIL_RMS_MPS,
    FAIL_WINDOW_S,
    PAPER,
    PAYLOADS_KG,
    reference_response,
    table_stats,
)
from swarmctl.report import SETTLING_BAND, _clean


def _pm(stats: dict | None, fmt: str = ".2f") -> str:
    """``mean ± std`` (``mean`` alone for one seed, ``-`` when missing)."""
    if not stats or stats.get("mean") is None:
        return "-"
    m, s, n = stats["mean"], stats["std"], stats["n"]
    return f"{m:{fmt}}" if n < 2 else f"{m:{fmt}} ± {s:{fmt}}"


def _f(v, fmt: str = ".2f") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _get(stats: dict, flight: str, drone: str, key: str):
    return (stats.get(flight, {}).get(drone, {}).get(key) or {}).get("mean")


def _means(row: dict) -> dict:
    """A :func:`table_stats` row with each statistic replaced by its mean."""
    return {k: (v.get("mean") if isinstance(v, dict) else v) for k, v in row.items()}


#: "Lower overshoot" means lower by more than this [percentage points] (the paper's margins: 5-7 points).
LOWER_BY_PCT = 1.0


def _lower(mrac_pct: float, pid_pct: float) -> bool:
    return mrac_pct < pid_pct - LOWER_BY_PCT


def claims(res: dict) -> list[dict]:
    """Each of the paper's claims on the experiments run: what the paper says, what was measured, verdict.

    ``reproduced`` is True or False, or None when a number it needs is missing (a flight that did
    not fly its profile).
    """
    out = []

    def add(key, exp, claim, paper, here, need, test):
        ok = None if any(v is None for v in need) else bool(test(*need))
        out.append({"key": key, "experiment": exp, "claim": claim, "paper": paper, "here": here,
                    "reproduced": ok})

    rows = {n: _means(table_stats(n, res[n]["per_seed"])) for n in (1, 2, 3, 4, 5) if n in res}
    pid_os = [rows[n]["pid_overshoot_pct"] for n in (1, 2, 3) if n in rows]
    if pid_os:
        add("pid_range", "1-3", "PID overshoot in the paper's range", "12.1-25.9 %",
            ", ".join(f"{_f(v, '.1f')} %" for v in pid_os), pid_os, lambda *v: all(12.0 <= x <= 26.0 for x in v))
    if 1 in rows:
        r = rows[1]
        need = [r["mrac_overshoot_pct"], r["mrac_settling_time_s"], r["pid_overshoot_pct"], r["pid_settling_time_s"]]
        add("exp1_mrac_slower", 1, "MRAC alone overshoots more and settles later than the PID",
            "26.4 % / 0.72 s vs 25.9 % / 0.53 s",
            f"{_f(need[0], '.1f')} % / {_f(need[1])} s vs {_f(need[2], '.1f')} % / {_f(need[3])} s", need,
            lambda mo, ms, po, ps: ms > ps and mo >= po - 2.0)
    if 2 in res:
        r, st = rows[2], res[2]["stats"]
        need = [r["mrac_overshoot_pct"], r["pid_overshoot_pct"]]
        add("exp2_follower_lower", 2, "the follower (eq. 6a) overshoots less than the leader (PID; by > 1 point)",
            "6.37 % vs 13.94 %", f"{_f(need[0], '.1f')} % vs {_f(need[1], '.1f')} %", need, _lower)
        lag = _get(st, "pair", "f1", "lag_to_leader_s")
        add("exp2_lag", 2, "the follower synchronizes, about 0.1 s behind the leader", "~0.1 s",
            f"{_f(lag)} s behind, RMS error {_f(_get(st, 'pair', 'f1', 'rms_sync_leader_mps'), '.3f')} m/s",
            [lag], lambda x: 0.05 <= x <= 0.2)
    if 3 in res:
        r, st = rows[3], res[3]["stats"]
        need = [r["mrac_overshoot_pct"], r["pid_overshoot_pct"]]
        add("exp3_mrac_lower", 3, "with added mass the MRAC overshoots less than the PID (by > 1 point; "
            "mean of 20-120 g)",
            "6.85 % vs 12.13 %", f"{_f(need[0], '.1f')} % vs {_f(need[1], '.1f')} %", need, _lower)
        need = [_get(st, "mrac-120g", "f1", "overshoot_pct"), _get(st, "pid-120g", "pid", "overshoot_pct")]
        add("exp3_mrac_lower", 3, "... and at +120 g", "PID fails (MRAC tracks)",
            f"MRAC {_f(need[0], '.1f')} % vs PID {_f(need[1], '.1f')} %", need, _lower)
        add("exp3_pid_fails", 3, "the PID fails to track at 120 g, the MRAC tracks", "PID fails at 120 g",
            f"PID fails at: {', '.join(r['pid_fails_at']) or 'none'}; MRAC fails at: "
            f"{', '.join(r['mrac_fails_at']) or 'none'}", [r["pid_fails_at"], r["mrac_fails_at"]],
            lambda p, m: "120 g" in p and "120 g" not in m)
    if 4 in res:
        r, st = rows[4], res[4]["stats"]
        ends = {d: (st.get("battery", {}).get(d, {}).get("end") or ["?"])[0] for d in ("pid", "mrac")}
        add("exp4_pid_first", 4, "on battery the PID fails first (~190 s) while the MRAC still tracks",
            "PID fails at ~190 s",
            f"PID: {ends['pid']}; MRAC: {ends['mrac']}", [r["pid_profile_s"], r["mrac_profile_s"]],
            lambda *_: (r["pid_fails"] or 0) > 0.5 and ((r["mrac_fails"] or 0) < 0.5 or (
                r["mrac_time_to_failure_s"] or math.inf) > (r["pid_time_to_failure_s"] or 0)))
        need = [r["mrac_thrust_variance"], r["pid_thrust_variance"]]
        add("exp4_variance", 4, "the MRAC's control action varies less", "0.0012 vs 0.0020",
            f"{_f(need[0], '.4f')} vs {_f(need[1], '.4f')}", need, lambda m, p: m < p)
        vp, vm = (_get(st, "battery", d, "voltage_fluctuation_std_v") for d in ("pid", "mrac"))
        ep, em = (_get(st, "battery", d, "energy_wh") for d in ("pid", "mrac"))
        add("exp4_voltage", 4, "larger voltage fluctuations and more energy with the PID", "(plots)",
            f"V fluctuation std {_f(vp, '.4f')} vs {_f(vm, '.4f')} V (PID vs MRAC); energy {_f(ep, '.3f')} vs "
            f"{_f(em, '.3f')} Wh", [vp, vm, ep, em], lambda vp, vm, ep, em: vp > 1.1 * vm and ep > em)
    if 5 in res:
        r, st = rows[5], res[5]["stats"]
        need = [r["mrac_overshoot_pct"], _get(st, "chain", "f1", "overshoot_pct")]
        add("exp5_f2_worse", 5, "the follower two hops away synchronizes, with much more overshoot and settling",
            "f2 35.57 % / 2.12 s",
            f"f2 {_f(need[0], '.1f')} % / {_f(r['mrac_settling_time_s'])} s (f1 {_f(need[1], '.1f')} %), "
            f"RMS to f1 {_f(r['mrac_sync_mps'], '.3f')} m/s", need, lambda f2, f1: f2 > 1.3 * f1)
    return out


# ---------------------------------------------------------------------------- figures

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _window(tr, t_end: float):
    m = tr.t_s <= t_end
    return tr.t_s[m], tr.vz_mps[m], tr.r_mps[m]


def figures(res: dict, cfg: SwarmConfig, out_dir: Path) -> dict[int, list[str]]:
    """The paper's figures from the seed-0 traces, as PNGs in ``out_dir``; file names per experiment."""
    plt = _plt()
    traces = res["_traces"]
    made: dict[int, list[str]] = {}

    def save(n, fig, name):
        fig.tight_layout()
        fig.savefig(out_dir / name, dpi=100)
        plt.close(fig)
        made.setdefault(n, []).append(name)

    def vz_axes(ax, title):
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("v_z [m/s] (NED)")
        ax.grid(True, alpha=0.3)

    if 1 in traces:  # Fig. baseline: (a) PID, (b) MRAC
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.5), sharey=True)
        for ax, d, title in zip(axes, ("pid", "mrac"), ("(a) PID", "(b) MRAC (eq. 6a, on-board reference model)"),
                                strict=True):
            t, vz, r = _window(traces[1]["baseline"][d], 12.0)
            ax.plot(t, r, "b-", lw=1, label="reference")
            ax.plot(t, vz, "r-", lw=1, label=d.upper())
            vz_axes(ax, f"Experiment 1 {title}")
            ax.legend(fontsize=8)
        save(1, fig, "exp1_baseline.png")
    if 2 in traces:  # Fig. communication: leader (yellow), follower (red), reference (blue)
        fig, ax = plt.subplots(figsize=(9, 3.5))
        lead, f1 = traces[2]["pair"]["leader"], traces[2]["pair"]["f1"]
        t, vz, r = _window(lead, 12.0)
        ax.plot(t, r, "b-", lw=1, label="reference")
        ax.plot(t, vz, color="orange", lw=1, label="leader (PID)")
        t, vz, _ = _window(f1, 12.0)
        ax.plot(t, vz, "r-", lw=1, label="follower (eq. 6a)")
        vz_axes(ax, "Experiment 2: leader-follower communication")
        ax.legend(fontsize=8)
        save(2, fig, "exp2_communication.png")
    if 3 in traces:  # Fig. comparison (a) v_z, (b) error; Fig. failure at 120 g
        fig, (ax, ax_e) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        colors = plt.cm.viridis(np.linspace(0, 0.9, len(PAYLOADS_KG)))
        for kg, c in zip(PAYLOADS_KG, colors, strict=True):
            g = f"{kg * 1000:.0f}g"
            for fl, d, style in ((f"pid-{g}", "pid", "-"), (f"mrac-{g}", "f1", ":")):
                tr = traces[3][fl][d]
                t, vz, r = _window(tr, 12.0)
                ax.plot(t, vz, style, color=c, lw=1, label=f"{'PID' if d == 'pid' else 'MRAC'} +{g}")
                ax_e.plot(t, vz - reference_response(cfg, t, r), style, color=c, lw=0.8)
        ax.plot(t, r, "k--", lw=0.8, label="reference")
        vz_axes(ax, "Experiment 3 (a): PID (solid) and MRAC (dotted) with added mass")
        ax.legend(fontsize=6, ncol=3)
        ax_e.set_ylabel("v_z - reference model [m/s]")
        ax_e.set_xlabel("time [s]")
        ax_e.grid(True, alpha=0.3)
        ax_e.set_title("(b) error measure", fontsize=9)
        save(3, fig, "exp3_comparison.png")
        fig, ax = plt.subplots(figsize=(9, 3.5))
        for fl, d, label in (("pid-120g", "pid", "PID +120 g"), ("mrac-120g", "f1", "MRAC +120 g")):
            t, vz, r = _window(traces[3][fl][d], 24.0)
            ax.plot(t, vz, lw=1, label=label)
        ax.plot(t, r, "k--", lw=0.8, label="reference")
        vz_axes(ax, "Experiment 3: response to the square wave at +120 g")
        ax.legend(fontsize=8)
        save(3, fig, "exp3_120g.png")
    if 4 in traces:  # Fig. battery life; Fig. force (top) and voltage (bottom)
        bat = traces[4]["battery"]
        fig, ax = plt.subplots(figsize=(10, 3.5))
        for d, c in (("pid", "tab:blue"), ("mrac", "tab:red")):
            ax.plot(bat[d].t_s, bat[d].vz_mps, color=c, lw=0.4, label=d.upper())
        vz_axes(ax, "Experiment 4: battery life (until critical battery or lost tracking)")
        ax.legend(fontsize=8)
        save(4, fig, "exp4_battery_life.png")
        fig, (ax_f, ax_v) = plt.subplots(2, 1, figsize=(10, 5.5))
        for d, c in (("pid", "tab:blue"), ("mrac", "tab:red")):
            ax_f.plot(bat[d].t_s, bat[d].thrust_norm, color=c, lw=0.4, label=d.upper())
            m = bat[d].t_s <= 20.0
            ax_v.plot(bat[d].t_s[m], bat[d].battery_v[m], color=c, lw=0.8, label=d.upper())
        ax_f.set_ylabel("normalized force [0..1]")
        ax_v.set_ylabel("battery voltage [V]")
        ax_v.set_xlabel("time [s] (voltage: first 20 s)")
        for a in (ax_f, ax_v):
            a.grid(True, alpha=0.3)
            a.legend(fontsize=8)
        save(4, fig, "exp4_force_voltage.png")
    if 5 in traces:  # Fig. three drones
        fig, ax = plt.subplots(figsize=(9, 3.5))
        chain = traces[5]["chain"]
        t, _, r = _window(chain.get(cfg.leader.id, next(iter(chain.values()))), 12.0)
        ax.plot(t, r, "k--", lw=0.8, label="reference")
        for d, tr in chain.items():
            t, vz, _ = _window(tr, 12.0)
            ax.plot(t, vz, lw=1, label=f"{d} ({tr.law})")
        vz_axes(ax, "Experiment 5: a follower that does not hear the leader")
        ax.legend(fontsize=8)
        save(5, fig, "exp5_three_drones.png")
    return made


# ---------------------------------------------------------------------------- markdown

_COLS = (("overshoot %", "overshoot_pct", ".1f"), ("Ts s", "settling_time_s", ".2f"),
         ("RMS sync to in-nb m/s", "rms_sync_neighbour_mps", ".3f"),
         ("RMS to leader m/s", "rms_sync_leader_mps", ".3f"),
         ("lag s", "lag_to_leader_s", ".2f"), ("var thrust", "thrust_variance", ".4f"),
         ("thrust p5-p95", None, None), ("sat %", "saturated_fraction", ".1%"),
         ("fails", "fails", ".0%"), ("t fail s", "time_to_failure_s", ".0f"), ("profile s", "profile_s", ".0f"),
         ("max gap s", "max_tick_gap_s", ".2f"))


def _drone_table(stats: dict) -> list[str]:
    lines = ["| flight | drone | law | " + " | ".join(c[0] for c in _COLS) + " | ended |",
             "|" + "---|" * (len(_COLS) + 4)]
    for fl, drones in stats.items():
        for d, m in drones.items():
            cells = []
            for _, key, fmt in _COLS:
                if key is None:
                    lo, hi = ((m.get(k) or {}).get("mean") for k in ("thrust_p5", "thrust_p95"))
                    cells.append(f"{_f(lo)}-{_f(hi)}")
                elif key == "saturated_fraction":
                    v = m.get(key) or {}
                    cells.append("-" if v.get("mean") is None else f"{v['mean'] * 100:.1f}")
                elif key == "fails":
                    v = m.get(key) or {}
                    cells.append("-" if v.get("mean") is None else f"{v['mean']:.0%}")
                else:
                    cells.append(_pm(m.get(key), fmt))
            ends = sorted(set(m.get("end") or []))
            law = (m.get("law") or ["?"])[0]
            lines.append(f"| {fl} | {d} | {law} | " + " | ".join(cells) + f" | {'; '.join(ends)} |")
    return lines


def markdown(res: dict, cfg: SwarmConfig, numbers, backend: str, seeds: int, pictures: dict) -> str:
    """The report as Markdown."""
    from swarmctl.sim.sim_cmd import truth_of

    p = cfg.profile
    if backend == "sitl":  # the vehicles are PX4's SIH, not the mock: no truth preset applies
        plant = "plant: PX4 SITL (SIH airframe), its own physics"
    else:
        truths = sorted({f"{d.sim.truth.preset}" for d in cfg.drones})
        plant = f"truth preset(s) {', '.join(truths)} ({truth_of(cfg.leader)})"
    lines = [f"# The paper's experiments on the `{backend}` backend", "",
             f"Config `{cfg.path}` (controller parameters, profile, airframes); {plant}; "
             f"profile ±{p.amplitude_mps:g} m/s square wave, period {p.period_s:g} s, "
             f"{p.duration_s:g} s at {cfg.loop_rate_hz:g} Hz from {p.start_altitude_m:g} m (Experiment 4: repeated); "
             f"{seeds} seed(s), {res['_flights']} flights in {res['_wall_s']:.1f} s of wall time.", "",
             f"Overshoot and settling time: mean over the reference steps, settling band ±{SETTLING_BAND:.0%} of the "
             "step (the paper does not state its band), on the v_z each vehicle reports. Sync error: RMS of v_z "
             "minus the in-neighbour's as received. Variance: of the normalized thrust over the profile. "
             f"**Fails**: the RMS of v_z − v_z of the reference model over any {FAIL_WINDOW_S:g} s above "
             f"{FAIL_RMS_MPS:g} m/s, or the flight ended before its profile (a failsafe). Values: mean ± standard "
             "deviation over seeds; seeds move the sensor noise and each added drone's airframe.", "",
             "## Table I", "",
             "| # | PID overshoot % | MRAC overshoot % | MRAC frozen overshoot % | PID follower overshoot % | "
             "PID Ts s | MRAC Ts s | paper PID overshoot % | paper MRAC overshoot % | paper PID Ts s | "
             "paper MRAC Ts s |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    rows = {n: table_stats(n, res[n]["per_seed"]) for n in numbers}
    for n in numbers:
        r, pp = rows[n], PAPER[n]
        pid, mrac = pp.get("pid", {}), pp.get("mrac", pp.get("f2", {}))
        lines.append(f"| {n} | {_pm(r['pid_overshoot_pct'], '.1f')} | {_pm(r['mrac_overshoot_pct'], '.1f')} | "
                     f"{_pm(r.get('frozen_overshoot_pct'), '.1f')} | {_pm(r.get('pidf_overshoot_pct'), '.1f')} | "
                     f"{_pm(r['pid_settling_time_s'])} | {_pm(r['mrac_settling_time_s'])} | "
                     f"{_f(pid.get('overshoot_pct'))} | {_f(mrac.get('overshoot_pct'))} | "
                     f"{_f(pid.get('settling_time_s'))} | {_f(mrac.get('settling_time_s'))} |")
    lines += ["", "PID / MRAC drone of each row: 1 the PID drone / the MRAC drone alone; 2 leader / follower; "
              "3 mean over the payloads of the PID drone / the follower carrying them; 4 as 1, on battery; "
              "5 leader / the last follower of the chain (the paper reports only f2 for 5, and no Table I row "
              "for 4 and 5).", "",
              "MRAC frozen: the same drone and flight with its adaptation off; PID follower: the follower flying "
              "the leader's PID on its in-neighbour's v_z (rows 2, 3, 5).", "",
              "| # | MRAC RMS sync m/s | frozen RMS sync m/s | PID follower RMS sync m/s | PID var thrust | "
              "MRAC var thrust | PID fails | MRAC fails | frozen fails |",
              "|---|---|---|---|---|---|---|---|---|"]

    def fails(r, law):
        if f"{law}_fails_at" in r:
            return "at " + ", ".join(r[f"{law}_fails_at"]) if r[f"{law}_fails_at"] else "never"
        f = (r.get(f"{law}_fails") or {}).get("mean")
        return "-" if f is None else f"{f:.0%} of seeds"

    for n in numbers:
        r = rows[n]
        lines.append(f"| {n} | {_pm(r['mrac_sync_mps'], '.3f')} | "
                     f"{_pm(r.get('frozen_rms_sync_neighbour_mps'), '.3f')} | "
                     f"{_pm(r.get('pidf_rms_sync_neighbour_mps'), '.3f')} | {_pm(r['pid_thrust_variance'], '.4f')} | "
                     f"{_pm(r['mrac_thrust_variance'], '.4f')} | {fails(r, 'pid')} | {fails(r, 'mrac')} | "
                     f"{fails(r, 'frozen')} |")
    titles = {1: "Baseline controllers (each alone, homogeneous)",
              2: "Communication: leader (PID) and follower (eq. 6a)", 3: "MRAC-PID comparison with added mass",
              4: "Battery life", 5: "Three-drone network"}
    for n in numbers:
        lines += ["", f"## Experiment {n}: {titles[n]}", "", *_drone_table(res[n]["stats"]), ""]
        lines += [f"![{name}]({name})" for name in pictures.get(n, [])]
    lines += ["", "## The paper's claims", "", "| exp. | claim | paper | here | reproduced |", "|---|---|---|---|---|"]
    verdict = {True: "yes", False: "no", None: "no data: a flight did not fly its profile"}
    for c in claims(res):
        lines.append(f"| {c['experiment']} | {c['claim']} | {c['paper']} | {c['here']} | {verdict[c['reproduced']]} |")
    return "\n".join(lines) + "\n"


def write_report(res: dict, cfg: SwarmConfig, numbers, backend: str, seeds: int, out_dir: Path) -> str:
    """Write ``report.md``, ``report.json`` and the figures into ``out_dir``; return the Markdown."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pictures = figures(res, cfg, out_dir)
    md = markdown(res, cfg, numbers, backend, seeds, pictures)
    (out_dir / "report.md").write_text(md)
    data = {"backend": backend, "seeds": seeds, "config": cfg.path, "wall_s": res["_wall_s"],
            "table_1": {str(n): table_stats(n, res[n]["per_seed"]) for n in numbers}, "paper": PAPER,
            "claims": claims(res), "experiments": {str(n): {k: res[n][k] for k in ("per_seed", "stats")}
                                                   for n in numbers}}
    (out_dir / "report.json").write_text(json.dumps(_clean(data), indent=1))
    return md
