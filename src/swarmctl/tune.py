"""``swarmctl tune``: leader PID from an identified model (paper eqs. 19, 20, 28).

Reads a model YAML (continuous transfer function ``num``/``den`` of any order with ``delay_s``
and the design hyper-parameters -- the paper's model, or one written by ``swarmctl identify``),
prints the reduced model, the gains and the achieved margins, refuses (exit 2, naming the margin)
a design whose phase margin is below ``--min-phase-margin`` (default
:data:`~swarmctl.control.tuning.DEFAULT_MIN_PHASE_MARGIN_DEG`) or whose closed loop is
unstable, writes a gains YAML (keys ``kp``, ``ki``, ``kd``, ``tau_f_s`` + provenance) that a swarm
config references, and optionally a Bode plot.  All design math lives in
:mod:`swarmctl.control.tuning`.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from pathlib import Path

import numpy as np
import yaml

from swarmctl import __version__
from swarmctl.control.tuning import (
    DEFAULT_MIN_PHASE_MARGIN_DEG,
    METHODS,
    TuningResult,
    check_design,
    closed_loop_step,
    design_pid,
    fit_reference_model,
    freqresp,
    pid_freqresp,
    step_prediction,
)
from swarmctl.model_file import DESIGN_KEYS, DESIGN_METHOD_KEY, ModelFileError, load_model

__all__ = ["DESIGN_KEYS", "DESIGN_METHOD_KEY", "ModelFileError", "add_arguments", "load_model", "run", "tune_model"]

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl tune``."""
    parser.add_argument("--model", required=True, metavar="FILE",
                        help="model YAML: num, den, delay_s and design hyper-parameters (a bare name such as "
                        "paper_vz.yaml is looked up among the shipped models)")
    target = parser.add_mutually_exclusive_group()
    target.add_argument("--out", metavar="GAINS.yaml", default=None,
                        help="gains file to write (default: <model name>_gains.yaml beside the model; for a "
                        "shipped model ./models/<model name>_gains.yaml, which a config in this folder finds "
                        "before the shipped gains)")
    target.add_argument("--config", metavar="FILE", default=None,
                        help="write the gains where this swarm config's control.leader.gains looks (relative "
                        "to the config)")
    parser.add_argument("--no-write", action="store_true", help="do not write a gains file")
    parser.add_argument("--plot", metavar="PNG", default=None,
                        help="save a Bode plot (full vs reduced model, open loop)")
    parser.add_argument("--method", choices=METHODS, default=None,
                        help="override design.method: paper (eq. 28 as printed, default) or crossover "
                             "(ki from |R G(j w_c)| = 1 on the full model)")
    parser.add_argument("--min-phase-margin", type=float, default=DEFAULT_MIN_PHASE_MARGIN_DEG, metavar="DEG",
                        help="refuse a design below this phase margin [deg] "
                             f"(default {DEFAULT_MIN_PHASE_MARGIN_DEG:g})")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def tune_model(model: dict) -> tuple[TuningResult, object]:
    """Run the design and the reference-model fit for a loaded model."""
    d = model["design"]
    res = design_pid(model["num"], model["den"], model["delay_s"], w1=d["w1_rps"],
                     w2=d["w2_rps"], w_c=d["w_c_rps"], a=d["a"], b=d["b"], tau_f=d["tau_f_s"],
                     method=d[DESIGN_METHOD_KEY])
    fit = fit_reference_model(model["num"], model["den"], model["delay_s"], res.kp, res.ki,
                              res.kd, res.tau_f)
    return res, fit


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _summary(model: dict, path: str, res: TuningResult, fit) -> dict:
    m = res.margins
    red = res.margins_reduced
    return {
        "model": str(path), "name": model["name"],
        "num": model["num"], "den": model["den"], "delay_s": model["delay_s"],
        "design": model["design"],
        "mu_red": _finite(res.mu_red), "tau_red_s": _finite(res.tau_red),
        "tau1_s": res.tau1_s, "tau2_s": res.tau2_s, "mu": _finite(res.mu),
        "kp": res.kp, "ki": res.ki, "kd": res.kd, "tau_f_s": res.tau_f,
        "gain_margin": m.gain_margin, "gain_margin_db": m.gain_margin_db,
        "phase_margin_deg": m.phase_margin_deg, "crossover_rps": m.w_gain_crossover_rps,
        "phase_crossover_rps": m.w_phase_crossover_rps, "delay_margin_s": m.delay_margin_s,
        "reduced_crossover_rps": red.w_gain_crossover_rps if red else None,
        "reduced_phase_margin_deg": red.phase_margin_deg if red else None,
        "margins_method": m.method,
        "reference_model": {"wn_rps": fit.wn_rps, "zeta": fit.zeta,
                            "a_m": fit.a_m.tolist(), "b_m": fit.b_m.tolist(),
                            "rms_fit_error": fit.rms_fit_error},
        "predicted_step": _predicted_step(model, res),
    }


