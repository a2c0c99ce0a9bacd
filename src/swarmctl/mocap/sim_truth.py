"""Motion capture of the mock fleet: a NatNet emulator streaming the mock vehicles' true poses.

``swarmctl sim`` (and ``swarmctl mocap-emulate --graph``) use it when the config says
``mocap.source: natnet``: every drone's rigid body (``DroneConfig.rigid_body``) is streamed
with the *plant's* true position and attitude (not the vehicle's estimate), converted from
NED into Motive's frame by the emulator, at ``mocap.emulator.rate_hz`` on
``mocap.server:mocap.command_port``, with the configured noise and dropouts.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence

import numpy as np

from swarmctl.config import SwarmConfig
from swarmctl.mocap import frames
from swarmctl.mocap.emulator import Dropout, EmulatedBody, EmulatorConfig, NatNetEmulator


def swarm_bodies(cfg: SwarmConfig) -> list[EmulatedBody]:
    """The rigid bodies of a swarm, streaming ids 1, 2, ... in the order of ``drones``."""
    return [EmulatedBody(d.rigid_body, i + 1) for i, d in enumerate(cfg.drones)]


class SimClockOffset:
    """Offset between the wall clock and a mock vehicle's simulated clock (pure).

    A mock vehicle advances its plant in bursts (every ~10 ms, several physics steps), so its
    simulated time trails the wall clock by a sawtooth of up to one wake period; after a
    clock slip the trail grows for good. The offset ``wall - sim`` right after a burst is the
    smallest one observed: the estimate is the minimum over the current and the previous block
    of ``block_s``, so it follows a slip within two blocks.

    Parameters
    ----------
    block_s : float
        Length of one block [s].
    """

    def __init__(self, block_s: float = 0.25) -> None:
        self.block_s = block_s
        self._block_start_s = -math.inf
        self._current = math.inf
        self._previous = math.inf

    def update(self, wall_s: float, sim_s: float) -> float:
        """Observe the two clocks at one instant [s]; the offset estimate ``wall - sim`` [s]."""
        if wall_s - self._block_start_s >= self.block_s:
            self._previous, self._current = self._current, math.inf
            self._block_start_s = wall_s
        self._current = min(self._current, wall_s - sim_s)
        return min(self._current, self._previous)


class PlantTruth:
    """Pose source of the emulator: the mock vehicles' true poses at the frame's exposure time.

    Each plant's position is extrapolated with its true velocity from its simulated time to
    the frame's nominal exposure time (``clock()``, mapped onto the plant's clock through
    :class:`SimClockOffset`), so successive frames are exactly ``1 / rate_hz`` apart in the
    truth as they are in their timestamps, as with a real Motive, and not aliased by the
    vehicles' physics bursts.

    Parameters
    ----------
    plants : mapping of str to Plant
        Rigid-body name -> :class:`swarmctl.sim.plant.Plant` (``time_s`` [s], ``position_ned_m``
        (3,) [m], ``velocity_ned_mps`` (3,) [m/s], ``attitude_rad`` (3,) roll, pitch, yaw [rad]).
    clock : callable
        Nominal exposure time of the frame being built, on ``time.monotonic`` [s]
        (:attr:`NatNetEmulator.frame_time_s`); default: now.
    max_extrapolation_s : float
        Largest time the truth is extrapolated over [s].
    """

    def __init__(self, plants: Mapping[str, object], clock: Callable[[], float] = time.monotonic,
                 max_extrapolation_s: float = 0.05) -> None:
        self.plants = dict(plants)
        self.clock = clock
        self.max_extrapolation_s = max_extrapolation_s
        self._offsets = {name: SimClockOffset() for name in self.plants}

    def __call__(self) -> dict[str, tuple[tuple[float, float, float], np.ndarray]]:
        """``{name: (position_ned_m (3,), quaternion_ned_wxyz (4,))}`` for every plant."""
        exposure_s = self.clock()
        wall_s = time.monotonic()
        out = {}
        lim = self.max_extrapolation_s
        for name, plant in self.plants.items():
            sim_s = float(plant.time_s)
            offset = self._offsets[name].update(wall_s, sim_s)
            ahead = min(lim, max(-lim, exposure_s - offset - sim_s))
            p, v = plant.position_ned_m, plant.velocity_ned_mps
            roll, pitch, yaw = (float(a) for a in plant.attitude_rad)
            out[name] = ((float(p[0] + v[0] * ahead), float(p[1] + v[1] * ahead), float(p[2] + v[2] * ahead)),
                         frames.euler_to_quaternion(roll, pitch, yaw))
        return out


def fleet_emulator(cfg: SwarmConfig, plants: Mapping[str, object], config: EmulatorConfig) -> NatNetEmulator:
    """A NatNet emulator streaming ``plants`` (rigid-body name -> Plant) as the swarm's rigid bodies,
    sampled at each frame's exposure time."""
    truth = PlantTruth(plants)
    emulator = NatNetEmulator(swarm_bodies(cfg), truth, config)
    truth.clock = lambda: emulator.frame_time_s
    return emulator


def emulator_config(cfg: SwarmConfig, extra_dropouts: Iterable[Dropout] = (),
                    noise_std_m: float | None = None, seed: int | None = None,
                    command_port: int | None = None) -> EmulatorConfig:
    """The emulator of a swarm config's ``mocap`` section (CLI overrides where not None).

    Parameters
    ----------
    cfg : SwarmConfig
        The swarm (``mocap.server``, ``command_port``, ``up_axis``, ``yaw_offset_deg``,
        ``multicast``, ``emulator.*``).
    extra_dropouts : iterable of Dropout
        Added to ``mocap.emulator.dropouts``.
    noise_std_m, seed, command_port : optional
        Override the config's values.
    """
    m = cfg.mocap
    dropouts: Sequence[Dropout] = [Dropout.parse(s) for s in m.emulator.dropouts] + list(extra_dropouts)
    return EmulatorConfig(
        rate_hz=m.emulator.rate_hz,
        frame=frames.MocapFrameConfig(m.up_axis, math.radians(m.yaw_offset_deg)),
        position_noise_std_m=m.emulator.noise_std_m if noise_std_m is None else noise_std_m,
        seed=m.emulator.seed if seed is None else seed,
        dropouts=tuple(dropouts),
        host=m.server,
        command_port=m.command_port if command_port is None else command_port,
        multicast=m.multicast,
        multicast_group=m.multicast_group,
        data_port=m.data_port,
    )
