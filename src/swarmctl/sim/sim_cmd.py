"""``swarmctl sim --graph FILE``: the simulated vehicles of a swarm config, until Ctrl-C.

``backend: mock``: one mock PX4 per drone (below). ``backend: sitl``: one PX4 SITL instance per
drone with its ground truth (:mod:`swarmctl.sitl.fleet`). Either way, with ``mocap.source:
natnet`` a NatNet emulator streams the simulated truth as the drones' rigid bodies.

The mock fleet:

Each vehicle behaves like PX4 SITL instance i: its own system id, and it sends MAVLink to the
UDP port of the drone's ``url`` (``udpin://0.0.0.0:14541`` -> 127.0.0.1:14541), where the
agent's MAVSDK listens. Per-drone overrides (mass, payload, parameter spread, battery,
COM_OF_LOSS_T, offboard-loss action, noise, and the truth: how the vehicle differs from the
nominal model) come from each drone's ``sim:`` section.
With ``mocap.source: natnet`` a NatNet emulator in the same process streams every vehicle's
true pose as its rigid body (:mod:`swarmctl.mocap.sim_truth`), standing in for Motive.
Prints one line per vehicle and runs until Ctrl-C.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
from dataclasses import fields, replace

import numpy as np

from swarmctl.config import DroneConfig, SwarmConfig, load_swarm
from swarmctl.sim.battery import BatteryParams
from swarmctl.sim.plant import PlantParams, airframe
from swarmctl.sim.px4_estimator import EstimatorOptions
from swarmctl.sim.truth import Truth, truth_preset
from swarmctl.sim.vehicle import MockVehicle, VehicleOptions

#: COM_OBL_RC_ACT values for the config's offboard_loss_action.
OFFBOARD_LOSS_ACTION = {"hold": 5, "land": 4}


def plant_params(drone: DroneConfig) -> PlantParams:
    """The simulated airframe of a drone: its ``sim.airframe`` with its mass, motor time constant and
    payload, and the seeded spread."""
    s = drone.sim
    base = airframe(s.airframe)
    params = replace(base, mass_kg=s.mass_kg or base.mass_kg, motor_tau_s=s.motor_tau_s or base.motor_tau_s,
                     payload_kg=s.payload_kg)
    return params.with_spread(np.random.default_rng(s.seed), s.spread)


def truth_of(drone: DroneConfig) -> Truth:
    """The drone's :class:`Truth`: its ``sim.truth`` preset with the figures the config replaces."""
    t = drone.sim.truth
    return truth_preset(t.preset, **{f.name: getattr(t, f.name) for f in fields(t) if f.name != "preset"})


def vehicle_options(cfg: SwarmConfig) -> list[VehicleOptions]:
    """One :class:`VehicleOptions` per drone of the config."""
    out = []
    for d in cfg.drones:
        if d.udp_port is None:
            raise ValueError(f"{cfg.path}: drone {d.id}: the mock needs a udpin:// or udpout:// URL, got {d.url!r}")
        s = d.sim
        out.append(VehicleOptions(
            system_id=d.system_id, client_host="127.0.0.1", client_port=d.udp_port,
            plant=plant_params(d), truth=truth_of(d),
            battery=BatteryParams(cells=s.battery_cells, capacity_ah=s.battery_capacity_ah),
            battery_soc=s.battery_soc,
            params={"COM_OF_LOSS_T": s.com_of_loss_t_s, "COM_OBL_RC_ACT": OFFBOARD_LOSS_ACTION[s.offboard_loss_action]},
            estimator=EstimatorOptions(velocity_noise_mps=s.noise_vz_mps, seed=s.seed),
            name=d.id,
        ))
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl sim``."""
    parser.add_argument("--graph", required=True, metavar="FILE",
                        help="swarm config YAML (a bare name is looked up among the shipped configs)")
    parser.add_argument("--workdir", metavar="DIR", default=None,
                        help="backend sitl: parent of the PX4 instances' folders (parameters, ULogs); "
                             "default: a new folder under sitl-runs/")


def run(args: argparse.Namespace) -> int:
    """Run the fleet until Ctrl-C / SIGTERM.

    ``args.mocap_emulator`` (an ``EmulatorConfig``, set by ``swarmctl mocap-emulate --graph``)
    forces the NatNet emulator on; otherwise it runs when the config has ``mocap.source: natnet``.
    """
    cfg = load_swarm(args.graph)
    mocap = getattr(args, "mocap_emulator", None)
    if mocap is None and cfg.mocap.source == "natnet":
        from swarmctl.mocap.sim_truth import emulator_config

        mocap = emulator_config(cfg)
    if cfg.backend == "sitl":
        return _run_sitl(cfg, args, mocap)
    if cfg.backend != "mock":
        print(f"swarmctl sim: {cfg.path}: backend {cfg.backend!r} flies real vehicles: nothing to simulate",
              file=sys.stderr)
        return 2
    options = vehicle_options(cfg)

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, stop.set)
        vehicles = [MockVehicle(o) for o in options]
        emulator = None
        try:
            if mocap is not None:
                from swarmctl.mocap.sim_truth import fleet_emulator

                plants = {d.rigid_body: v.plant for d, v in zip(cfg.drones, vehicles, strict=True)}
                emulator = fleet_emulator(cfg, plants, mocap)
                await emulator.start()
                host, port = emulator.command_address
                drops = [f"{d.body or '*'}:{d.start_s:g}:{d.end_s:g}" for d in mocap.dropouts]
                print(f"natnet emulator: true poses of {len(vehicles)} vehicles on {host}:{port}, "
                      f"{mocap.rate_hz:g} Hz, dropouts {drops or 'none'}", flush=True)
            for v, o, d in zip(vehicles, options, cfg.drones, strict=True):
                await v.start()
                host, port = v.local_address
                print(f"vehicle {d.id}: sysid {o.system_id}, sends to udp {o.client_host}:{o.client_port}, "
                      f"listens on {host}:{port}, mass {o.plant.mass_kg:.3f} kg + payload {o.plant.payload_kg:.3f} kg",
                      flush=True)
            print(f"mock fleet of {cfg.swarm}: {len(vehicles)} vehicles up; Ctrl-C to stop", flush=True)
            await stop.wait()
        finally:
            if emulator is not None:
                await emulator.stop()
                print(f"natnet emulator: sent {emulator.frames_sent} frames, dropped {emulator.frames_dropped} "
                      f"(more than {mocap.max_late_s * 1e3:g} ms late: this process was short of CPU)", flush=True)
            for v in vehicles:
                await v.stop()
        print("mock fleet stopped", file=sys.stderr)

    asyncio.run(main())
    return 0


def _run_sitl(cfg: SwarmConfig, args: argparse.Namespace, mocap) -> int:
    """``backend: sitl``: the PX4 SITL fleet until Ctrl-C / SIGTERM; exit 2 when it cannot start."""
    import time
    from pathlib import Path

    from swarmctl.sitl.fleet import run_sitl_fleet
    from swarmctl.sitl.instances import SitlError

    workdir = Path(args.workdir or f"sitl-runs/{time.strftime('%Y%m%d-%H%M%S')}-{cfg.swarm}")

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, stop.set)
        await run_sitl_fleet(cfg, workdir, stop, mocap)

    try:
        asyncio.run(main())
    except (SitlError, OSError) as err:
        print(f"swarmctl sim: {err}", file=sys.stderr)
        return 2
    print("sitl fleet stopped", file=sys.stderr)
    return 0
