"""MocapBridge: NatNet rigid bodies -> PX4 (VISION_POSITION_ESTIMATE) and -> the agents' z, v_z.

One :class:`~swarmctl.mocap.client.NatNetClient` serves every drone the bridge is given
(``{drone id: rigid body name}``; an agent gives only its own). For each drone the bridge

* converts every new *tracking-valid* pose from Motive's frame to PX4 local NED
  (:mod:`swarmctl.mocap.frames`) and updates the vertical state (NED z and a filtered
  finite-difference v_z, :mod:`swarmctl.mocap.vertical`) inside the client's frame callback;
* forwards the pose to PX4 through MAVSDK's mocap plugin at ``forward_rate_hz``
  (:mod:`swarmctl.mocap.forward`): position NED, Z-Y-X Euler angles, a 21-value covariance
  from ``position_std_m`` / ``attitude_std_rad``, ``time_usec`` = receive time [us] and a
  reset counter incremented after every gap longer than ``dropout_warn_s``. Untracked
  samples are never forwarded, and a pose is never forwarded twice: during a dropout PX4
  receives nothing and falls back on its own;
* keeps the age of the last valid pose (the dropout watchdog's input).

:class:`DroneMocap` is what an agent holds: the bridge for its drone plus its
:class:`~swarmctl.mocap.dropout.DropoutMonitor`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from swarmctl.config import MocapConfig
from swarmctl.link.drone_link import LinkError
from swarmctl.mocap import frames
from swarmctl.mocap.client import NatNetClient, TrackedPose
from swarmctl.mocap.dropout import DropoutEvent, DropoutMonitor
from swarmctl.mocap.forward import (
    ForwardSchedule,
    odometry_message,
    pose_covariance,
    time_usec,
    vision_position_estimate,
)
from swarmctl.mocap.natnet import FrameOfData
from swarmctl.mocap.vertical import VerticalSample, VerticalVelocityEstimator

log = logging.getLogger(__name__)


class MocapUnavailable(LinkError):
    """No usable pose: the NatNet server did not answer, or does not stream the rigid body.
    The message names the rigid body and the server."""


@dataclass(frozen=True, slots=True)
class ForwardStats:
    """Forwarding counters of one drone.

    Attributes
    ----------
    forwarded : int
        VISION_POSITION_ESTIMATE sent to PX4.
    errors : int
        Sends MAVSDK refused.
    resets : int
        Reset counter sent to PX4 (gaps longer than ``dropout_warn_s``).
    """

    forwarded: int = 0
    errors: int = 0
    resets: int = 0


class MocapBridge:
    """NatNet -> PX4 forwarding and mocap vertical state for several drones.

    Parameters
    ----------
    config : MocapConfig
        The swarm config's ``mocap`` section.
    bodies : mapping of str to str
        Drone id -> Motive rigid-body name.
    clock : callable
        Receive-time clock [s] (monotonic; the agents' clock).
    """

    def __init__(self, config: MocapConfig, bodies: Mapping[str, str],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.bodies = dict(bodies)
        self.frame = frames.MocapFrameConfig(config.up_axis, math.radians(config.yaw_offset_deg))
        self.client = NatNetClient(config.server, command_port=config.command_port, multicast=config.multicast,
                                   multicast_group=config.multicast_group, data_port=config.data_port,
                                   local_address=config.local_address, clock=clock, on_frame=self._on_frame)
        self._vertical = {d: VerticalVelocityEstimator(config.vz_cutoff_hz, max_gap_s=config.dropout_warn_s)
                          for d in self.bodies}
        # north and east rates (the same filtered finite difference), for ODOMETRY's velocity
        self._horizontal = {d: (VerticalVelocityEstimator(config.vz_cutoff_hz, max_gap_s=config.dropout_warn_s),
                                VerticalVelocityEstimator(config.vz_cutoff_hz, max_gap_s=config.dropout_warn_s))
                            for d in self.bodies}
        self._new_pose = {d: asyncio.Event() for d in self.bodies}
        self.on_pose: Callable[[str], None] | None = None  # on_pose(drone_id) for every new valid pose
        self._stats = {d: ForwardStats() for d in self.bodies}
        self._tasks: dict[str, asyncio.Task] = {}
        self._covariance = pose_covariance(config.position_std_m, config.attitude_std_rad)

    @property
    def server(self) -> str:
        """``host:port`` of the NatNet server."""
        return f"{self.config.server}:{self.config.command_port}"

    # ------------------------------------------------------------------ lifecycle

    async def start(self, timeout_s: float = 5.0) -> None:
        """Open the client, handshake, read the model definitions, check every rigid body is known.

        Raises
        ------
        MocapUnavailable
            No server answer within ``timeout_s`` [s], or a rigid body Motive does not stream.
        """
        names = ", ".join(repr(b) for b in self.bodies.values())
        try:
            await self.client.start()
            await self.client.connect(timeout_s=timeout_s)
            defs = await self.client.request_model_definitions(timeout_s=timeout_s)
        except (TimeoutError, OSError) as err:
            await self.client.close()
            why = "no answer" if isinstance(err, TimeoutError) else str(err)
            raise MocapUnavailable(f"mocap: rigid body {names}: NatNet server {self.server}: {why} within "
                                   f"{timeout_s:g} s (is Motive streaming, is mocap.server right?)") from None
        missing = [b for b in self.bodies.values() if b not in defs.name_to_id]
        if missing:
            await self.client.close()
            known = ", ".join(sorted(defs.name_to_id)) or "none"
            raise MocapUnavailable(f"mocap: rigid body {', '.join(repr(m) for m in missing)} not streamed by "
                                   f"NatNet server {self.server} (rigid bodies there: {known})")

    async def close(self) -> None:
        """Stop forwarding and close the client (idempotent)."""
        for task in self._tasks.values():
            task.cancel()
        for task in self._tasks.values():
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self._tasks.clear()
        await self.client.close()

    async def wait_first_pose(self, drone_id: str, timeout_s: float) -> VerticalSample:
        """Wait for the first tracking-valid pose of ``drone_id``'s rigid body.

        Raises
        ------
        MocapUnavailable
            None within ``timeout_s`` [s]; the message says whether frames arrived at all.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._vertical[drone_id].sample.samples:
                return self._vertical[drone_id].sample
            await asyncio.sleep(0.02)
        frames_in = self.client.stats.frames_received
        seen = (f"{frames_in} frames arrived, the body was never tracked" if frames_in
                else "no frames arrived (unicast: firewall? multicast: interface?)")
        raise MocapUnavailable(f"mocap: no valid pose of rigid body {self.bodies[drone_id]!r} from NatNet server "
                               f"{self.server} within {timeout_s:g} s: {seen}")

    def forward_to(self, drone_id: str, link) -> None:
        """Start forwarding ``drone_id``'s poses to PX4 through the MAVSDK plugins of ``link``
        (``link.mocap`` for VISION_POSITION_ESTIMATE, ``link.mavlink_direct`` for ODOMETRY)."""
        if drone_id in self._tasks:
            raise RuntimeError(f"already forwarding {drone_id}")
        self._tasks[drone_id] = asyncio.create_task(self._forward(drone_id, link),
                                                    name=f"{drone_id}:mocap-forward")

    # ------------------------------------------------------------------ queries (O(1), for the tick)

    def vertical(self, drone_id: str) -> VerticalSample:
        """Latest mocap vertical state (NED z [m], v_z [m/s]) of ``drone_id``."""
        return self._vertical[drone_id].sample

    def age_s(self, drone_id: str, now_s: float | None = None) -> float:
        """Age of the last valid pose of ``drone_id`` [s] (inf before the first)."""
        return self.client.age_s(self.bodies[drone_id], now_s)

    def latest_valid(self, drone_id: str) -> TrackedPose | None:
        """Latest tracking-valid sample of ``drone_id`` (Motive frame)."""
        return self.client.latest_valid(self.bodies[drone_id])

    def stats(self, drone_id: str) -> ForwardStats:
        """Forwarding counters of ``drone_id``."""
        return self._stats[drone_id]

    # ------------------------------------------------------------------ receive / forward

    def _on_frame(self, frame: FrameOfData, received_s: float) -> None:
        for drone_id, body in self.bodies.items():
            sample = self.client.latest_valid(body)
            if sample is None or sample.frame_number != frame.frame_number:
                continue  # not tracked in this frame
            p_ned = frames.position_motive_to_ned(sample.pose.position_m, self.frame)
            stamp = sample.timestamp_s if sample.timestamp_s > 0 else received_s
            self._vertical[drone_id].update(stamp, float(p_ned[2]), received_s)
            for k, est in enumerate(self._horizontal[drone_id]):
                est.update(stamp, float(p_ned[k]), received_s)
            self._new_pose[drone_id].set()
            if self.on_pose is not None:
                self.on_pose(drone_id)

    async def _forward(self, drone_id: str, plugin) -> None:
        event = self._new_pose[drone_id]
        schedule = ForwardSchedule(self.config.forward_rate_hz)
        gap_s = self.config.dropout_warn_s
        last_frame, last_received = None, None
        forwarded = errors = resets = 0
        while True:
            await event.wait()
            event.clear()
            sample = self.latest_valid(drone_id)
            if sample is None or sample.frame_number == last_frame:
                continue
            if last_received is not None and sample.received_s - last_received > gap_s:
                resets += 1
            last_frame, last_received = sample.frame_number, sample.received_s
            if not schedule.due(sample.received_s):
                continue
            stamp = time_usec(sample.received_s)
            velocity = (self._horizontal[drone_id][0].sample.vz_mps, self._horizontal[drone_id][1].sample.vz_mps,
                        self._vertical[drone_id].sample.vz_mps)
            try:  # a pose the client let through but the conversion rejects must not end this task
                pose = frames.pose_motive_to_ned(sample.pose.position_m, sample.pose.quaternion_xyzw, self.frame)
                if self.config.forward_as == "odometry" and all(math.isfinite(v) for v in velocity):
                    await _send(plugin.mavlink_direct, "send_message", odometry_message(
                        pose.position_ned_m, pose.quaternion_wxyz, velocity, stamp, self._covariance,
                        self.config.velocity_std_mps, resets))
                else:
                    await _send(plugin.mocap, "set_vision_position_estimate", vision_position_estimate(
                        pose.position_ned_m, frames.quaternion_to_euler(pose.quaternion_wxyz), stamp,
                        self._covariance, resets))
                forwarded += 1
            except asyncio.CancelledError:
                raise
            except Exception as err:  # keep forwarding; count, log the first
                errors += 1
                if errors == 1:
                    log.warning("%s: mocap forwarding to PX4 failed: %s", drone_id, err)
            self._stats[drone_id] = ForwardStats(forwarded, errors, resets)


async def _send(plugin, method: str, message) -> None:
    """``plugin.method(message)``, on the loop when the plugin is MAVSDK's asyncio wrapper.

    The wrapper (``MocapAsync``, ``MavlinkDirectAsync``) runs every call in the default thread
    pool: a thread hop, a future and a loop wake-up per pose, 150 a second for three drones at
    50 Hz. The C call behind it only queues one datagram, so it is made directly, as
    :meth:`swarmctl.link.drone_link.DroneLink.set_attitude` does. A plugin without the wrapper's
    ``_plugin`` (a test double) is awaited.
    """
    sync = getattr(plugin, "_plugin", None)
    if sync is not None:
        getattr(sync, method)(message)
    else:
        await getattr(plugin, method)(message)


class DroneMocap:
    """One agent's motion capture: a :class:`MocapBridge` for its own drone and its watchdog.

    Parameters
    ----------
    config : MocapConfig
        The swarm's ``mocap`` section.
    drone_id : str
        The agent's drone.
    rigid_body : str
        Its Motive rigid-body name.
    """

    def __init__(self, config: MocapConfig, drone_id: str, rigid_body: str) -> None:
        self.config = config
        self.drone_id = drone_id
        self.rigid_body = rigid_body
        self.bridge = MocapBridge(config, {drone_id: rigid_body})
        self.monitor = DropoutMonitor(config.dropout_warn_s, config.dropout_land_s)

    async def start(self, link, timeout_s: float) -> VerticalSample:
        """Connect, wait for the first valid pose, start forwarding to PX4; the first sample.

        Raises
        ------
        MocapUnavailable
            As :meth:`MocapBridge.start` / :meth:`MocapBridge.wait_first_pose`.
        """
        await self.bridge.start(min(timeout_s, 5.0))
        try:
            first = await self.bridge.wait_first_pose(self.drone_id, timeout_s)
        except MocapUnavailable:
            await self.bridge.close()
            raise
        self.bridge.forward_to(self.drone_id, link)
        return first

    def age_s(self, now_s: float) -> float:
        """Age of the last valid pose [s] at ``now_s`` (monotonic)."""
        return self.bridge.age_s(self.drone_id, now_s)

    def control_sample(self, now_s: float) -> VerticalSample | None:
        """The sample the controller should use instead of PX4's estimate, or None: only with
        ``use_for_control``, a pose no older than ``dropout_warn_s`` and a finite v_z."""
        if not self.config.use_for_control:
            return None
        s = self.bridge.vertical(self.drone_id)
        if not s.samples or not math.isfinite(s.vz_mps) or now_s - s.received_s > self.config.dropout_warn_s:
            return None
        return s

    def check(self, now_s: float) -> tuple[DropoutEvent, ...]:
        """Advance the dropout watchdog; the transitions (warning, lost, recovered)."""
        return self.monitor.update(self.age_s(now_s))

    def describe(self, event: DropoutEvent) -> str:
        """A log line for a watchdog transition (the land reason for ``lost``)."""
        c = self.config
        if event.kind == "lost":
            return (f"mocap lost: rigid body {self.rigid_body!r} has no valid pose for {event.age_s:.2f} s "
                    f"(> mocap.dropout_land_s {c.dropout_land_s:g} s)")
        if event.kind == "warning":
            return (f"mocap dropout #{event.dropouts}: rigid body {self.rigid_body!r} pose {event.age_s:.2f} s old "
                    f"(> mocap.dropout_warn_s {c.dropout_warn_s:g} s)")
        return f"mocap back: rigid body {self.rigid_body!r} tracked again"

    async def close(self) -> None:
        """Stop forwarding and close the NatNet client."""
        await self.bridge.close()