def _predicted_step(model: dict, res: TuningResult) -> dict:
    """Overshoot and settling time the design predicts for a v_z step (what a flight summary measures)."""
    from swarmctl.report import SETTLING_BAND

    t, y = closed_loop_step(model["num"], model["den"], model["delay_s"], res.kp, res.ki, res.kd, res.tau_f)
    over, settle = step_prediction(t, y, SETTLING_BAND)
    return {"overshoot_pct": over, "settling_time_s": settle, "band": SETTLING_BAND,
            "method": "continuous closed loop PID x model, delay as Pade-3"}


def gains_yaml(summary: dict, model_path: str, model_sha256: str) -> str:
    """Text of the gains file (comment header + keys the flight config reads)."""
    s = summary
    header = (
        f"# Leader v_z PID gains, generated by `swarmctl tune --model {model_path}`\n"
        f"# (swarmctl {__version__}; paper eqs. 19, 20, 28). Do not edit: re-run the command.\n"
        "# R(s) = kp + ki/s + kd s/(tau_f s + 1); input v_z error [m/s] (NED), output dF_z [N].\n"
    )
    body = {
        "kp": float(s["kp"]), "ki": float(s["ki"]), "kd": float(s["kd"]),
        "tau_f_s": float(s["tau_f_s"]),
        "provenance": {
            "model": str(model_path), "model_sha256": model_sha256, "generator": "swarmctl tune",
            "swarmctl_version": __version__,
            "mu_red": s["mu_red"], "tau_red_s": s["tau_red_s"],
            "design": {k: v if isinstance(v, str) else float(v) for k, v in s["design"].items()},
            "achieved": {
                "crossover_rps": float(s["crossover_rps"]),
                "phase_margin_deg": float(s["phase_margin_deg"]),
                "gain_margin_db": float(s["gain_margin_db"]),
                "delay_margin_s": float(s["delay_margin_s"]),
                "method": s["margins_method"],
            },
        },
    }
    units = ("# units: kp [N s/m], ki [N/m], kd [N s^2/m], tau_f_s [s]; mu_red [m/(N s^2)],"
             " tau_red_s [s]\n")
    return header + units + yaml.safe_dump(body, sort_keys=False)


