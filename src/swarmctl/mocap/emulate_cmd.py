"""``swarmctl mocap-emulate``: run the NatNet emulator (argument parsing and wiring only).

The CLI dispatches here with ``add_arguments(subparser)`` and ``run(args)``. For now the pose
source is a static demo (the named bodies hovering at fixed points); a caller (e.g. the fleet
runner with ``--graph``) passes its own ``pose_source`` to :func:`run`.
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


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the emulator's options to ``parser`` (a sub-command parser)."""
    parser.add_argument(
        "bodies", nargs="*", default=["drone1"], help="rigid body names to stream (ids 1, 2, ... in this order)"
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to bind the command port")
    parser.add_argument(
        "--command-port",
        type=int,
        default=natnet.DEFAULT_COMMAND_PORT,
        help="NatNet command port (default %(default)s)",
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
    parser.add_argument("--noise-position-m", type=float, default=0.0, help="position noise std [m]")
    parser.add_argument("--noise-angle-rad", type=float, default=0.0, help="attitude noise std [rad]")
    parser.add_argument("--seed", type=int, default=0, help="noise seed")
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
        position_noise_std_m=args.noise_position_m,
        angle_noise_std_rad=args.noise_angle_rad,
        seed=args.seed,
        host=args.host,
        command_port=args.command_port,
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
    print(f"natnet emulator: sent {emu.frames_sent} frames", flush=True)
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
    names = list(args.bodies)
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
