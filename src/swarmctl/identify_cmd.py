"""``swarmctl identify LOG``: the vertical-velocity model of a vehicle from an excitation flight.

Reads a swarmctl tick log (CSV) or a PX4 ULog (:mod:`swarmctl.ident.logs`), resamples it to a
uniform grid, identifies a discrete model with PBSID_opt (order from the singular values, delay
from a scan -- both shown and overridable), converts it to continuous time, validates it on a
separate log (or on the held-out end of the same one, said so), plots, and writes a model YAML
that ``swarmctl tune --model`` reads (``num``, ``den``, ``delay_s``, the paper's ``design``
defaults, and ``provenance``).  The math is :func:`swarmctl.ident.pipeline.identify`; this module
is arguments, files and the report.  Bad input exits with status 2 and a message naming the file
and the column, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import yaml

from swarmctl import __version__
from swarmctl.ident.dataset import IdentData, resample
from swarmctl.ident.logs import LogError, crop, file_sha256, read_series
from swarmctl.ident.pipeline import IdentificationResult, identify
from swarmctl.ident.statespace import dc_gain

#: Loop-shaping hyper-parameters written into every identified model (the paper's values and recipe).
DEFAULT_DESIGN = {"w1_rps": 10.0, "w2_rps": 10.0, "w_c_rps": 5.0, "a": 0.1, "b": 4.0, "tau_f_s": 0.022,
                  "method": "paper"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl identify``."""
    parser.add_argument("log", metavar="LOG", help="swarmctl flight log (<drone>.csv) or PX4 ULog (.ulg)")
    parser.add_argument("--validate", metavar="LOG2", default=None,
                        help="separate validation log (default: hold out the end of LOG)")
    parser.add_argument("--out", metavar="MODEL.yaml", default=None,
                        help="model file to write (default: ./<name>.yaml)")
    parser.add_argument("--no-write", action="store_true", help="do not write a model file")
    parser.add_argument("--plots", metavar="DIR", default=None,
                        help="write data, singular_values, validation and bode figures (PNG + SVG)")
    parser.add_argument("--json", action="store_true", help="print one JSON object (progress stays on stderr)")
    parser.add_argument("--name", default=None, help="model name (default: <log stem>_vz)")
    g = parser.add_argument_group("data")
    g.add_argument("--mode", default="excite",
                   help="swarmctl CSV: rows whose 'mode' column is this (default excite; 'all': every row)")
    g.add_argument("--t-start", type=float, default=None, metavar="S", help="first time used [s from log start]")
    g.add_argument("--t-end", type=float, default=None, metavar="S", help="last time used [s from log start]")
    g.add_argument("--rate-hz", type=float, default=None,
                   help="resampling rate [Hz] (default: the log's sample rate; the slower stream of a ULog)")
    g.add_argument("--holdout", type=float, default=0.3,
                   help="fraction held out for validation when no --validate is given (default 0.3)")
    g = parser.add_argument_group("PX4 ULog")
    g.add_argument("--mass-kg", type=float, default=None,
                   help="vehicle mass [kg] to convert thrust to dF_z (default: parameter SIH_MASS, SITL)")
    g.add_argument("--hover-thrust", type=float, default=None,
                   help="normalized hover thrust (default: parameter MPC_THR_HOVER)")
    g.add_argument("--ulog-velocity", choices=("auto", "groundtruth", "estimate"), default="auto",
                   help="v_z source: ground truth (SITL) or the EKF2 estimate (default auto: truth when logged)")
    g.add_argument("--ulog-window", choices=("offboard", "all"), default="offboard",
                   help="samples used: offboard, armed, airborne (default) or all")
    g = parser.add_argument_group("identification")
    g.add_argument("--past", type=int, default=30, metavar="P", help="PBSID_opt past window [samples] (paper: 30)")
    g.add_argument("--future", type=int, default=None, metavar="F",
                   help="PBSID_opt future window [samples] (default P)")
    g.add_argument("--order", type=int, default=None, metavar="N",
                   help="impose the model order (default: from the singular values)")
    g.add_argument("--max-order", type=int, default=8, help="largest automatic order (default 8)")
    g.add_argument("--delay-s", type=float, default=None,
                   help="impose the input delay [s] (negative: advance the input; default: scanned)")
    g.add_argument("--max-delay-s", type=float, default=0.2, help="largest delay scanned [s] (default 0.2)")
    g.add_argument("--max-advance-s", type=float, default=None,
                   help="largest input advance scanned [s], for a log that stamps its input late (default: "
                        "a ULog's thrust logging interval, 0 for a swarmctl CSV)")
    g.add_argument("--reduce-to", type=int, default=None, metavar="N",
                   help="reduce the continuous model to N states (balanced residualization)")