def bode_plot(model: dict, res: TuningResult, png: str | Path) -> None:
    """Save a Bode plot: full vs reduced model, and the open loop PID x full model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = np.geomspace(0.05, 500.0, 1500)
    g = freqresp(model["num"], model["den"], model["delay_s"], w)
    g_red = res.mu_red / (1j * w) * np.exp(-1j * w * res.tau_red) if math.isfinite(res.mu_red) else None
    loop = pid_freqresp(res.kp, res.ki, res.kd, res.tau_f, w) * g

    def phase_deg(h, delay):
        rational = h * np.exp(1j * w * delay)
        return np.degrees(np.unwrap(np.angle(rational)) - w * delay)

    fig, ax = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    ax[0].semilogx(w, 20 * np.log10(np.abs(g)), label="G_vz full")
    if g_red is not None:
        ax[0].semilogx(w, 20 * np.log10(np.abs(g_red)), "--", label="G_vz reduced")
    ax[0].semilogx(w, 20 * np.log10(np.abs(loop)), label="L = R G_vz")
    ax[0].axhline(0.0, color="k", lw=0.5)
    ax[0].axvline(res.margins.w_gain_crossover_rps, color="gray", ls=":")
    ax[0].set_ylabel("magnitude [dB]")
    ax[0].legend()
    ax[0].set_title(f"{model['name']}: kp={res.kp:.3f} ki={res.ki:.3f} kd={res.kd:.4f}  "
                    f"PM={res.margins.phase_margin_deg:.1f} deg at "
                    f"{res.margins.w_gain_crossover_rps:.2f} rad/s")
    ax[1].semilogx(w, phase_deg(g, model["delay_s"]))
    if g_red is not None:
        ax[1].semilogx(w, phase_deg(g_red, res.tau_red), "--")
    ax[1].semilogx(w, phase_deg(loop, model["delay_s"]))
    ax[1].axhline(-180.0, color="k", lw=0.5)
    ax[1].set_ylim(-360, 30)
    ax[1].set_ylabel("phase [deg]")
    ax[1].set_xlabel("frequency [rad/s]")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)


def gains_target(model_path: Path, model_name: str, out: str | None, config: str | None) -> Path:
    """Where ``swarmctl tune`` writes the gains: ``out``; else the file ``config``'s
    ``control.leader.gains`` names (relative to that config); else ``<model name>_gains.yaml``
    beside the model, or for a shipped model ``./models/<model name>_gains.yaml`` (a config in the
    current folder finds it before the shipped gains, :meth:`SwarmConfig.find_file`).

    Raises
    ------
    ConfigError
        ``config`` cannot be read, or holds inline gains (nothing to write to).
    """
    from swarmctl.config import SHIPPED_CONFIGS, ConfigError, read_yaml

    if out:
        return Path(out)
    if config:
        raw = read_yaml(Path(config))
        gains = (((raw or {}).get("control") or {}).get("leader") or {}).get("gains",
                                                                           "models/paper_vz_gains.yaml")
        if not isinstance(gains, str):
            raise ConfigError([("control.leader.gains", "holds inline gains: give --out, or name a gains file "
                                                        "here")], path=config)
        p = Path(gains).expanduser()
        return p if p.is_absolute() else Path(config).parent / p
    if model_path.resolve().is_relative_to(SHIPPED_CONFIGS.resolve()):
        return Path.cwd() / "models" / f"{model_name}_gains.yaml"
    return model_path.parent / f"{model_name}_gains.yaml"


def run(args: argparse.Namespace) -> int:
    """Execute ``swarmctl tune``; 0 on success, 2 on a model/file error."""
    from swarmctl.config import ConfigError, resolve_model_path

    try:
        args.model = str(resolve_model_path(args.model))
        model = load_model(args.model)
    except (ConfigError, ModelFileError) as err:
        print(f"swarmctl tune: {err}", file=sys.stderr)
        return 2
    if args.method:
        model["design"][DESIGN_METHOD_KEY] = args.method
    try:
        res, fit = tune_model(model)
    except ValueError as err:
        print(f"swarmctl tune: {args.model}: design failed: {err}", file=sys.stderr)
        return 2
    summary = _summary(model, args.model, res, fit)
    problems = check_design(model["num"], model["den"], model["delay_s"], res, args.min_phase_margin)
    summary["min_phase_margin_deg"] = args.min_phase_margin
    summary["refused"] = problems
    if problems:
        if args.json:
            print(json.dumps(summary))
        else:
            _print_report(summary, args.model, None, None)
        for why in problems:
            print(f"swarmctl tune: {args.model}: design refused: {why} (--min-phase-margin, design.w_c_rps or "
                  "design.method change it); no gains written", file=sys.stderr)
        return 2
    out = None
    if not args.no_write:
        sha = hashlib.sha256(Path(args.model).read_bytes()).hexdigest()
        try:
            out = gains_target(Path(args.model), model["name"], args.out, args.config)
        except ConfigError as err:
            print(f"swarmctl tune: {err}", file=sys.stderr)
            return 2
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(gains_yaml(summary, args.model, sha))
        except OSError as err:
            print(f"swarmctl tune: {out}: cannot write gains file ({err.strerror or err})",
                  file=sys.stderr)
            return 2
    if args.plot:
        try:
            bode_plot(model, res, args.plot)
        except OSError as err:
            print(f"swarmctl tune: {args.plot}: cannot write plot ({err.strerror or err})",
                  file=sys.stderr)
            return 2
    summary["gains_file"] = str(out) if out else None
    summary["plot_file"] = str(args.plot) if args.plot else None
    if args.json:
        print(json.dumps(summary))
        return 0
    _print_report(summary, args.model, out, args.plot)
    return 0


def _print_report(s: dict, model_path: str, out: Path | None, plot: str | None) -> None:
    d = s["design"]
    print(f"model       {s['name']} ({model_path}): delay {s['delay_s']} s")
    if s["mu_red"] is not None:
        print(f"reduced     mu_red = {s['mu_red']:.6g} m/(N s^2)   tau_red = {s['tau_red_s']:.6g} s"
              f"   (|G| matched at {d['w1_rps']:g}, phase at {d['w2_rps']:g} rad/s)")
    else:
        print(f"reduced     none: the phase at {d['w2_rps']:g} rad/s is above -90 deg")
    mu = f"{s['mu']:.6g}" if s["mu"] is not None else "n/a"
    how = ("ki = mu/mu_red, eq. 28" if d[DESIGN_METHOD_KEY] == "paper"
           else "ki from |R G(j w_c)| = 1 on the full model")
    print(f"zeros       tau1 = {s['tau1_s']:.6g} s   tau2 = {s['tau2_s']:.6g} s   mu = {mu}   "
          f"(method {d[DESIGN_METHOD_KEY]}: {how})")
    print(f"gains       kp = {s['kp']:.6g}   ki = {s['ki']:.6g}   kd = {s['kd']:.6g}"
          f"   tau_f = {s['tau_f_s']:.6g} s")
    reduced = f"{s['reduced_crossover_rps']:.4g}" if s["reduced_crossover_rps"] is not None else "n/a"
    print(f"achieved    crossover {s['crossover_rps']:.4g} rad/s (designed {d['w_c_rps']:g};"
          f" reduced model {reduced})   PM {s['phase_margin_deg']:.2f} deg"
          f"   GM {s['gain_margin_db']:.2f} dB at {s['phase_crossover_rps']:.4g} rad/s"
          f"   delay margin {s['delay_margin_s']:.4g} s")
    verdict = "; ".join(s["refused"]) if s["refused"] else "closed loop stable (Pade-6 delay)"
    print(f"check       minimum phase margin {s['min_phase_margin_deg']:g} deg: "
          f"{'REFUSED: ' if s['refused'] else 'ok; '}{verdict}")
    ps = s["predicted_step"]
    print(f"predicted   v_z step: overshoot {ps['overshoot_pct']:.1f} %, settling {ps['settling_time_s']:.2f} s "
          f"(+-{ps['band']:.0%} band; {ps['method']})")
    rm = s["reference_model"]
    print(f"ref. model  wn = {rm['wn_rps']:.4g} rad/s  zeta = {rm['zeta']:.3g} "
          f"(2nd-order fit of the leader's closed loop, rms {rm['rms_fit_error']:.3g})")
    if out:
        print(f"wrote       {out}")
    if plot:
        print(f"plot        {plot}")
