"""The plots of a flight, for a lab notebook or a paper.

Every figure is written three times, ``<name>.png`` (200 dpi), ``<name>.svg`` and ``<name>.pdf``
(vector), with the run id in its title, SI units on its axes, and the legend outside the axes,
below them, so it never covers data. Drones keep one colour and one line style in every figure
(the leader solid, followers dashed, dash-dotted, dotted, ...), so a follower drawn on top of
another stays visible. Times are seconds since the first logged tick of the run; v_z is NED
(positive **down**), as in the logs.

* ``vz``: (a) the whole flight, with the phases of the leader shaded (climb and ready, profile,
  landing) and the leader's v_z reference as it flew it — the altitude loop's command while it
  climbs and waits, the profile's square wave, 0 in a hold; (b) the profile alone, its v_z scale
  set by the profile, not by the climb;
* ``sync_error``: each follower's v_z minus its in-neighbour's, over the profile;
* ``thrust``: normalized thrust sent to PX4, the whole flight;
* ``altitude``: altitude above home [m] (up positive), the whole flight;
* ``gains``: one panel per adaptive parameter (``theta_*`` columns of the tick logs), a line per
  follower that adapts it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from swarmctl.live_graph import neighbour_at, read_live_graph, segments
from swarmctl.log_schema import GAIN_COLUMN_PREFIX

#: Figures of :func:`plot_run`, in the order a report shows them, with their captions.
FIGURES = {
    "vz": "vertical velocity of every drone and the leader's reference: (a) the whole flight, its phases "
          "shaded; (b) the profile",
    "sync_error": "each follower's v_z minus its in-neighbour's (as received over the bus), during the profile",
    "thrust": "normalized thrust sent to PX4",
    "altitude": "altitude above home",
    "gains": "adaptive parameters of the followers' DMRAC laws (the profile shaded)",
    "graph": "the live graph: the drone each follower followed, its re-attachments and a successor's lead marked",
}

#: Formats every figure is written in.
FORMATS = ("png", "svg", "pdf")

#: Resolution of the PNGs [dots per inch].
PNG_DPI = 200

#: Width of a figure [in] (a two-column paper's full text width).
WIDTH_IN = 7.0

def gain_unit(param: str) -> str:
    """Unit of an adaptive parameter from what it multiplies in the regressor (control/dmrac.py:
    eq. 6a ``[v_z, a_z, r, 1]``, eq. 10 ``[x2, x2 - x1, u1, 1]``); the output is dF_z [N]."""
    if param == "k_b":
        return "N"
    if param in ("k_r21", "effectiveness"):
        return "1"
    if param.endswith("_az"):
        return "N s²/m"
    return "N s/m"  # *_vz and k_r (a v_z reference)


_STYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1)), (0, (1, 1)))
_PHASES = {"climb": "climb", "ready": "climb", "profile": "profile", "hold": "hold", "land": "landing",
           "released": "landing", "landed": "landing"}
_PHASE_SHADE = {"climb": "#dde6f0", "hold": "#f4e1c8", "landing": "#e6e6e6"}


def _arr(cols: dict, name: str) -> np.ndarray:
    return np.asarray(cols.get(name, []), dtype=float)


def _spans(t: np.ndarray, modes: list[str]) -> list[tuple[str, float, float]]:
    """Consecutive runs of one phase: ``(phase, t_start, t_end)``."""
    out: list[tuple[str, float, float]] = []
    for ti, m in zip(t, modes, strict=True):
        phase = _PHASES.get(m, m)
        if out and out[-1][0] == phase:
            out[-1] = (phase, out[-1][1], float(ti))
        else:
            if out:  # close the previous span at this tick
                out[-1] = (out[-1][0], out[-1][1], float(ti))
            out.append((phase, float(ti), float(ti)))
    return out


def _limits(values: list[np.ndarray], margin: float = 0.08) -> tuple[float, float] | None:
    """y limits holding every finite value, with a margin (None when there is none)."""
    v = np.concatenate([x[np.isfinite(x)] for x in values]) if values else np.array([])
    if v.size == 0:
        return None
    lo, hi = float(v.min()), float(v.max())
    pad = max((hi - lo) * margin, 0.02)
    return float(lo - pad), float(hi + pad)


class _Run:
    """The logs of a run, on one time axis, with each drone's style."""

    def __init__(self, run_id: str, cfg, logs: dict) -> None:
        self.run_id = run_id
        self.cfg = cfg
        self.logs = {d.id: logs[d.id] for d in cfg.drones if logs.get(d.id) and logs[d.id].get("t_s")}
        self.t0 = min((c["t_s"][0] for c in self.logs.values()), default=0.0)
        self.style = {d.id: {"color": f"C{i % 10}", "ls": _STYLES[i % len(_STYLES)], "lw": 1.1 if i else 1.3}
                      for i, d in enumerate(cfg.drones)}
        self.leader = cfg.leader.id
        lead = self.logs.get(self.leader)
        self.profile_window = None
        if lead:
            t = self.t(lead)
            prof = np.asarray(lead["mode"]) == "profile"
            if prof.any():
                self.profile_window = (float(t[prof][0]), float(t[prof][-1]))

    def t(self, cols: dict) -> np.ndarray:
        return _arr(cols, "t_s") - self.t0

    def shade_phases(self, ax) -> None:
        """The leader's phases as shaded spans, labelled at the top of the axes."""
        lead = self.logs.get(self.leader)
        if not lead:
            return
        for phase, a, b in _spans(self.t(lead), list(lead["mode"])):
            if b <= a:
                continue
            if phase in _PHASE_SHADE:
                ax.axvspan(a, b, color=_PHASE_SHADE[phase], alpha=0.6, lw=0, zorder=0)
            ax.text((a + b) / 2, 0.97, phase, transform=ax.get_xaxis_transform(), ha="center", va="top",
                    fontsize=7, color="0.35", clip_on=True)

    def figure(self, plt, n_axes: int = 1, height_in: float = 3.0, title: str = ""):
        fig, axes = plt.subplots(n_axes, 1, figsize=(WIDTH_IN, height_in), layout="constrained", squeeze=False)
        fig.suptitle(f"{self.run_id}: {title}", fontsize=10)
        return fig, [a[0] for a in axes]


