"""Run N mock PX4 vehicles in one process.

Three ways to use it:

``async with Fleet(options) as fleet:``
    From asyncio code (tests, ``swarmctl sim``): every vehicle lives on the caller's loop.
``with FleetThread(options) as fleet:``
    From synchronous code: the fleet gets its own event loop in a daemon thread; the
    vehicles' state can be read from the caller's thread (plain attribute reads), and
    :meth:`FleetThread.call` runs a function on the fleet's loop for anything that mutates.
``python -m swarmctl.sim.fleet -n 3 [--client-port 14540] [--sysid 1]``
    As a separate process (isolates the mock's CPU from the client's GIL): prints one line
    per vehicle, then serves until SIGINT/SIGTERM.

Numbering follows PX4 SITL: vehicle i (0-based) gets system id ``sysid + i`` and sends to
``client_port + i`` (PX4: MAV_SYS_ID = i + 1, 14540 + i). :func:`sitl_like_options` builds
that list.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from typing import Any, TypeVar

from swarmctl.heap import freeze_before_flight
from swarmctl.sim.px4_estimator import EstimatorOptions
from swarmctl.sim.px4_params import ParamStore
from swarmctl.sim.vehicle import Counters, MockVehicle, VehicleOptions

__all__ = [
    "Counters",
    "Fleet",
    "FleetThread",
    "MockVehicle",
    "VehicleOptions",
    "main",
    "sitl_like_options",
]

log = logging.getLogger(__name__)
T = TypeVar("T")


def sitl_like_options(count: int, client_host: str = "127.0.0.1", client_port: int = 14540,
                      first_system_id: int = 1, template: VehicleOptions | None = None,
                      seed: int | None = None) -> list[VehicleOptions]:
    """Options for ``count`` vehicles numbered like PX4 SITL instances 0..count-1.

    Parameters
    ----------
    count : int
        Number of vehicles.
    client_host : str
        Ground-station host every vehicle sends to.
    client_port : int
        Port of vehicle 0's client; vehicle i sends to ``client_port + i``.
    first_system_id : int
        System id of vehicle 0; vehicle i has ``first_system_id + i``.
    template : VehicleOptions, optional
        Everything else (plant, battery, params, rates) copied from it.
    seed : int, optional
        When given, vehicle i's noise seed is ``seed + i``.

    Returns
    -------
    list of VehicleOptions
    """
    template = template or VehicleOptions()
    out = []
    for i in range(count):
        est = template.estimator
        if seed is not None:
            est = replace(est, seed=seed + i)
        out.append(replace(template, system_id=first_system_id + i, client_host=client_host,
                           client_port=client_port + i, estimator=est,
                           name=template.name and f"{template.name}{i}"))
    return out


def _check_unique(options: Sequence[VehicleOptions]) -> None:
    seen: dict[tuple[str, int, int], int] = {}
    for i, o in enumerate(options):
        key = (o.client_host, o.client_port, o.system_id)
        if key in seen:
            raise ValueError(
                f"vehicles {seen[key]} and {i} both use system id {o.system_id} towards "
                f"{o.client_host}:{o.client_port}; MAVSDK would merge them into one System")
        seen[key] = i
    sysids = [o.system_id for o in options]
    if len(set(sysids)) != len(sysids):
        log.warning("duplicate system ids %s: a client listening on several of these ports "
                    "with one Mavsdk instance merges them", sysids)


class Fleet:
    """N mock vehicles on the running event loop.

    Parameters
    ----------
    options : iterable of VehicleOptions
        One entry per vehicle. ``(client_host, client_port, system_id)`` must be unique.

    Attributes
    ----------
    vehicles : list of MockVehicle
        In the order of ``options``.
    """

    def __init__(self, options: Iterable[VehicleOptions]) -> None:
        opts = list(options)
        _check_unique(opts)
        self.vehicles: list[MockVehicle] = [MockVehicle(o) for o in opts]

    def __len__(self) -> int:
        return len(self.vehicles)

    def __iter__(self):
        return iter(self.vehicles)

    def by_system_id(self, system_id: int) -> MockVehicle:
        """The first vehicle with ``system_id`` (``KeyError`` if none)."""
        for v in self.vehicles:
            if v.system_id == system_id:
                return v
        raise KeyError(system_id)

    async def start(self) -> None:
        """Bind every vehicle's socket and start its loop; stops the started ones on error."""
        try:
            for v in self.vehicles:
                await v.start()
        except BaseException:
            await self.stop()
            raise

    async def stop(self) -> None:
        """Stop every vehicle (idempotent)."""
        for v in self.vehicles:
            await v.stop()

    async def __aenter__(self) -> Fleet:
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    def describe(self) -> list[str]:
        """One line per vehicle: index, label, sysid, local port, client address."""
        lines = []
        for i, v in enumerate(self.vehicles):
            o = v.options
            try:
                local = f"{v.local_address[1]}"
            except RuntimeError:
                local = "-"
            lines.append(f"vehicle {i} {o.label} sysid={o.system_id} port={local} "
                         f"-> {o.client_host}:{o.client_port}")
        return lines