class _UsageError(Exception):
    """An option out of range."""


def _check_options(args: argparse.Namespace) -> None:
    if args.past < 2:
        raise _UsageError(f"--past must be >= 2, got {args.past}")
    if args.future is not None and not 1 <= args.future <= args.past:
        raise _UsageError(f"--future must be in 1..--past ({args.past}), got {args.future}")
    for name in ("order", "reduce_to"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise _UsageError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    if args.max_order < 1:
        raise _UsageError(f"--max-order must be >= 1, got {args.max_order}")
    for name in ("rate_hz", "mass_kg", "hover_thrust"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise _UsageError(f"--{name.replace('_', '-')} must be a finite number > 0, got {value}")
    if args.delay_s is not None and not math.isfinite(args.delay_s):
        raise _UsageError(f"--delay-s must be a finite number, got {args.delay_s}")
    for name in ("max_delay_s", "max_advance_s"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise _UsageError(f"--{name.replace('_', '-')} must be >= 0, got {value}")
    if not 0.05 <= args.holdout <= 0.8:
        raise _UsageError(f"--holdout must be in 0.05..0.8, got {args.holdout}")


def _load(path: str, args: argparse.Namespace, rate_hz: float | None) -> IdentData:
    series = read_series(path, mode=args.mode, mass_kg=args.mass_kg, hover_thrust=args.hover_thrust,
                         velocity=args.ulog_velocity, window=args.ulog_window)
    series = crop(series, args.t_start, args.t_end)
    try:
        return resample(series, rate_hz=rate_hz)
    except ValueError as err:
        raise LogError(str(err)) from None


def _poly_text(coeffs: list[float]) -> str:
    deg = len(coeffs) - 1
    terms = []
    for i, c in enumerate(coeffs):
        p = deg - i
        var = "" if p == 0 else ("s" if p == 1 else f"s^{p}")
        terms.append(f"{c:.4g}{(' ' + var) if var else ''}" if not (c == 1.0 and var) else var)
    return " + ".join(terms).replace("+ -", "- ")


def model_text(num: list[float], den: list[float], delay_s: float) -> str:
    """``e^{-0.02 s} (0.319 s + 29.92) / (s^2 + 14.03 s + 3.099)`` style."""
    return f"e^{{-{delay_s:.3g} s}} ({_poly_text(num)}) / ({_poly_text(den)})"


def summary(res: IdentificationResult, log: str, validation: str | None, name: str, holdout: float) -> dict:
    """The numbers of an identification, JSON-ready."""
    fit = res.fit
    sv = fit.singular_values
    cont = res.continuous
    poles = cont.poles()
    dc = cont.dc_gain()[0, 0]
    return {
        "name": name, "log": log,
        "validation": validation or f"the held-out last {round(100 * holdout)} % of {log} (no --validate log)",
        "validation_is_separate": res.validation_is_separate,
        "rate_hz": 1.0 / res.estimation.dt_s,
        "samples_estimation": res.estimation.n_samples, "samples_validation": res.validation.n_samples,
        "excitation_column": res.estimation.exc_n is not None,
        "past": fit.past, "future": fit.future, "order": fit.order, "order_suggested": fit.suggested_order,
        "order_source": res.order_source,
        "singular_values": [float(v) for v in sv[:min(12, sv.size)] / sv[0]],
        "delay_samples": max(0, res.delay_samples), "delay_s": res.delay_s,
        "input_advance_samples": max(0, -res.delay_samples), "input_advance_s": res.input_advance_s,
        "delay_method": res.delay.method if res.delay is not None else "imposed (--delay-s)",
        "delay_scan": None if res.delay is None else {
            "samples": res.delay.candidates.tolist(),
            "prediction_error_rel": [float(v) if math.isfinite(v) else None  # None: the model diverged
                                     for v in res.delay.prediction_error / np.min(res.delay.prediction_error)]},
        "vaf_validation_pct": res.validation_fit.vaf_pct, "vaf_estimation_pct": res.estimation_fit.vaf_pct,
        "num": res.num, "den": res.den, "model": model_text(res.num, res.den, res.delay_s),
        "poles_rps": [[float(p.real), float(p.imag)] for p in poles],
        "dc_gain": float(dc), "conversion": cont.method,
        "discrete": {"dt_s": fit.model.dt_s, "a": fit.model.a.tolist(), "b": fit.model.b.tolist(),
                     "c": fit.model.c.tolist(), "d": fit.model.d.tolist(), "k": fit.model.k.tolist(),
                     "dc_gain": float(dc_gain(fit.model)[0, 0])},
        "offsets": {"u_n": res.u_offset_n, "vz_mps": res.vz_offset_mps},
        "frequency_response": {"instrument": res.frf.instrument, "segment_s": res.frf.segment_samples
                               * res.estimation.dt_s},
        "notes": list(res.estimation.notes),
    }


def model_yaml(s: dict, command: str) -> str:
    """Text of the model file ``swarmctl tune --model`` reads (comment header + keys)."""
    header = (
        f"# Identified vertical-velocity model, generated by `{command}`\n"
        f"# (swarmctl {__version__}, PBSID_opt). Re-run the command to update the model; the design\n"
        "# block holds the paper's loop-shaping defaults and is yours to edit.\n"
        f"#   G_vz(s) = {s['model']}\n"
        f"#   VAF {s['vaf_validation_pct']:.1f} % on {s['validation']}\n"
        "# input dF_z [N] (NED, F_z = -thrust, deviation from hover), output v_z [m/s] (NED, positive down).\n"
        "# num/den highest power first; delay_s [s]; design: w1/w2/w_c [rad/s], a, b [-], tau_f_s [s],\n"
        "# method paper (eq. 28 as printed) | crossover (ki from |R G(j w_c)| = 1), see docs/control.md.\n"
    )
    prov = {k: s[k] for k in ("log", "log_sha256", "validation", "validation_sha256", "rate_hz",
                              "samples_estimation", "samples_validation", "past", "future", "order",
                              "order_suggested", "order_source", "singular_values", "delay_samples", "delay_s",
                              "input_advance_samples", "input_advance_s", "delay_method",
                              "vaf_validation_pct", "vaf_estimation_pct", "poles_rps", "dc_gain", "conversion",
                              "offsets", "discrete") if k in s}
    body = {
        "name": s["name"],
        "description": f"identified by swarmctl identify from {s['log']}",
        "input": "dF_z [N] (NED, deviation from hover; positive = less thrust)",
        "output": "v_z [m/s] (NED, positive down)",
        "num": [float(v) for v in s["num"]], "den": [float(v) for v in s["den"]],
        "delay_s": float(s["delay_s"]),
        "design": dict(DEFAULT_DESIGN),
        "provenance": {"generator": "swarmctl identify", "swarmctl_version": __version__,
                       "method": "PBSID_opt (Chiuso 2007; van Wingerden & Verhaegen 2009)", **prov},
    }
    return header + yaml.safe_dump(body, sort_keys=False, default_flow_style=None, width=110)


def _report(s: dict, out: Path | None, files: list[Path]) -> None:
    print(f"data        {s['log']}: {s['samples_estimation']} samples at {s['rate_hz']:g} Hz for estimation, "
          f"{s['samples_validation']} for validation ({s['validation']})")
    for note in s["notes"]:
        print(f"            {note}")
    sv = ", ".join(f"{v:.3g}" for v in s["singular_values"][:8])
    print(f"singular    {sv} (relative, p={s['past']} f={s['future']})")
    if s["order_source"] == "imposed" and s["order"] != s["order_suggested"]:
        chosen = "imposed with --order"
    elif s["order_source"].endswith("(input advanced)"):
        chosen = "from the singular values, + 1 for the sub-sample lead an input advance leaves"
    else:
        chosen = "from the singular values"
    print(f"order       {s['order']} ({chosen}; suggested {s['order_suggested']}: last ratio "
          "sigma_n/sigma_n+1 >= 3)")
    if s["delay_scan"]:
        scan = ", ".join(f"{d}:{e:.3f}" if e is not None else f"{d}:diverged"
                         for d, e in zip(s["delay_scan"]["samples"], s["delay_scan"]["prediction_error_rel"],
                                         strict=True))
        print(f"delay       {s['delay_s']:.4g} s = {s['delay_samples']} samples (prediction error relative "
              f"to the best, per shift: {scan})")
    else:
        print(f"delay       {s['delay_s']:.4g} s = {s['delay_samples']} samples (imposed)")
    if s["input_advance_samples"]:
        print(f"            input advanced {s['input_advance_s']:.4g} s = {s['input_advance_samples']} samples: "
              "the log stamps its input after it began to act (an offset of the log, not part of the model)")
    poles = ", ".join(f"{re:.4g}" + (f"{im:+.4g}j" if abs(im) > 1e-9 else "") for re, im in s["poles_rps"])
    print(f"model       G_vz(s) = {s['model']}")
    print(f"            poles {poles} rad/s, DC gain {s['dc_gain']:.4g} m/s per N ({s['conversion']})")
    print(f"VAF         {s['vaf_validation_pct']:.2f} % on {s['validation']}; "
          f"{s['vaf_estimation_pct']:.2f} % on the estimation data")
    print(f"frequency   non-parametric estimate: instrument {s['frequency_response']['instrument']}, "
          f"{s['frequency_response']['segment_s']:g} s segments")
    if out:
        print(f"wrote       {out}   (next: swarmctl tune --model {out})")
    for f in files:
        print(f"plot        {f}")


def run(args: argparse.Namespace) -> int:
    """Execute ``swarmctl identify``; 0 on success, 2 on bad input."""
    def progress(msg: str) -> None:
        print(f"swarmctl identify: {msg}", file=sys.stderr, flush=True)

    try:
        _check_options(args)
        progress(f"reading {args.log}")
        est = _load(args.log, args, args.rate_hz)
        val = None
        if args.validate:
            progress(f"reading {args.validate}")
            val = _load(args.validate, args, 1.0 / est.dt_s)
    except (_UsageError, LogError) as err:
        print(f"swarmctl identify: {err}", file=sys.stderr)
        return 2
    try:
        res = identify(est, val, past=args.past, future=args.future, order=args.order, max_order=args.max_order,
                       delay_s=args.delay_s, max_delay_s=args.max_delay_s, max_advance_s=args.max_advance_s,
                       reduce_to=args.reduce_to, holdout=args.holdout, progress=progress)
    except ValueError as err:
        print(f"swarmctl identify: {args.log}: identification failed: {err}", file=sys.stderr)
        return 2
    name = args.name or f"{Path(args.log).stem}_vz"
    s = summary(res, args.log, args.validate, name, args.holdout)
    s["log_sha256"] = file_sha256(args.log)
    if args.validate:
        s["validation_sha256"] = file_sha256(args.validate)
    out = None
    files: list[Path] = []
    try:
        if not args.no_write:
            out = Path(args.out) if args.out else Path.cwd() / f"{name}.yaml"
            out.parent.mkdir(parents=True, exist_ok=True)
            extra = ["--validate", args.validate] if args.validate else []
            command = " ".join(["swarmctl identify", args.log, *extra])
            out.write_text(model_yaml(s, command))
        if args.plots:
            from swarmctl.ident.plots import write_plots

            progress(f"plotting into {args.plots}")
            files = write_plots(res, args.plots, name)
    except OSError as err:
        print(f"swarmctl identify: {err.filename or out}: cannot write ({err.strerror or err})", file=sys.stderr)
        return 2
    s["model_file"] = str(out) if out else None
    s["plot_files"] = [str(f) for f in files]
    if res.validation_fit.vaf_pct < 80.0:
        progress(f"warning: VAF {res.validation_fit.vaf_pct:.1f} % on validation: check the excitation "
                 "amplitude, the order and the delay")
    if args.json:
        print(json.dumps(s))
    else:
        _report(s, out, files)
    return 0