def plot_run(run_dir: Path, cfg, logs: dict, formats: tuple[str, ...] = FORMATS) -> list[Path]:
    """Write every figure of :data:`FIGURES` in each of ``formats`` into ``run_dir``.

    Parameters
    ----------
    run_dir : Path
        The run folder (its name is the run id in the titles).
    cfg : SwarmConfig
        The flown swarm.
    logs : dict
        drone id -> columns of its tick log (:func:`swarmctl.flight_log.read_log`).
    formats : tuple of str
        Some of :data:`FORMATS` (PNG 2.1 s, SVG 1.2 s, PDF 3.0 s for the five figures of a
        three-drone flight, measured on a loaded 2-core machine).

    Returns
    -------
    list of Path
        The files written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = _Run(Path(run_dir).name, cfg, logs)
    run.live = read_live_graph(Path(run_dir), cfg)
    written = []
    with plt.rc_context({"font.size": 8, "axes.titlesize": 9, "legend.fontsize": 8, "axes.grid": True,
                         "grid.alpha": 0.3, "svg.fonttype": "none", "pdf.fonttype": 42}):
        for name in FIGURES:
            fig = _MAKERS[name](plt, run)
            for fmt in formats:
                path = Path(run_dir) / f"{name}.{fmt}"
                fig.savefig(path, dpi=PNG_DPI if fmt == "png" else None)
                written.append(path)
            plt.close(fig)
    return written


def _legend(fig, axes) -> None:
    handles, labels = {}, {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles[lab], labels[lab] = h, lab
    if handles:
        fig.legend(list(handles.values()), list(handles), loc="outside lower center", ncols=min(len(handles), 6),
                   frameon=False)


def _reference(run: _Run) -> tuple[np.ndarray, np.ndarray] | None:
    """The leader's v_z reference as it flew: ``vz_ref_mps`` (the altitude loop's command in climb
    and ready, the profile, 0 in a hold), ``r_mps`` where an older log has no ``vz_ref_mps``."""
    lead = run.logs.get(run.leader)
    if not lead:
        return None
    r = _arr(lead, "vz_ref_mps") if "vz_ref_mps" in lead else _arr(lead, "r_mps")
    return run.t(lead), r


def _fig_vz(plt, run: _Run):
    fig, (ax_all, ax_prof) = run.figure(plt, 2, 5.2, "vertical velocity v_z (NED, positive down)")
    ref = _reference(run)
    for ax in (ax_all, ax_prof):
        for name, cols in run.logs.items():
            ax.plot(run.t(cols), _arr(cols, "vz_mps"), label=name, **run.style[name])
        if ref is not None:
            ax.plot(*ref, color="k", lw=0.9, ls=(0, (4, 2)), drawstyle="steps-post", label="reference (leader)",
                    zorder=5)
        ax.set_ylabel("v_z [m/s]")
    run.shade_phases(ax_all)
    ax_all.set_title("(a) whole flight", loc="left")
    ax_all.set_xlabel("time [s]")
    if run.profile_window is not None:
        a, b = run.profile_window
        ax_prof.set_xlim(a, b)
        inside = []
        for cols in run.logs.values():
            t = run.t(cols)
            sel = (t >= a) & (t <= b)
            inside.append(_arr(cols, "vz_mps")[sel])
        if ref is not None:
            inside.append(ref[1][(ref[0] >= a) & (ref[0] <= b)])
        lim = _limits(inside)
        if lim:
            ax_prof.set_ylim(*lim)
        ax_prof.set_title("(b) profile", loc="left")
    else:
        ax_prof.set_title("(b) profile: never reached", loc="left")
    ax_prof.set_xlabel("time [s]")
    _legend(fig, (ax_all, ax_prof))
    return fig


def _fig_sync_error(plt, run: _Run):
    fig, (ax,) = run.figure(plt, 1, 3.0, "synchronization error to the in-neighbour, v_z - v_z,neighbour")
    followers = [d.id for d in run.cfg.drones if d.role == "follower" and d.id in run.logs]
    values = []
    for name in followers:
        cols = run.logs[name]
        t, e = run.t(cols), _arr(cols, "sync_err_mps")
        ax.plot(t, e, label=name, **run.style[name])
        if run.profile_window is not None:
            values.append(e[(t >= run.profile_window[0]) & (t <= run.profile_window[1])])
    ax.axhline(0.0, color="k", lw=0.6)
    if run.profile_window is not None:
        ax.set_xlim(*run.profile_window)
        lim = _limits(values)
        if lim:
            ax.set_ylim(*lim)
    ax.set_xlabel("time [s] (profile)")
    ax.set_ylabel("error [m/s]")
    _legend(fig, (ax,))
    return fig


def _fig_thrust(plt, run: _Run):
    fig, (ax,) = run.figure(plt, 1, 3.0, "normalized thrust sent to PX4")
    for name, cols in run.logs.items():
        ax.plot(run.t(cols), _arr(cols, "thrust_norm"), label=name, **run.style[name])
    run.shade_phases(ax)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("thrust [0..1]")
    _legend(fig, (ax,))
    return fig


def _fig_altitude(plt, run: _Run):
    fig, (ax,) = run.figure(plt, 1, 3.0, "altitude above home (up positive)")
    for name, cols in run.logs.items():
        ax.plot(run.t(cols), -_arr(cols, "z_m"), label=name, **run.style[name])
    run.shade_phases(ax)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("altitude [m]")
    _legend(fig, (ax,))
    return fig


def _fig_gains(plt, run: _Run):
    params: dict[str, list[str]] = {}
    for name, cols in run.logs.items():  # the composite law's effectiveness estimate first, then theta
        lam = _arr(cols, "effectiveness")
        if np.any(np.isfinite(lam) & (lam != 1.0)):
            params.setdefault("effectiveness", []).append(name)
    for name, cols in run.logs.items():
        for col in cols:
            if col.startswith(GAIN_COLUMN_PREFIX):
                params.setdefault(col, []).append(name)
    if not params:
        fig, (ax,) = run.figure(plt, 1, 2.0, "adaptive parameters")
        ax.text(0.5, 0.5, "no drone of this run adapts parameters", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_axis_off()
        return fig
    n = len(params)
    ncols = 2 if n > 3 else 1
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(WIDTH_IN, 1.5 * nrows + 0.8), layout="constrained",
                             squeeze=False, sharex=True)
    fig.suptitle(f"{run.run_id}: adaptive parameters θ (DMRAC)" + (", effectiveness" if "effectiveness" in params
                                                                      else ""), fontsize=10)
    flat = [ax for row in axes for ax in row]
    for ax, (col, names) in zip(flat, params.items(), strict=False):
        for name in names:
            cols = run.logs[name]
            ax.plot(run.t(cols), _arr(cols, col), label=name, **run.style[name])
        param = col.removeprefix(GAIN_COLUMN_PREFIX)
        ax.set_title(f"{param} [{gain_unit(param)}]", loc="left", fontsize=8)
        if run.profile_window is not None:
            ax.axvspan(*run.profile_window, color="#f2f2f2", lw=0, zorder=0)
    for ax in flat[n:]:
        ax.set_axis_off()
    for ax in flat[max(0, n - ncols):n]:  # the lowest panel of each column
        ax.set_xlabel("time [s]")
        ax.xaxis.set_tick_params(labelbottom=True)
    _legend(fig, flat[:n])
    return fig


def _fig_graph(plt, run: _Run):
    from swarmctl.graph import SwarmGraph

    graph = SwarmGraph.from_config(run.cfg)
    ids = [d.id for d in run.cfg.drones]
    fig, (ax,) = run.figure(plt, 1, 0.9 + 0.35 * len(ids), "the live graph: whom each follower followed")
    for name, cols in run.logs.items():
        first = graph.in_neighbours(name)
        if not first:
            continue
        t_abs = _arr(cols, "t_s")
        who = neighbour_at(segments(first[0], run.live.get(name, [])), t_abs)
        y = np.array([ids.index(n) if n in ids else np.nan for n in who], dtype=float)
        ax.step(t_abs - run.t0, y, where="post", label=name, **run.style[name])
        for c in run.live.get(name, []):
            at = ids.index(c["neighbour"]) if c["neighbour"] in ids else ids.index(name)
            ax.plot(c["t_s"] - run.t0, at, marker="o" if c["event"] == "attach" else "*", ms=6,
                    color=run.style[name]["color"])
    ax.set_yticks(range(len(ids)), ids)
    ax.set_ylim(-0.5, len(ids) - 0.5)
    ax.set_ylabel("in-neighbour")
    ax.set_xlabel("time [s] (o: re-attached, *: took the lead)")
    run.shade_phases(ax)
    _legend(fig, (ax,))
    return fig


_MAKERS = {"vz": _fig_vz, "sync_error": _fig_sync_error, "thrust": _fig_thrust, "altitude": _fig_altitude,
           "gains": _fig_gains, "graph": _fig_graph}
