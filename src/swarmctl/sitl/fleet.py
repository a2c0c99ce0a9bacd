"""The PX4 SITL fleet of a swarm config: one SIH instance per drone, their ground truth, and an
emulated Motive streaming that truth (``swarmctl sim --graph`` with ``backend: sitl``).

Drone ``d`` is instance ``d.system_id - 1`` (the config loader checks that its URL is the port
that instance sends to). With ``sitl.start: false`` the instances are expected to be running
already (started by the user, see sitl/README.md) and only the truth and the emulator are run.
With ``mocap.source: natnet`` a NatNet emulator serves each vehicle's true pose
(HIL_STATE_QUATERNION, :mod:`swarmctl.sitl.truth`) as its rigid body, with the configured noise,
latency and dropouts: the agents then fly exactly the pipeline of a lab with OptiTrack
(NatNet -> agent z, v_z; agent -> PX4 as vision).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
from pathlib import Path

from swarmctl.config import SwarmConfig
from swarmctl.sitl.instances import Px4Build, Px4SitlInstance, SitlError
from swarmctl.sitl.truth import TRUTH_COLUMNS, SitlTruthLink, TruthPoseSource

log = logging.getLogger(__name__)


def sitl_instances(cfg: SwarmConfig, workdir: Path) -> list[Px4SitlInstance]:
    """One (not yet started) instance per drone, each in ``workdir/inst<i>``, booting with the
    drone's ``px4_params`` (the swarm's, with its own merged over them) when ``px4_param_policy`` is
    ``set`` (``verify`` leaves the vehicle as it boots: the agents then only check).

    Raises
    ------
    SitlError
        No usable PX4 build is named (``sitl.px4_dir`` / ``$SWARMCTL_PX4_DIR``).
    """
    build = Px4Build.locate(cfg.sitl.px4_dir)
    return [Px4SitlInstance(build, d.system_id - 1, Path(workdir) / f"inst{d.system_id - 1}", cfg.sitl.model,
                            params=cfg.px4_params_of(d.id) if cfg.px4_param_policy == "set" else {},
                            speed_factor=cfg.sitl.speed_factor) for d in cfg.drones]


async def run_sitl_fleet(cfg: SwarmConfig, workdir: Path, stop: asyncio.Event, emulator_config=None) -> None:
    """Start the fleet, print one ``vehicle ...`` line per drone when its truth flows, serve until
    ``stop`` is set, then stop everything it started.

    Parameters
    ----------
    cfg : SwarmConfig
        ``backend: sitl``.
    workdir : Path
        Parent of the instances' working folders (their parameters and ULogs), and of every
        drone's recorded ground truth ``<drone>.truth.csv``.
    stop : asyncio.Event
        Set to shut down.
    emulator_config : EmulatorConfig or None
        Stream the truth as NatNet frames (None: no emulator).

    Raises
    ------
    SitlError
        An instance did not start, or no truth arrived within ``sitl.boot_timeout_s``.
    """
    from swarmctl.flight_log import FlightLog

    instances = sitl_instances(cfg, workdir) if cfg.sitl.start else []
    Path(workdir).mkdir(parents=True, exist_ok=True)
    links = {d.rigid_body: SitlTruthLink(d.system_id - 1, cfg.sitl.truth_rate_hz,
                                         record=FlightLog(Path(workdir) / f"{d.id}.truth.csv", TRUTH_COLUMNS))
             for d in cfg.drones}
    emulator = None
    watchdog = None
    try:
        for inst in instances:
            inst.start()
        for link in links.values():
            await link.start()
        for d, link in zip(cfg.drones, links.values(), strict=True):
            try:
                await link.wait_first(cfg.sitl.boot_timeout_s)
            except TimeoutError as err:
                inst = next((i for i in instances if i.instance == link.instance), None)
                tail = f"; PX4 said: {inst.tail()}" if inst is not None and inst.tail() else ""
                raise SitlError(f"drone {d.id}: {err}{tail}") from None
        if emulator_config is not None:
            from swarmctl.mocap.emulator import NatNetEmulator
            from swarmctl.mocap.sim_truth import swarm_bodies

            source = TruthPoseSource(links, latency_s=cfg.mocap.emulator.latency_s)
            emulator = NatNetEmulator(swarm_bodies(cfg), source, emulator_config)
            source.clock = lambda: emulator.frame_time_s
            await emulator.start()
            host, port = emulator.command_address
            print(f"natnet emulator: SIH ground truth of {len(links)} vehicles on {host}:{port}, "
                  f"{emulator_config.rate_hz:g} Hz, latency {cfg.mocap.emulator.latency_s * 1e3:g} ms", flush=True)
        for d, link in zip(cfg.drones, links.values(), strict=True):
            inst = next((i for i in instances if i.instance == link.instance), None)
            started = f"started (pid {inst.proc.pid}, folder {inst.workdir})" if inst else "already running"
            print(f"vehicle {d.id}: PX4 SITL instance {link.instance}, sysid {link.system_id}, sends to udp "
                  f"127.0.0.1:{14540 + link.instance}, {started}; truth {cfg.sitl.truth_rate_hz:g} Hz "
                  f"on udp {link.local_port}", flush=True)
        print(f"sitl fleet of {cfg.swarm}: {len(links)} vehicles up; Ctrl-C to stop", flush=True)
        watchdog = asyncio.create_task(_watch(instances, stop))
        await stop.wait()
    finally:
        if watchdog is not None:
            watchdog.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await watchdog
        if emulator is not None:
            await emulator.stop()
        for link in links.values():
            await link.close()
        for inst in instances:
            await asyncio.to_thread(inst.stop)


async def _watch(instances: list[Px4SitlInstance], stop: asyncio.Event) -> None:
    """Report an instance that exits while the fleet runs (its agent sees its telemetry stop)."""
    reported: set[int] = set()
    while not stop.is_set():
        for inst in instances:
            if not inst.alive() and inst.instance not in reported:
                reported.add(inst.instance)
                print(f"PX4 SITL instance {inst.instance} exited: {inst.tail()}", file=sys.stderr, flush=True)
        await asyncio.sleep(1.0)
