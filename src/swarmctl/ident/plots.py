"""Figures of ``swarmctl identify`` (matplotlib, Agg backend), each written as PNG and SVG.

* ``data``: input ``dF_z`` and excitation [N], output ``v_z`` [m/s] against time;
* ``singular_values``: the singular values of eq. (I6), the chosen order marked;
* ``validation``: measured and simulated ``v_z`` on the validation record, with the VAF;
* ``bode``: the identified model over the non-parametric estimate, points shaded by their
  coherence: the discrete model with its delay (what sampled data measure, zero-order hold
  included) solid, the continuous model written to the model file dashed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarmctl.ident.conversion import freqresp
from swarmctl.ident.pipeline import IdentificationResult
from swarmctl.ident.statespace import frequency_response

__all__ = ["write_plots"]


def _save(fig, directory: Path, stem: str) -> list[Path]:
    out = []
    for ext in ("png", "svg"):
        path = directory / f"{stem}.{ext}"
        fig.savefig(path, dpi=100)
        out.append(path)
    return out


def write_plots(result: IdentificationResult, directory: str | Path, title: str) -> list[Path]:
    """Write the four figures of the module docstring into ``directory`` (created).

    Parameters
    ----------
    result : IdentificationResult
    directory : str or Path
    title : str
        Prefix of every figure title (the model name).

    Returns
    -------
    list of Path
        The files written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    est, val = result.estimation, result.validation

    fig, ax = plt.subplots(2, 1, sharex=True, figsize=(9, 5.5))
    t = est.t_s - est.t_s[0]
    ax[0].plot(t, est.u_n, lw=0.7, label="u = dF_z (total command)")
    if est.exc_n is not None:
        ax[0].plot(t, est.exc_n, lw=0.7, alpha=0.8, label="excitation exc_n")
    ax[0].set_ylabel("force [N] (NED)")
    ax[0].legend(loc="upper right")
    ax[1].plot(t, est.vz_mps, lw=0.7, color="C2")
    ax[1].set_ylabel("v_z [m/s] (NED)")
    ax[1].set_xlabel("time [s]")
    ax[0].set_title(f"{title}: estimation data ({est.source}, {1 / est.dt_s:g} Hz)")
    for a in ax:
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    files += _save(fig, d, "data")
    plt.close(fig)

    sv = result.fit.singular_values
    fig, ax = plt.subplots(figsize=(7, 4))
    k = np.arange(1, sv.size + 1)
    ax.semilogy(k, sv / sv[0], "o-", ms=4)
    ax.semilogy([result.fit.order], [sv[result.fit.order - 1] / sv[0]], "o", ms=10, mfc="none", color="C3",
                label=f"order {result.fit.order} (suggested {result.fit.suggested_order})")
    ax.set_xlabel("index")
    ax.set_ylabel("singular value / first")
    ax.set_title(f"{title}: PBSID_opt singular values (p={result.fit.past}, f={result.fit.future})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    files += _save(fig, d, "singular_values")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 4))
    n_sim = result.validation_fit.y_sim.size
    tv = val.t_s[-n_sim:] - val.t_s[0]
    yv = val.vz_mps[-n_sim:] - np.mean(val.vz_mps)
    ax.plot(tv, yv, lw=0.8, label="measured (mean removed)")
    ax.plot(tv, result.validation_fit.y_sim, lw=0.8, label="model, simulated")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("v_z [m/s] (NED)")
    kind = "separate record" if result.validation_is_separate else "held-out part"
    ax.set_title(f"{title}: validation on {val.source} ({kind}), VAF {result.validation_fit.vaf_pct:.1f} %")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    fig.tight_layout()
    files += _save(fig, d, "validation")
    plt.close(fig)

    frf = result.frf
    w_lo = max(frf.w_rps[0], 0.05)
    w = np.geomspace(w_lo, frf.w_rps[-1], 600)
    g = frequency_response(result.fit.model, w, result.delay_samples)
    g_c = freqresp(result.continuous, w)
    fig, ax = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    alpha = np.clip(frf.coherence, 0.05, 1.0)
    label = "non-parametric S_ry/S_ru" if frf.instrument == "excitation" else "non-parametric S_uy/S_uu (no instrument)"
    colors = np.zeros((frf.w_rps.size, 4))
    colors[:, 3] = alpha
    ax[0].scatter(frf.w_rps, 20 * np.log10(np.abs(frf.g)), s=8, c=colors, label=label)
    ax[0].semilogx(w, 20 * np.log10(np.abs(g)), color="C3", label="identified model (discrete, with ZOH)")
    ax[0].semilogx(w, 20 * np.log10(np.abs(g_c)), "--", color="C1", label="continuous model (model file)")
    ax[0].set_ylabel("magnitude [dB] (m/s per N)")
    ax[0].legend(loc="lower left")
    ax[0].set_title(f"{title}: model over the estimate (point opacity = coherence)")
    phase = np.unwrap(np.angle(g))  # continuous from the lowest frequency
    phase_c = np.unwrap(np.angle(g_c))
    g_at = frequency_response(result.fit.model, frf.w_rps, result.delay_samples)
    phase_at = np.interp(frf.w_rps, w, phase)
    frf_phase = phase_at + np.angle(frf.g / g_at)  # each point within +-180 deg of the model
    ax[1].scatter(frf.w_rps, np.degrees(frf_phase), s=8, c=colors)
    ax[1].semilogx(w, np.degrees(phase), color="C3")
    ax[1].semilogx(w, np.degrees(phase_c), "--", color="C1")
    ax[1].set_ylabel("phase [deg]")
    ax[1].set_ylim(np.degrees(phase.min()) - 60, max(30.0, np.degrees(phase.max()) + 30))
    ax[1].set_xlabel("frequency [rad/s]")
    for a in ax:
        a.set_xscale("log")
        a.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    files += _save(fig, d, "bode")
    plt.close(fig)
    return files
