"""Where an experiment's drones fly: the seam between the paper's experiments and a simulator or PX4.

A *backend* is a function ``fly(flight, out_dir) -> dict[str, DroneTrace]``: it flies the drones of
one :class:`Flight` (a swarm config restricted to the flight's drones and edges, which of them fly
alone, whether it is an endurance flight) and returns, per drone, what its log holds over the
profile. :mod:`swarmctl.experiments` computes every metric from these traces, the same way for
every backend:

* :func:`fly_fast` -- the fast simulator (:mod:`swarmctl.sim.fastsim`), simulated time, pure;
* :func:`fly_mock` -- real agents, MQTT bus and MAVSDK against the mock PX4 fleet, real time:
  exactly ``swarmctl fly`` / ``swarmctl endurance`` on a config written for the flight;
* :func:`fly_sitl` -- the same agents against PX4 SITL instances (the config must be a ``backend:
  sitl`` one, e.g. ``three_chain_sitl.yaml``: its drones keep their instance ports), through a
  mosquitto started for the flight.

Units: SI, NED (``v_z`` positive down), time from the leader's profile start [s].
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarmctl.config import SwarmConfig

__all__ = ["BACKENDS", "DroneTrace", "Flight", "fast_flight", "fly_fast", "fly_mock", "fly_sitl", "traces_from_logs"]

@dataclass(frozen=True)
class Flight:
    """One flight of an experiment.

    Attributes
    ----------
    name : str
        Unique within the experiment, e.g. ``'pid-120g'`` (a folder name).
    cfg : SwarmConfig
        The swarm that flies: drones (with their ``sim:`` airframe and truth), edges, controller
        parameters and profile.
    solo : dict of str to str
        Drones that fly alone, not as a swarm: id -> ``'pid'`` or ``'mrac'`` (eq. 6a against an
        on-board reference model, the paper's Experiments 1 and 4).
    endurance : bool
        Repeat the profile until critical battery or lost tracking (Experiment 4).
    max_duration_s : float
        Cap of an endurance flight [s].
    """

    name: str
    cfg: SwarmConfig
    solo: dict = field(default_factory=dict)
    endurance: bool = False
    max_duration_s: float = 1800.0


@dataclass(frozen=True)
class DroneTrace:
    """What one drone's log holds over the profile (the input of every metric).

    Attributes
    ----------
    law : {'pid', 'mrac', 'eq6a', 'eq10'}
        What it flew.
    t_s : ndarray, shape (N,)
        Time since the leader's profile start [s].
    r_mps : ndarray, shape (N,)
        Reference of the profile at ``t_s`` [m/s].
    vz_mps : ndarray, shape (N,)
        ``v_z`` the vehicle reported (its estimate, as logged) [m/s], NED.
    nb_vz_mps : ndarray, shape (N,)
        In-neighbour's ``v_z`` as the drone used it (nan when it hears nobody) [m/s].
    thrust_norm : ndarray, shape (N,)
        Normalized thrust sent [0..1].
    u_n : ndarray, shape (N,)
        Controller output ``dF_z`` [N].
    battery_v, battery_current_a : ndarray, shape (N,)
        Battery voltage [V] and current [A] (nan if unknown).
    gain_norm : ndarray, shape (N,)
        Norm of the adaptive parameters (0 for the PID).
    end : str
        How the flight ended (endurance: critical battery / tracking failed / cap).
    """

    law: str
    t_s: np.ndarray
    r_mps: np.ndarray
    vz_mps: np.ndarray
    nb_vz_mps: np.ndarray
    thrust_norm: np.ndarray
    u_n: np.ndarray
    battery_v: np.ndarray
    battery_current_a: np.ndarray
    gain_norm: np.ndarray
    end: str = ""


def _law(flight: Flight, drone_id: str) -> str:
    from swarmctl.graph import SwarmGraph

    if drone_id in flight.solo:
        return flight.solo[drone_id]
    return SwarmGraph.from_config(flight.cfg).law(drone_id)


# ---------------------------------------------------------------------------- fast simulator

def fly_fast(flight: Flight, out_dir: Path | None = None) -> dict[str, DroneTrace]:
    """Fly ``flight`` in the fast simulator (simulated time; ``out_dir`` unused): the agents' own
    core for every drone (:mod:`swarmctl.sim.fastsim`), from the takeoff, with a battery (its
    ``sim:`` cells and capacity, full), the config's failsafes; messages arrive one control tick
    late. Drones in ``flight.solo`` are simulated one at a time (they do not hear each other).
    """
    from swarmctl.agent import make_reference
    from swarmctl.graph import SwarmGraph

    cfg = flight.cfg
    graph = SwarmGraph.from_config(cfg)
    reference = make_reference(cfg, endless=flight.endurance)
    groups = [[(i, law)] for i, law in flight.solo.items()]
    swarm = [(d.id, None) for d in cfg.drones if d.id not in flight.solo]
    if swarm:
        groups.append(swarm)
    out = {}
    for group in groups:
        res = fast_flight(cfg, dict(group), flight.max_duration_s if flight.endurance else None)
        t0 = res.profile_start_s
        for drone_id, solo in group:
            i = res.index(drone_id)
            m = res.in_profile[i]
            nb = np.full(len(res.t), np.nan)  # the in-neighbour's v_z as received: one tick late
            hears = None if solo else (graph.in_neighbours(drone_id) or [None])[0]
            if hears is not None:
                nb[1:] = res.vz_measured[res.index(hears)][:-1]
            out[drone_id] = DroneTrace(
                law=_law(flight, drone_id), t_s=res.t[m] - t0,
                r_mps=np.array([reference.value(x) for x in res.t[m] - t0]),
                vz_mps=res.vz_measured[i][m], nb_vz_mps=nb[m], thrust_norm=res.thrust_norm[i][m], u_n=res.u[i][m],
                battery_v=res.battery_v[i][m], battery_current_a=res.battery_current_a[i][m],
                gain_norm=res.gain_norm[i][m], end=res.ended[drone_id][1])
    return out


def fast_flight(cfg: SwarmConfig, drones: dict[str, str | None], endurance_s: float | None = None,
                duration_s: float | None = None):
    """One fast-simulator flight of some of ``cfg``'s drones (:mod:`swarmctl.sim.fastsim`): the
    agents' own core from the takeoff, each drone's ``sim:`` airframe and truth, its battery (full),
    the config's controllers and failsafes, one control tick of bus delay.

    Parameters
    ----------
    cfg : SwarmConfig
    drones : dict of str to str or None
        The drones that fly: id -> ``None`` (its role in the graph) or a solo law (``'pid'``,
        ``'mrac'``: it flies alone as the leader of its own flight).
    endurance_s : float, optional
        An endurance flight of this cap [s] (solo drones repeat the profile until its end).
    duration_s : float, optional
        Profile length [s] (default ``cfg.profile.duration_s``).

    Returns
    -------
    swarmctl.sim.fastsim.SimResult
    """
    from swarmctl.agent import ControllerParams, EnduranceLimits, make_reference
    from swarmctl.graph import SwarmGraph
    from swarmctl.sim.battery import BatteryParams
    from swarmctl.sim.fastsim import SimDrone, simulate
    from swarmctl.sim.sim_cmd import plant_params, truth_of

    graph = SwarmGraph.from_config(cfg)
    group = []
    for drone_id, solo in drones.items():
        d = cfg.drone(drone_id)
        role, hears = ("leader", None) if solo else (d.role, (graph.in_neighbours(d.id) or [None])[0])
        group.append(SimDrone(d.id, role, hears, plant_params(d), truth_of(d), seed=d.sim.seed, solo_law=solo))
    s = cfg.drone(group[0].id).sim
    return simulate(group, ControllerParams.from_config(cfg), make_reference(cfg, endless=endurance_s is not None),
                    loop_rate_hz=cfg.loop_rate_hz, altitude_m=cfg.profile.start_altitude_m, delay_ticks=1,
                    takeoff=True, failsafe=cfg.failsafe,
                    duration_s=endurance_s or duration_s or cfg.profile.duration_s,
                    endurance=EnduranceLimits(max_duration_s=endurance_s) if endurance_s else None,
                    battery=BatteryParams(cells=s.battery_cells, capacity_ah=s.battery_capacity_ah))


# ---------------------------------------------------------------------------- mock PX4

def flight_config_file(flight: Flight, path: Path, backend: str) -> Path:
    """Write ``flight.cfg`` as a swarm config YAML at ``path`` for ``backend`` (the config's
    ``backend:`` key) and return it: for ``mock`` on free UDP ports; for ``sitl`` the drones keep
    their ports (PX4 instance ``i`` sends to 14540 + i) and the emulated Motive gets a free port.

    The gains and nominal-model files are referenced by absolute paths, so the written config
    loads from anywhere.
    """
    import socket

    import yaml

    raw = dataclasses.asdict(flight.cfg)
    raw.pop("path", None)
    raw["backend"] = backend
    base = Path(flight.cfg.path).parent
    gains = raw["control"]["leader"]["gains"]
    if isinstance(gains, str):
        raw["control"]["leader"]["gains"] = str((base / gains).resolve())
    if raw["control"]["dmrac"].get("nominal_model"):
        raw["control"]["dmrac"]["nominal_model"] = str((base / raw["control"]["dmrac"]["nominal_model"]).resolve())
    socks = []

    def free_port() -> int:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        return s.getsockname()[1]

    if backend == "sitl":
        raw["mocap"]["command_port"] = free_port()
    else:
        for d in raw["drones"]:
            d["url"] = f"udpin://0.0.0.0:{free_port()}"
    for s in socks:
        s.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def fly_mock(flight: Flight, out_dir: Path) -> dict[str, DroneTrace]:
    """Fly ``flight`` with real agents against the mock PX4 fleet (real time, embedded broker).

    The flight's config is written to ``out_dir/config.yaml`` (``backend: mock``) and flown as
    ``swarmctl fly`` would (solo drones as ``swarmctl endurance`` flies them); the logs stay in
    ``out_dir``.
    """
    return _fly_agents(flight, out_dir, "mock")


def fly_sitl(flight: Flight, out_dir: Path) -> dict[str, DroneTrace]:
    """Fly ``flight`` on PX4 SITL (SIH): one instance per drone, started from the PX4 build the
    config or ``$SWARMCTL_PX4_DIR`` names, the agents on its ground truth through the emulated
    Motive, a mosquitto broker started for the flight (the embedded broker lags under load).
    The PX4 instances' folders and ULogs stay in ``out_dir/px4``."""
    return _fly_agents(flight, out_dir, "sitl")


def _fly_agents(flight: Flight, out_dir: Path, backend: str) -> dict[str, DroneTrace]:
    from swarmctl.agent import Agent, EnduranceLimits
    from swarmctl.config import load_swarm
    from swarmctl.fly import FlightSetupError, check_ports_free, flight_environment, run_agents, starts_vehicles

    out_dir = Path(out_dir)
    cfg = load_swarm(flight_config_file(flight, out_dir / "config.yaml", backend))
    limits = EnduranceLimits(max_duration_s=flight.max_duration_s) if flight.endurance else None

    async def fly() -> dict:
        async with flight_environment(cfg, out_dir, mosquitto=backend == "sitl") as url:
            agents = [Agent(cfg, d.id, url, out_dir, solo=flight.solo.get(d.id), endurance=limits) for d in cfg.drones]
            return await run_agents(agents, "swarmctl experiment")

    try:
        check_ports_free(cfg, listen_s=0.3 if starts_vehicles(cfg) else 0.0)
        results = asyncio.run(fly())
    except FlightSetupError as err:  # nothing took off: every drone's trace is empty, with the reason
        empty = np.zeros(0)
        return {d.id: DroneTrace(_law(flight, d.id), *([empty] * 9), end=f"not flown: {err}") for d in cfg.drones}
    return traces_from_logs(flight, out_dir, {d: r.get("reason", "") for d, r in results.items()})


def traces_from_logs(flight: Flight, run_dir: Path, ends: dict[str, str]) -> dict[str, DroneTrace]:
    """:class:`DroneTrace` of every drone of ``flight`` from the agents' tick logs in ``run_dir``.

    Time is measured from the start of the leader's profile (of the first solo drone's, when the
    flight has no swarm leader).
    """
    from swarmctl.flight_log import read_log

    cols = {d.id: read_log(Path(run_dir) / f"{d.id}.csv") for d in flight.cfg.drones}
    prof = {d: np.asarray(c.get("mode", [])) == "profile" for d, c in cols.items()}
    lead = flight.cfg.leader.id if flight.cfg.leader.id not in flight.solo else next(iter(flight.solo))

    def col(d: str, name: str) -> np.ndarray:
        return np.asarray(cols[d].get(name, []), dtype=float)[prof[d]]

    starts = {d: (col(d, "t_s")[0] if prof[d].any() else math.nan) for d in cols}
    out = {}
    for d in cols:
        t0 = starts[d] if d in flight.solo else starts[lead]
        out[d] = DroneTrace(
            law=_law(flight, d), t_s=col(d, "t_s") - t0, r_mps=col(d, "r_mps"), vz_mps=col(d, "vz_mps"),
            nb_vz_mps=col(d, "nb_vz_mps"), thrust_norm=col(d, "thrust_norm"), u_n=col(d, "u_n"),
            battery_v=col(d, "battery_v"), battery_current_a=col(d, "battery_current_a"),
            gain_norm=col(d, "gain_norm"), end=ends.get(d, ""))
    return out


#: Backend name -> flying function (``--backend``).
BACKENDS = {"fast": fly_fast, "mock": fly_mock, "sitl": fly_sitl}
