"""``swarmctl mocap-emulate``: run the NatNet emulator (argument parsing and wiring only).

The CLI dispatches here with ``add_arguments(subparser)`` and ``run(args)``.

* ``swarmctl mocap-emulate BODY ...``: the named bodies hover at fixed points (static demo).
* ``swarmctl mocap-emulate --graph FILE``: the config's mock vehicles (as ``swarmctl sim``) plus
  an emulator streaming their *true* poses as the drones' rigid bodies, on the config's
  ``mocap.server:mocap.command_port``.
* ``swarmctl mocap-emulate --graph FILE --static``: only the emulator, the config's rigid bodies
  hovering at fixed points.

``--dropout BODY:START_S:END_S`` (repeatable, stream-clock seconds, ``*`` = whole stream) adds
to the config's ``mocap.emulator.dropouts``; ``--noise-position-m``, ``--seed`` and
``--command-port`` override the config.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import signal
import sys
from collections.abc import Sequence

from swarmctl.mocap import natnet
from swarmctl.mocap.emulator import (
    Dropout,
    EmulatedBody,
    EmulatorConfig,
    NatNetEmulator,
    PoseSource,
)
from swarmctl.mocap.frames import MocapFrameConfig

log = logging.getLogger(__name__)


def _version(text: str) -> tuple[int, int]:
    try:
        major, minor = (int(p) for p in text.split(".")[:2])
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"NatNet version must look like 4.1, got {text!r}") from exc
    if (major, minor) < (3, 0):
        raise argparse.ArgumentTypeError("NatNet version must be >= 3.0")
    return major, minor


def _dropout(text: str) -> Dropout:
    try:
        return Dropout.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the emulator's options to ``parser`` (a sub-command parser)."""
    parser.add_argument(
        "bodies", nargs="*", default=None, help="rigid body names to stream (ids 1, 2, ... in this order; "
        "default drone1, or the drones' rigid bodies with --graph)"
    )
    parser.add_argument("--graph", metavar="FILE", default=None,
                        help="swarm config: run its mock vehicles and stream their true poses (mocap section)")
    parser.add_argument("--static", action="store_true",
                        help="with --graph: no vehicles, the config's rigid bodies hover at fixed points")
    parser.add_argument("--dropout", action="append", default=[], type=_dropout, metavar="BODY:START_S:END_S",
                        help="tracking loss of BODY (* = whole stream) on the stream clock [s]; repeatable")
    parser.add_argument("--host", default="127.0.0.1", help="address to bind the command port")
    parser.add_argument(
        "--command-port",
        type=int,
        default=None,
        help=f"NatNet command port (default {natnet.DEFAULT_COMMAND_PORT}, or the config's with --graph)",
    )
    parser.add_argument("--rate-hz", type=float, default=120.0, help="frame rate [Hz]")
    parser.add_argument(
        "--natnet-version", type=_version, default=(4, 1), help="NatNet stream version: 3.1, 4.0, 4.1 (default 4.1)"
    )
    parser.add_argument("--multicast", action="store_true", help="also stream to the multicast group")
    parser.add_argument("--no-unicast", action="store_true", help="do not stream to connected unicast clients")
    parser.add_argument("--multicast-group", default=natnet.DEFAULT_MULTICAST_GROUP)
    parser.add_argument(
        "--data-port", type=int, default=natnet.DEFAULT_DATA_PORT, help="multicast data port (default %(default)s)"
    )
    parser.add_argument("--up-axis", choices=("y", "z"), default="y", help="Motive up axis (default y, as Motive)")
    parser.add_argument(
        "--yaw-offset-deg", type=float, default=0.0, help="heading of Motive +X from North, towards East [deg]"
    )
    parser.add_argument("--noise-position-m", type=float, default=None, help="position noise std [m] (default 0)")
    parser.add_argument("--noise-angle-rad", type=float, default=0.0, help="attitude noise std [rad]")
    parser.add_argument("--seed", type=int, default=None, help="noise seed (default 0)")
    parser.add_argument("--altitude-m", type=float, default=1.0, help="demo hover altitude above the origin [m]")
    parser.add_argument("--spacing-m", type=float, default=1.0, help="demo spacing of the bodies along East [m]")
    parser.add_argument("--duration-s", type=float, default=0.0, help="stop after this long [s] (0: until interrupted)")


