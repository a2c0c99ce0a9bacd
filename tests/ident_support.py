"""Closed-loop data from known systems, and logs fabricated from them, for the identification tests.

The plant is a continuous transfer function sampled exactly (zero-order hold) at the loop period,
with its delay as whole samples; the loop is closed by :class:`swarmctl.control.pid.PID` on the
*measured* ``v_z`` (true output + white noise), and the excitation is added to the PID output --
the structure of the paper's identification flights and of ``swarmctl excite``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import linalg, signal

from swarmctl.control.pid import PID, PIDGains
from swarmctl.ident.dataset import IdentData

#: The paper's G_vz(s) and its printed PID (docs/control.md).
PAPER = ((0.319, 29.92), (1.0, 14.03, 3.099), 0.02, PIDGains(2.8730522, 1.4166924, 0.0784621, 0.022))
#: SIH-like airframe: 1/((s + 1)(0.05 s + 1)) e^{-0.04 s} m/s per N, with the PID tune designs for it.
SIH = ((20.0,), (1.0, 21.0, 20.0), 0.04, PIDGains(5.6967, 2.8094, 0.15560, 0.022))


@dataclass(frozen=True)
class LoopRecord:
    """One closed-loop run: time [s], input dF_z [N], measured and true v_z [m/s], excitation [N]."""

    t_s: np.ndarray
    u_n: np.ndarray
    vz_mps: np.ndarray
    vz_true_mps: np.ndarray
    exc_n: np.ndarray

    def data(self, source: str = "synthetic") -> IdentData:
        """As an identification record."""
        return IdentData(source=source, dt_s=float(self.t_s[1] - self.t_s[0]), t_s=self.t_s,
                         u_n=self.u_n, vz_mps=self.vz_mps, exc_n=self.exc_n)


def zoh(num, den, dt_s: float):
    """Exact ZOH sample ``(A, B, C, D)`` of ``num/den``."""
    a, b, c, d = signal.tf2ss(num, den)
    n = a.shape[0]
    block = np.zeros((n + 1, n + 1))
    block[:n, :n], block[:n, n:] = a, b
    e = linalg.expm(block * dt_s)
    return e[:n, :n], e[:n, n:], c, d


def closed_loop(num, den, delay_s: float, gains: PIDGains, excitation, duration_s: float,
                noise_mps: float, seed: int, dt_s: float = 0.02) -> LoopRecord:
    """Simulate the loop ``u = PID(0 - y_meas) + r``, ``y = G u`` (delay in whole samples)."""
    a, b, c, _ = zoh(num, den, dt_s)
    delay = round(delay_s / dt_s)
    rng = np.random.default_rng(seed)
    pid = PID(gains)
    n = round(duration_s / dt_s)
    x = np.zeros(a.shape[0])
    queue = [0.0] * delay
    t = np.arange(n) * dt_s
    u, y, y_true, r = (np.zeros(n) for _ in range(4))
    for k in range(n):
        y_true[k] = float(c[0] @ x)
        y[k] = y_true[k] + noise_mps * rng.standard_normal()
        r[k] = excitation.value(t[k])
        u[k] = pid.step(0.0, y[k], dt_s) + r[k]
        queue.append(u[k])
        x = a @ x + b[:, 0] * queue.pop(0)
    return LoopRecord(t, u, y, y_true, r)


def write_excite_csv(path: Path, rec: LoopRecord, exc_column: bool = True, t0_s: float = 1.7e9,
                     hover_s: float = 2.0) -> Path:
    """A swarmctl tick log of an excitation flight, written by the real :class:`FlightLog`.

    Columns :data:`swarmctl.agent.LOG_COLUMNS` (which hold ``exc_n``; without it when
    ``exc_column`` is False, as logs of older versions); ``mode`` is ``ready`` for the first
    ``hover_s`` seconds, then ``excite``; wall-clock ``t_s``.
    """
    from swarmctl.flight_log import FlightLog
    from swarmctl.log_schema import LOG_COLUMNS

    columns = [c for c in LOG_COLUMNS if exc_column or c != "exc_n"]
    log = FlightLog(Path(path), columns)
    for k in range(rec.t_s.size):
        row = dict.fromkeys(columns, "")
        row.update(t_s=t0_s + float(rec.t_s[k]), mode="ready" if rec.t_s[k] < hover_s else "excite",
                   z_m=-1.5, vz_mps=float(rec.vz_mps[k]), u_n=float(rec.u_n[k]), exc_n=float(rec.exc_n[k]),
                   thrust_norm=0.5 - float(rec.u_n[k]) / 20.0, px4_mode="OFFBOARD", armed=True)
        log.row([row[c] for c in columns])
    log.close()
    return Path(path)


_ULOG_TYPES = {"uint64_t": "Q", "float": "f", "uint8_t": "B", "bool": "?", "int32_t": "i"}


def write_ulog(path: Path, topics: dict, params: dict, start_us: int = 1_000_000) -> Path:
    """A minimal valid ULog file (format version 1) written from scratch.

    Parameters
    ----------
    path : Path
        File to write.
    topics : dict
        ``name -> (fields, rows)``: ``fields`` a list of ``(type, name)`` with ``timestamp``
        (``uint64_t``) first, array fields as ``("float[3]", "xyz")``; ``rows`` a list of tuples
        (arrays flattened).
    params : dict
        ``name -> float or int`` (float32 / int32 parameters).
    start_us : int
        Header timestamp [µs].
    """
    import struct

    def msg(kind: bytes, payload: bytes) -> bytes:
        return struct.pack("<HB", len(payload), kind[0]) + payload

    out = bytearray(b"ULog\x01\x12\x35" + b"\x01" + struct.pack("<Q", start_us))
    out += msg(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
    for name, (fields, _rows) in topics.items():
        out += msg(b"F", f"{name}:{''.join(f'{t} {n};' for t, n in fields)}".encode())
    out += msg(b"I", _info_key("char[3] sys_name") + b"PX4")
    for name, value in params.items():
        key, fmt = (f"int32_t {name}", "<i") if isinstance(value, int) else (f"float {name}", "<f")
        out += msg(b"P", _info_key(key) + struct.pack(fmt, value))
    for msg_id, name in enumerate(topics):
        out += msg(b"A", struct.pack("<BH", 0, msg_id) + name.encode())
    rows = []
    for msg_id, (fields, data) in enumerate(topics.values()):
        fmt = "<" + "".join(_ULOG_TYPES[t.split("[")[0]] * (int(t.split("[")[1][:-1]) if "[" in t else 1)
                            for t, _ in fields)
        rows += [(row[0], msg_id, struct.pack(fmt, *row)) for row in data]
    for _t, msg_id, payload in sorted(rows, key=lambda r: (r[0], r[1])):
        out += msg(b"D", struct.pack("<H", msg_id) + payload)
    Path(path).write_bytes(bytes(out))
    return Path(path)


def _info_key(key: str) -> bytes:
    return bytes([len(key)]) + key.encode()


def write_sitl_ulog(path: Path, rec: LoopRecord, mass_kg: float = 1.0, hover_thrust: float = 0.5,
                    start_us: int = 5_000_000, truth_offset_us: int = 2_000) -> Path:
    """A SITL-like ULog of an offboard excitation: ground truth v_z and thrust setpoint at the loop rate.

    The first 2 s are in position mode (nav_state 2), the rest offboard (14); the thrust is
    ``T = T_h (1 - u / (m g))`` so that ``dF_z = m g (1 - T/T_h)`` recovers ``u``; the ground
    truth is stamped ``truth_offset_us`` after the thrust of the same row (PX4's logger: 0).
    """
    from swarmctl.control.thrust import GRAVITY_MPS2

    t_us = start_us + np.round(rec.t_s * 1e6).astype(np.int64) + 10_000
    thrust = hover_thrust * (1.0 - rec.u_n / (mass_kg * GRAVITY_MPS2))
    topics = {
        "vehicle_local_position_groundtruth": (
            [("uint64_t", "timestamp"), ("float", "vz")],
            [(int(t) + truth_offset_us, float(v)) for t, v in zip(t_us, rec.vz_mps, strict=True)]),
        "vehicle_local_position": ([("uint64_t", "timestamp"), ("float", "vz")],
                                   [(int(t) + 3_000, float(v) + 0.05) for t, v in zip(t_us, rec.vz_mps, strict=True)]),
        "vehicle_thrust_setpoint": ([("uint64_t", "timestamp"), ("float[3]", "xyz")],
                                    [(int(t), 0.0, 0.0, float(-th)) for t, th in zip(t_us, thrust, strict=True)]),
        "vehicle_status": ([("uint64_t", "timestamp"), ("uint8_t", "nav_state"), ("uint8_t", "arming_state")],
                           [(start_us, 2, 2), (int(t_us[0]) + 2_000_000 - 5_000, 14, 2)]),
    }
    return write_ulog(path, topics, {"MPC_THR_HOVER": hover_thrust, "SIH_MASS": mass_kg}, start_us)


def px4_logged_loop(num, den, gains: PIDGains, excitation, duration_s: float, seed: int,
                    sender_period_s: float = 0.0198, latency_s: float = 0.006, log_period_s: float = 0.02,
                    noise_mps: float = 0.01, substep_s: float = 0.001) -> LoopRecord:
    """An offboard loop as PX4's logger records it: the input stamped up to one log period late.

    The sender (the agent) runs at ``sender_period_s`` of simulated time (PX4 SITL runs slightly
    slower than the agent's wall clock: 20 ms there are 19.8 ms here), closes the loop on a noisy
    ``v_z`` and adds the excitation; its command acts ``latency_s`` after it was sent.  The logger
    writes every ``log_period_s`` the command in force (PX4's rate controller republishes it every
    cycle, so it carries the logger's time stamp, not the time it began to act) and the noise-free
    true ``v_z``, both stamped with the logger's time: each new command is stamped 0 to one log
    period after it began to act, the phase drifting over the record.  The plant ``num/den`` is
    integrated by exact ZOH steps of ``substep_s``.

    Returns
    -------
    LoopRecord
        On the logger's time stamps: ``u_n`` the logged command, ``vz_mps`` = ``vz_true_mps`` the
        true output, ``exc_n`` the excitation of the logged command.
    """
    a, b, c, _ = zoh(num, den, substep_s)
    rng = np.random.default_rng(seed)
    pid = PID(gains)
    n_sub = round(duration_s / substep_s)
    send_every = sender_period_s / substep_s
    log_every = round(log_period_s / substep_s)
    lat = round(latency_s / substep_s)
    x = np.zeros(a.shape[0])
    pending: list[tuple[int, float, float]] = []  # (substep it acts from, command, excitation)
    u_now = exc_now = 0.0
    next_send = 0.0
    t_log, u_log, y_log, r_log = [], [], [], []
    for i in range(n_sub):
        t = i * substep_s
        y = float(c[0] @ x)
        if i >= next_send:
            next_send += send_every
            r = excitation.value(t)
            pending.append((i + lat, pid.step(0.0, y + noise_mps * rng.standard_normal(), sender_period_s) + r, r))
        while pending and pending[0][0] <= i:
            _, u_now, exc_now = pending.pop(0)
        if i % log_every == 0:
            t_log.append(t)
            u_log.append(u_now)
            y_log.append(y)
            r_log.append(exc_now)
        x = a @ x + b[:, 0] * u_now
    y_arr = np.asarray(y_log)
    return LoopRecord(np.asarray(t_log), np.asarray(u_log), y_arr, y_arr, np.asarray(r_log))


def mock_excitation_flight(duration_s: float, seed: int, amplitude_n: float = 0.54, band_rps: float = 20.0,
                           noise_mps: float = 0.01, dt_s: float = 0.02) -> IdentData:
    """An excitation flight of the mock PX4's airframe, in simulated time.

    :class:`swarmctl.sim.plant.Plant` (the paper's airframe: thrust lag, lead zero, 20 ms delay
    at 2 ms substeps) at 10 m, held by the leader's real :class:`AltitudeCascade` with the paper's
    gains through :class:`ThrustMap`, a PRBS added to the force as ``swarmctl excite`` does
    (clock a whole number of loop periods, -3 dB edge near ``band_rps``; amplitude default
    0.12 m g), noisy v_z (white, ``noise_mps``) and altitude (5 mm).
    """
    from swarmctl.control.pid import AltitudeCascade
    from swarmctl.control.reference import PRBS
    from swarmctl.control.thrust import GRAVITY_MPS2, ThrustMap
    from swarmctl.sim.plant import Plant, PlantParams

    params = PlantParams()
    plant = Plant.hovering(params, 10.0, max_substep_s=0.002)
    thrust_map = ThrustMap(params.mass_kg, params.mass_kg * GRAVITY_MPS2 / params.max_thrust_n, 0.05, 0.9)
    lo, hi = thrust_map.dfz_limits()
    cascade = AltitudeCascade(PID(PAPER[3], u_min=lo, u_max=hi), kz_per_s=1.0)
    clock = max(1, round(0.443 * 2 * np.pi / band_rps / dt_s)) * dt_s
    prbs = PRBS(amplitude_n, clock, duration_s, seed=seed)
    rng = np.random.default_rng(seed)
    n = round(duration_s / dt_s)
    t = np.arange(n) * dt_s
    u, vz, exc = np.zeros(n), np.zeros(n), np.zeros(n)
    z_hold = float(plant.position_ned_m[2])
    for k in range(n):
        vz[k] = plant.velocity_ned_mps[2] + noise_mps * rng.standard_normal()
        z = plant.position_ned_m[2] + 0.005 * rng.standard_normal()
        exc[k] = prbs.value(t[k])
        u[k] = cascade.step_altitude(z_hold, z, vz[k], dt_s) + exc[k]
        plant.step(dt_s, thrust_map.to_thrust_norm(u[k]))
    return IdentData(source=f"mock flight seed {seed}", dt_s=dt_s, t_s=t, u_n=u, vz_mps=vz, exc_n=exc)
