"""Reading identification records from swarmctl flight logs and PX4 ULog files.

This is the I/O side of :mod:`swarmctl.ident` (the math modules read no files).  Every problem is
a :class:`LogError` whose message names the file, the column (or topic and field) and what was
expected.  The mappings are documented in ``docs/identification.md`` (Sec. "Log formats"):

**swarmctl CSV** (:class:`swarmctl.flight_log.FlightLog`, columns :data:`swarmctl.log_schema.LOG_COLUMNS`,
written by ``swarmctl excite``): ``t_s`` [s, wall clock], ``u_n`` = total commanded ``dF_z``
[N] (NED, deviation from hover, positive = less thrust) as input, ``vz_mps`` [m/s, NED] as output,
``exc_n`` [N] the injected excitation (optional, for logs of other flights or older versions:
without it the frequency-response estimate has no instrument), ``mode`` to select the rows
(``excite`` by default).

**PX4 ULog** (pyulog): output ``vehicle_local_position_groundtruth.vz`` (SITL, logged at 50 Hz)
or ``vehicle_local_position.vz`` (the EKF2 estimate) [m/s, NED]; input from the normalized
thrust ``T = -vehicle_thrust_setpoint.xyz[2]`` (instance 0; PX4 >= 1.14) or else
``-vehicle_attitude_setpoint.thrust_body[2]``, converted with a mass ``m`` [kg] and the hover
thrust ``T_h`` (parameter ``MPC_THR_HOVER``) to ``dF_z = m g (1 - T / T_h)`` [N] -- the inverse of
:class:`swarmctl.control.thrust.ThrustMap` without battery compensation.  Rows: while
``vehicle_status.nav_state == 14`` (offboard) and ``arming_state == 2`` (armed) and, when logged,
``vehicle_land_detected.landed`` is false.

PX4's logger writes a topic at most once per logging interval (``vehicle_thrust_setpoint``: 20 ms
in the default profile), with the stamp of its latest publication; the rate controller republishes
the thrust at every cycle.  A new thrust value is therefore stamped up to one interval *after* it
began to act: a ULog's input is stamped late by up to its median logging interval
(:attr:`LogSeries.input_late_max_s`), and the delay scan also tries advancing it by as much.
``vehicle_attitude_setpoint`` is published once per setpoint (offboard: when the MAVLink message
arrives), so its logged samples keep their own stamps (``input_late_max_s = 0``).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np

from swarmctl.control.thrust import GRAVITY_MPS2
from swarmctl.flight_log import read_log
from swarmctl.ident.dataset import LogSeries

__all__ = ["LogError", "crop", "file_sha256", "logging_interval_s", "read_flight_csv", "read_series",
           "read_ulog"]

#: PX4 ``vehicle_status.nav_state`` of offboard control.
NAV_STATE_OFFBOARD = 14
#: PX4 ``vehicle_status.arming_state`` when armed.
ARMING_STATE_ARMED = 2

#: swarmctl CSV column -> meaning, for error messages.
CSV_COLUMNS = {
    "t_s": "time [s]",
    "u_n": "input: total commanded dF_z [N] (NED, deviation from hover)",
    "vz_mps": "output: v_z [m/s] (NED)",
}


class LogError(Exception):
    """A log cannot be used; the message names the file and the column or topic."""


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file (provenance of an identified model)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _numeric(cols: dict, name: str, path: str) -> np.ndarray:
    values = cols[name]
    bad = next(((i, v) for i, v in enumerate(values) if isinstance(v, str)), None)
    if bad is not None:
        raise LogError(f"{path}: column '{name}' ({CSV_COLUMNS.get(name, 'excitation [N]')}) must be "
                       f"numeric; row {bad[0] + 2} holds {bad[1]!r}")
    return np.asarray(values, dtype=float)


def read_flight_csv(path: str | Path, mode: str = "excite") -> LogSeries:
    """Read a swarmctl tick log (CSV) for identification.

    Parameters
    ----------
    path : str or Path
        The ``<drone>.csv`` of a flight.
    mode : str
        Keep the rows whose ``mode`` column equals this (default ``excite``, the lead's
        excitation flight); ``"all"`` keeps every row.  A log without a ``mode`` column is used
        whole.

    Returns
    -------
    LogSeries
        Times relative to the first row of the file.

    Raises
    ------
    LogError
        Unreadable or empty file, missing or non-numeric column, no row in ``mode``, fewer than
        2 complete rows.
    """
    p = str(path)
    try:
        cols = read_log(Path(path))
    except OSError as err:
        raise LogError(f"{p}: cannot read log ({err.strerror or err})") from None
    except (UnicodeDecodeError, ValueError) as err:
        raise LogError(f"{p}: not a swarmctl CSV log ({err})") from None
    if not cols:
        raise LogError(f"{p}: empty file (expected a CSV header with columns {', '.join(CSV_COLUMNS)})")
    for name, meaning in CSV_COLUMNS.items():
        if name not in cols:
            raise LogError(f"{p}: missing column '{name}' ({meaning}); columns found: {', '.join(cols)}")
    t = _numeric(cols, "t_s", p)
    if t.size == 0:
        raise LogError(f"{p}: no data rows")
    notes = []
    keep = np.ones(t.size, dtype=bool)
    if "mode" in cols and mode != "all":
        modes = np.asarray([str(m) for m in cols["mode"]])
        keep = modes == mode
        if not np.any(keep):
            found = ", ".join(dict.fromkeys(modes.tolist()))
            raise LogError(f"{p}: no rows with mode '{mode}' in column 'mode' (found: {found}); "
                           "choose one with --mode NAME, or --mode all")
        notes.append(f"rows with mode '{mode}': {int(keep.sum())} of {t.size}")
    elif "mode" not in cols:
        notes.append("no 'mode' column: every row used")
    u = _numeric(cols, "u_n", p)
    vz = _numeric(cols, "vz_mps", p)
    exc = _numeric(cols, "exc_n", p) if "exc_n" in cols else None
    if exc is None:
        notes.append("no 'exc_n' column: the frequency-response estimate has no instrument "
                     "(S_uy/S_uu, biased by the feedback)")
    finite = np.isfinite(t) & np.isfinite(u) & np.isfinite(vz)
    if exc is not None:
        finite &= np.isfinite(exc)
    dropped = int(np.count_nonzero(keep & ~finite))
    if dropped:
        notes.append(f"{dropped} rows with empty or non-finite values skipped")
    keep &= finite
    if np.count_nonzero(keep) < 2:
        raise LogError(f"{p}: fewer than 2 complete rows (t_s, u_n, vz_mps) to identify from")
    t0 = float(t[0]) if math.isfinite(t[0]) else float(t[keep][0])
    tk = t[keep] - t0
    if np.any(np.diff(tk) <= 0):
        raise LogError(f"{p}: column 't_s' must increase from row to row")
    return LogSeries(source=p, t_s=tk, u_n=u[keep], t_y_s=tk, vz_mps=vz[keep],
                     exc_n=None if exc is None else exc[keep], notes=tuple(notes))


def logging_interval_s(t_s) -> float:
    """Median interval between distinct time stamps [s] of one logged topic (0 for fewer than 2).

    Parameters
    ----------
    t_s : array_like
        Time stamps of the samples [s], in log order.

    Returns
    -------
    float
    """
    d = np.diff(np.unique(np.asarray(t_s, dtype=float)))
    return float(np.median(d)) if d.size else 0.0


def _dataset(ulog, name: str):
    try:
        return ulog.get_dataset(name)
    except (KeyError, IndexError, ValueError):
        return None


def _field(ds, name: str, topic: str, path: str) -> np.ndarray:
    if name not in ds.data:
        raise LogError(f"{path}: topic '{topic}' has no field '{name}' (fields: {', '.join(ds.data)})")
    return np.asarray(ds.data[name], dtype=float)


def read_ulog(path: str | Path, mass_kg: float | None = None, hover_thrust: float | None = None,
              velocity: str = "auto", window: str = "offboard") -> LogSeries:
    """Read a PX4 ULog for identification (mapping in the module docstring).

    Parameters
    ----------
    path : str or Path
        ``.ulg`` file.
    mass_kg : float, optional
        Vehicle mass [kg]; default the ``SIH_MASS`` parameter when the log has it (SITL SIH).
    hover_thrust : float, optional
        Normalized hover thrust; default the ``MPC_THR_HOVER`` parameter.
    velocity : {'auto', 'groundtruth', 'estimate'}
        ``auto``: the ground truth when logged (SITL), else the estimate.
    window : {'offboard', 'all'}
        Keep offboard, armed, airborne samples, or all of them.

    Returns
    -------
    LogSeries
        Times [s] from the log start; ``input_late_max_s`` the median logging interval of
        ``vehicle_thrust_setpoint`` (0 with the attitude-setpoint fallback).

    Raises
    ------
    LogError
        Unreadable file, missing topic, field or parameter, no sample in the window.
    """
    from pyulog import ULog

    p = str(path)
    topics = ["vehicle_local_position", "vehicle_local_position_groundtruth", "vehicle_thrust_setpoint",
              "vehicle_attitude_setpoint", "vehicle_status", "vehicle_land_detected"]
    try:
        ulog = ULog(p, message_name_filter_list=topics)
    except OSError as err:
        raise LogError(f"{p}: cannot read ULog ({err.strerror or err})") from None
    except Exception as err:  # pyulog raises bare exceptions on corrupt files
        raise LogError(f"{p}: not a readable ULog file ({type(err).__name__}: {err})") from None
    t_start = ulog.start_timestamp
    notes = []

    if velocity not in ("auto", "groundtruth", "estimate"):
        raise ValueError(f"velocity must be auto, groundtruth or estimate, got {velocity!r}")
    truth = _dataset(ulog, "vehicle_local_position_groundtruth")
    est = _dataset(ulog, "vehicle_local_position")
    if velocity == "groundtruth" and truth is None:
        raise LogError(f"{p}: no topic 'vehicle_local_position_groundtruth' (logged in SITL only); "
                       "use --ulog-velocity estimate")
    vel_ds, vel_topic = (truth, "vehicle_local_position_groundtruth") if (
        truth is not None and velocity != "estimate") else (est, "vehicle_local_position")
    if vel_ds is None:
        raise LogError(f"{p}: no topic 'vehicle_local_position' (field 'vz', v_z [m/s] NED)")
    t_y = (_field(vel_ds, "timestamp", vel_topic, p) - t_start) * 1e-6
    vz = _field(vel_ds, "vz", vel_topic, p)
    notes.append(f"output {vel_topic}.vz ({t_y.size} samples)")

    thr_ds = _dataset(ulog, "vehicle_thrust_setpoint")
    thr_topic, thr_field = "vehicle_thrust_setpoint", "xyz[2]"
    if thr_ds is None:
        thr_ds = _dataset(ulog, "vehicle_attitude_setpoint")
        thr_topic, thr_field = "vehicle_attitude_setpoint", "thrust_body[2]"
    if thr_ds is None:
        raise LogError(f"{p}: no thrust topic: expected 'vehicle_thrust_setpoint' (field 'xyz[2]') or "
                       "'vehicle_attitude_setpoint' (field 'thrust_body[2]')")
    t_u = (_field(thr_ds, "timestamp", thr_topic, p) - t_start) * 1e-6
    thrust = -_field(thr_ds, thr_field, thr_topic, p)

    params = ulog.initial_parameters
    if hover_thrust is None:
        if "MPC_THR_HOVER" not in params:
            raise LogError(f"{p}: no parameter 'MPC_THR_HOVER' in the log; give --hover-thrust")
        hover_thrust = float(params["MPC_THR_HOVER"])
        notes.append(f"hover thrust MPC_THR_HOVER = {hover_thrust:.4g}")
    if mass_kg is None:
        if "SIH_MASS" not in params:
            raise LogError(f"{p}: converting thrust to dF_z [N] needs the mass: give --mass-kg "
                           "(no parameter 'SIH_MASS' in the log)")
        mass_kg = float(params["SIH_MASS"])
        notes.append(f"mass SIH_MASS = {mass_kg:.4g} kg")
    if not (hover_thrust > 0 and mass_kg > 0):
        raise LogError(f"{p}: mass ({mass_kg}) and hover thrust ({hover_thrust}) must be > 0")
    u = mass_kg * GRAVITY_MPS2 * (1.0 - thrust / hover_thrust)
    notes.append(f"input dF_z = m g (1 - T/T_h) from {thr_topic}.{thr_field} ({t_u.size} samples), "
                 f"m = {mass_kg:g} kg, T_h = {hover_thrust:g}")

    keep = np.ones(t_u.size, dtype=bool)
    if window == "offboard":
        status = _dataset(ulog, "vehicle_status")
        if status is None:
            raise LogError(f"{p}: no topic 'vehicle_status' to find the offboard part; use --ulog-window all")
        ts = (_field(status, "timestamp", "vehicle_status", p) - t_start) * 1e-6
        idx = np.clip(np.searchsorted(ts, t_u, side="right") - 1, 0, ts.size - 1)
        nav = _field(status, "nav_state", "vehicle_status", p)[idx]
        armed = _field(status, "arming_state", "vehicle_status", p)[idx]
        keep = (nav == NAV_STATE_OFFBOARD) & (armed == ARMING_STATE_ARMED) & (t_u >= ts[0])
        land = _dataset(ulog, "vehicle_land_detected")
        if land is not None:
            tl = (_field(land, "timestamp", "vehicle_land_detected", p) - t_start) * 1e-6
            il = np.clip(np.searchsorted(tl, t_u, side="right") - 1, 0, tl.size - 1)
            keep &= (_field(land, "landed", "vehicle_land_detected", p)[il] == 0) | (t_u < tl[0])
        if not np.any(keep):
            raise LogError(f"{p}: no sample in offboard flight (vehicle_status.nav_state == "
                           f"{NAV_STATE_OFFBOARD}, armed, not landed); use --ulog-window all or --t-start/--t-end")
        notes.append(f"offboard, armed, airborne: {int(keep.sum())} of {t_u.size} thrust samples")
    elif window != "all":
        raise ValueError(f"window must be offboard or all, got {window!r}")
    if thr_topic == "vehicle_thrust_setpoint":  # republished every rate-controller cycle
        late_s = logging_interval_s(t_u)
        notes.append(f"{thr_topic} logged every {1e3 * late_s:.3g} ms (median), republished every controller "
                     "cycle: a thrust value is stamped up to that long after it began to act")
    else:  # published once per setpoint: a logged sample keeps the stamp of its own publication
        late_s = 0.0
    order = np.argsort(t_u[keep], kind="stable")
    t_keep, u_keep = t_u[keep][order], u[keep][order]
    uniq = np.concatenate([[True], np.diff(t_keep) > 0])
    return LogSeries(source=p, t_s=t_keep[uniq], u_n=u_keep[uniq], t_y_s=t_y, vz_mps=vz,
                     exc_n=None, notes=(*notes, "no excitation record in a ULog: frequency response "
                                        "without instrument (S_uy/S_uu, biased by the feedback)"),
                     input_late_max_s=late_s)


def read_series(path: str | Path, mode: str = "excite", mass_kg: float | None = None,
                hover_thrust: float | None = None, velocity: str = "auto",
                window: str = "offboard") -> LogSeries:
    """Read a ``.ulg`` with :func:`read_ulog`, anything else with :func:`read_flight_csv`."""
    if Path(path).suffix.lower() == ".ulg":
        return read_ulog(path, mass_kg=mass_kg, hover_thrust=hover_thrust, velocity=velocity, window=window)
    return read_flight_csv(path, mode=mode)


def crop(series: LogSeries, t_start_s: float | None = None, t_end_s: float | None = None) -> LogSeries:
    """Keep the samples with ``t_start_s <= t <= t_end_s`` [s] (times of the series)."""
    if t_start_s is None and t_end_s is None:
        return series
    lo = -math.inf if t_start_s is None else float(t_start_s)
    hi = math.inf if t_end_s is None else float(t_end_s)
    ku = (series.t_s >= lo) & (series.t_s <= hi)
    ky = (series.t_y_s >= lo) & (series.t_y_s <= hi)
    if np.count_nonzero(ku) < 2 or np.count_nonzero(ky) < 2:
        raise LogError(f"{series.source}: fewer than 2 samples between t = {lo:g} and {hi:g} s "
                       f"(the record spans {series.t_s[0]:.2f}..{series.t_s[-1]:.2f} s)")
    return LogSeries(source=series.source, t_s=series.t_s[ku], u_n=series.u_n[ku], t_y_s=series.t_y_s[ky],
                     vz_mps=series.vz_mps[ky], exc_n=None if series.exc_n is None else series.exc_n[ku],
                     notes=(*series.notes, f"time window {lo:g}..{hi:g} s"),
                     input_late_max_s=series.input_late_max_s)