def static_pose_source(names: Sequence[str], altitude_m: float = 1.0, spacing_m: float = 1.0) -> PoseSource:
    """Demo pose source: body ``i`` hovers level, facing North, at
    NED ``(0, i * spacing_m, -altitude_m)`` [m]."""
    poses = {name: ((0.0, i * spacing_m, -altitude_m), (1.0, 0.0, 0.0, 0.0)) for i, name in enumerate(names)}
    return lambda: poses


def config_from_args(args: argparse.Namespace) -> EmulatorConfig:
    """Build the :class:`EmulatorConfig` the parsed arguments describe."""
    return EmulatorConfig(
        rate_hz=args.rate_hz,
        natnet_version=tuple(args.natnet_version),  # type: ignore[arg-type]
        frame=MocapFrameConfig(args.up_axis, math.radians(args.yaw_offset_deg)),
        position_noise_std_m=args.noise_position_m or 0.0,
        angle_noise_std_rad=args.noise_angle_rad,
        seed=args.seed or 0,
        dropouts=tuple(getattr(args, "dropout", ()) or ()),
        host=args.host,
        command_port=natnet.DEFAULT_COMMAND_PORT if args.command_port is None else args.command_port,
        unicast=not args.no_unicast,
        multicast=args.multicast,
        multicast_group=args.multicast_group,
        data_port=args.data_port,
    )


async def serve(
    bodies: Sequence[EmulatedBody], pose_source: PoseSource, config: EmulatorConfig, duration_s: float = 0.0
) -> int:
    """Run an emulator until ``duration_s`` elapses (0: forever) or SIGINT/SIGTERM."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    emu = NatNetEmulator(bodies, pose_source, config)
    await emu.start()
    host, port = emu.command_address
    print(
        f"natnet emulator: NatNet {config.natnet_version[0]}.{config.natnet_version[1]} "
        f"on {host}:{port}, {config.rate_hz:g} Hz, bodies " + ", ".join(f"{b.name}={b.id}" for b in bodies),
        flush=True,
    )
    try:
        if duration_s > 0:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), duration_s)
        else:
            await stop.wait()
    finally:
        await emu.stop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.remove_signal_handler(sig)
    print(f"natnet emulator: sent {emu.frames_sent} frames, dropped {emu.frames_dropped} (more than "
          f"{emu.config.max_late_s * 1e3:g} ms late)", flush=True)
    return 0


def run(args: argparse.Namespace, pose_source: PoseSource | None = None) -> int:
    """Entry point for the CLI: run the emulator; returns the process exit code.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed with :func:`add_arguments`.
    pose_source : PoseSource, optional
        Truth in NED for ``args.bodies``; default: :func:`static_pose_source`.
    """
    if getattr(args, "graph", None):
        return _run_graph(args)
    names = list(args.bodies or ["drone1"])
    if len(set(names)) != len(names):
        print("mocap-emulate: body names must be unique", file=sys.stderr)
        return 2
    try:
        config = config_from_args(args)
    except ValueError as exc:
        print(f"mocap-emulate: {exc}", file=sys.stderr)
        return 2
    bodies = [EmulatedBody(name, i + 1) for i, name in enumerate(names)]
    source = pose_source or static_pose_source(names, args.altitude_m, args.spacing_m)
    try:
        return asyncio.run(serve(bodies, source, config, args.duration_s))
    except OSError as exc:
        print(f"mocap-emulate: cannot bind {args.host}:{args.command_port}: {exc}", file=sys.stderr)
        return 1


def _run_graph(args: argparse.Namespace) -> int:
    """``--graph FILE``: the config's vehicles + emulator (``swarmctl sim`` with mocap forced on),
    or with ``--static`` only the emulator over the config's rigid bodies."""
    from swarmctl.config import load_swarm
    from swarmctl.mocap.sim_truth import emulator_config, swarm_bodies

    cfg = load_swarm(args.graph)
    try:
        config = emulator_config(cfg, args.dropout, noise_std_m=args.noise_position_m, seed=args.seed,
                                 command_port=args.command_port)
    except ValueError as exc:
        print(f"mocap-emulate: {exc}", file=sys.stderr)
        return 2
    if args.static:
        bodies = swarm_bodies(cfg)
        source = static_pose_source([b.name for b in bodies], args.altitude_m, args.spacing_m)
        try:
            return asyncio.run(serve(bodies, source, config, args.duration_s))
        except OSError as exc:
            print(f"mocap-emulate: cannot bind {config.host}:{config.command_port}: {exc}", file=sys.stderr)
            return 1
    from swarmctl.sim import sim_cmd

    args.mocap_emulator = config
    return sim_cmd.run(args)