class FleetThread:
    """A :class:`Fleet` served by its own event loop in a daemon thread (synchronous API).

    Parameters
    ----------
    options : iterable of VehicleOptions
        As for :class:`Fleet`.

    Examples
    --------
    >>> with FleetThread(sitl_like_options(3, client_port=24540)) as fleet:  # doctest: +SKIP
    ...     print("\\n".join(fleet.describe()))
    ...     fleet.call(lambda f: f.vehicles[0].logic.armed)
    """

    def __init__(self, options: Iterable[VehicleOptions]) -> None:
        self.fleet = Fleet(options)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop_event: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    @property
    def vehicles(self) -> list[MockVehicle]:
        """The vehicles (read their attributes freely; mutate only through :meth:`call`)."""
        return self.fleet.vehicles

    def describe(self) -> list[str]:
        """See :meth:`Fleet.describe`."""
        return self.fleet.describe()

    def start(self, timeout_s: float = 10.0) -> FleetThread:
        """Start the thread and wait until every vehicle is bound."""
        if self._thread is not None:
            return self
        self._thread = threading.Thread(target=self._main, name="mock-px4-fleet", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise TimeoutError("mock fleet did not start")
        if self._error is not None:
            raise RuntimeError("mock fleet failed to start") from self._error
        return self

    def _main(self) -> None:
        async def run() -> None:
            self._loop = asyncio.get_running_loop()
            self._stop_event = asyncio.Event()
            try:
                await self.fleet.start()
            except BaseException as exc:
                self._error = exc
                self._ready.set()
                return
            self._ready.set()
            try:
                await self._stop_event.wait()
            finally:
                await self.fleet.stop()

        asyncio.run(run())

    def call(self, fn: Callable[[Fleet], T], timeout_s: float = 5.0) -> T:
        """Run ``fn(fleet)`` on the fleet's loop and return its result."""
        if self._loop is None:
            raise RuntimeError("fleet thread not started")

        async def wrapper() -> T:
            return fn(self.fleet)

        return asyncio.run_coroutine_threadsafe(wrapper(), self._loop).result(timeout_s)

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the vehicles and join the thread (idempotent)."""
        if self._thread is None:
            return
        if self._loop is not None and self._stop_event is not None:
            with contextlib.suppress(RuntimeError):  # loop already closed
                self._loop.call_soon_threadsafe(self._stop_event.set)
        self._thread.join(timeout_s)
        self._thread = None

    def __enter__(self) -> FleetThread:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m swarmctl.sim.fleet",
                                 description="Serve N mock PX4 vehicles (PX4 SITL numbering).")
    ap.add_argument("-n", "--count", type=int, default=1, help="number of vehicles")
    ap.add_argument("--client-host", default="127.0.0.1", help="ground station host")
    ap.add_argument("--client-port", type=int, default=14540,
                    help="vehicle i sends to CLIENT_PORT + i (default 14540)")
    ap.add_argument("--sysid", type=int, default=1, help="system id of vehicle 0")
    ap.add_argument("--seed", type=int, default=None, help="noise seed (vehicle i: SEED + i)")
    ap.add_argument("--position-noise-m", type=float, default=0.0)
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="PX4 parameter override for every vehicle (repeatable)")
    ap.add_argument("--duration-s", type=float, default=None, help="exit after this time")
    return ap.parse_args(argv)


def _parse_param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep:
        raise SystemExit(f"--param needs NAME=VALUE, got {text!r}")
    if name not in ParamStore():
        raise SystemExit(f"--param: unknown PX4 parameter {name!r}; known: "
                         f"{', '.join(ParamStore())}")
    try:
        return name, float(value)
    except ValueError:
        raise SystemExit(f"--param {name}: {value!r} is not a number") from None


async def _serve(args: argparse.Namespace) -> int:
    template = VehicleOptions(params=dict(_parse_param(p) for p in args.param),
                              estimator=EstimatorOptions(position_noise_m=args.position_noise_m))
    options = sitl_like_options(args.count, args.client_host, args.client_port, args.sysid,
                                template, args.seed)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    async with Fleet(options) as fleet:
        freeze_before_flight()  # full GC passes out of the vehicles' loops (swarmctl.heap)
        for line in fleet.describe():
            print(line, flush=True)
        if args.duration_s is None:
            await stop.wait()
        else:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), args.duration_s)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point (``python -m swarmctl.sim.fleet``)."""
    args = _parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    return asyncio.run(_serve(args))


if __name__ == "__main__":
    sys.exit(main())
