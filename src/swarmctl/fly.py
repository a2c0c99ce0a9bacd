"""``swarmctl fly --graph FILE``: fly a whole swarm and leave a run folder.

It starts what the config asks for — an embedded MQTT broker when no broker URL is given (a
real mosquitto with ``--distributed``), the mock PX4 fleet in a child process when
``sim: true`` — then the agents (in this process, or one process per drone with
``--distributed``), prints a progress line while flying, lands everything (Ctrl-C lands every
drone before exiting) and writes ``runs/<timestamp>-<swarm>/``: one tick log and one event log
per drone, ``summary.json``, ``summary.md`` and PNG plots.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from swarmctl.cli_checks import check_broker_arg, confirm_real_vehicles
from swarmctl.config import SwarmConfig, load_swarm

log = logging.getLogger("swarmctl.fly")

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl fly``."""
    parser.add_argument("--graph", required=True, metavar="FILE",
                        help="swarm config YAML (a bare name is looked up among the shipped configs)")
    parser.add_argument("--broker", default=None, metavar="URL",
                        help="external MQTT broker mqtt://host:port or mqtts://host:port (default: the config's, "
                        "else embedded); put credentials in security.secrets, not here (argv is public)")
    parser.add_argument("--runs", default="runs", metavar="DIR", help="parent folder of run folders (default runs/)")
    parser.add_argument("--distributed", action="store_true",
                        help="one process per drone (or per --agents-per-process drones) plus a real mosquitto broker")
    parser.add_argument("--agents-per-process", type=int, default=1, metavar="N",
                        help="with --distributed: N drones' agents in each process (default 1; one process "
                        "sustains ~7 at 100 Hz on 2 cores, docs/performance.md)")
    parser.add_argument("--dry-run", action="store_true",
                        help="connect, check health and PX4 parameters (nothing is set), then stop without arming")
    parser.add_argument("--yes", action="store_true",
                        help="backend hardware: arm the real vehicles without asking (for scripts)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    parser.add_argument("--figures", choices=("all", "png", "none"), default="all",
                        help="figures written after the flight: png, svg and pdf (default), png only, or none "
                        "(swarmctl report RUN writes them later)")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every transition to stderr")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``swarmctl fly``; the exit status of :mod:`swarmctl.outcome` (0 every drone
    flew its whole profile and landed, 1 an agent crashed, 2 nothing took off, 3 landed early,
    4 a vehicle not known to be down)."""
    cfg = load_swarm(args.graph)
    check_broker_arg(args.broker)
    if args.agents_per_process < 1 or (args.agents_per_process > 1 and not args.distributed):
        print("swarmctl fly: --agents-per-process needs --distributed and N >= 1", file=sys.stderr)
        return 2
    if cfg.network.late and not args.distributed:
        print(f"swarmctl fly: network.late ({', '.join(cfg.network.late)}) needs --distributed: a late drone's "
              "agent is a process of its own that starts during the flight", file=sys.stderr)
        return 2
    if not confirm_real_vehicles("swarmctl fly", cfg, yes=args.yes, dry_run=args.dry_run):
        return 2
    formats = {"all": None, "png": ("png",), "none": ()}[args.figures]
    return run_and_report("swarmctl fly", cfg, Path(args.runs), args.json, lambda run_dir: fly_swarm(
        cfg, run_dir, broker=args.broker, distributed=args.distributed, progress=not args.quiet,
        dry_run=args.dry_run, formats=formats, agents_per_process=args.agents_per_process))


def run_and_report(name: str, cfg: SwarmConfig, runs: Path, as_json: bool, flight) -> int:
    """Check the ports, make the run folder, run ``flight(run_dir)`` (a coroutine), print the summary.

    Returns the exit status of :mod:`swarmctl.outcome` from the summary's per-drone entries
    (``took_off``, ``mode``, ``landed``, ``completed``, ``crashed``); 2 when the flight could not
    be set up (nothing took off). The status and its meaning go into ``summary.json`` and
    ``run.json`` too.
    """
    from swarmctl.outcome import ExitCode, summary_exit_code
    from swarmctl.run_record import finish_record

    try:
        check_ports_free(cfg, listen_s=0.3 if starts_vehicles(cfg) else 0.0)
        run_dir = new_run_dir(runs, cfg)
        summary = asyncio.run(flight(run_dir))
    except FlightSetupError as err:
        print(f"{name}: {err}", file=sys.stderr)
        return ExitCode.SETUP
    code = summary_exit_code(summary)
    summary["exit_code"], summary["exit"] = int(code), code.meaning
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    finish_record(run_dir, cfg, code)
    if as_json:
        print(json.dumps(summary))
    else:
        print((run_dir / "summary.md").read_text())
        print(f"run folder: {run_dir}")
    if code != ExitCode.OK:
        print(f"{name}: exit {int(code)}: {code.meaning}", file=sys.stderr)
    return int(code)


def new_run_dir(parent: Path, cfg: SwarmConfig) -> Path:
    """A fresh ``<parent>/<YYYYmmdd-HHMMSS>-<swarm>/`` (suffixed if it exists) holding the resolved
    config and the run's record (:func:`swarmctl.run_record.start_record`)."""
    from swarmctl.run_record import start_record

    stamp = time.strftime("%Y%m%d-%H%M%S")
    run_dir = parent / f"{stamp}-{cfg.swarm}"
    n = 1
    while run_dir.exists():
        n += 1
        run_dir = parent / f"{stamp}-{cfg.swarm}-{n}"
    run_dir.mkdir(parents=True)
    start_record(run_dir, cfg)
    return run_dir


class FlightSetupError(RuntimeError):
    """Something the flight needs could not be set up; nothing took off."""


class PortInUseError(FlightSetupError):
    """A drone's MAVLink UDP port is taken (two listeners on one port split the traffic silently)."""


def starts_vehicles(cfg: SwarmConfig) -> bool:
    """The flight starts its own vehicles: the mock fleet, or PX4 SITL with ``sitl.start``."""
    return cfg.backend == "mock" or (cfg.backend == "sitl" and cfg.sitl.start)


def check_ports_free(cfg: SwarmConfig, only: list[str] | None = None, listen_s: float = 0.3) -> None:
    """Fail before anything flies if a drone's ``udpin://`` port is already bound on this machine,
    or if something already sends to it.

    MAVSDK lets two instances bind the same UDP port without an error, and the last one then
    receives everything: another ``swarmctl fly`` or ground station on that port would steal the
    vehicle's telemetry mid-flight. A port that receives datagrams before any vehicle of this
    flight exists means a vehicle is already talking there — typically a PX4 SITL instance left
    running (it sends to 14540 + i) while the mock fleet is about to use the same ports and
    system ids: the agent would fly two vehicles at once. ``listen_s`` is how long the ports are
    watched (all at once) [s]; 0 skips that check (the vehicles are expected to be running).
    """
    import select
    import socket

    socks: dict[socket.socket, object] = {}
    try:
        for d in cfg.drones:
            if (only is not None and d.id not in only) or not d.url.startswith("udpin://") or d.udp_port is None:
                continue
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks[sock] = d
            try:
                sock.bind(("0.0.0.0", d.udp_port))
            except OSError:
                raise PortInUseError(f"{cfg.path}: drone {d.id}: UDP port {d.udp_port} ({d.url}) is already in use "
                                     "on this machine (another swarmctl fly, agent or ground station?)") from None
        if listen_s <= 0 or not socks:
            return
        ready, _, _ = select.select(list(socks), [], [], listen_s)
        for sock in ready:
            d = socks[sock]
            _, addr = sock.recvfrom(4096)
            raise PortInUseError(f"{cfg.path}: drone {d.id}: UDP port {d.udp_port} already receives datagrams from "
                                 f"{addr[0]}:{addr[1]} before its vehicle was started: another vehicle (a PX4 SITL "
                                 "instance still running?) sends there; stop it or give the drones other ports")
    finally:
        for sock in socks:
            sock.close()


def _die_with_parent() -> None:
    """In a child: ask Linux to SIGTERM us when the parent dies (even by SIGKILL)."""
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class SimFleetProcess:
    """The simulated vehicles of a config (``swarmctl sim``: the mock fleet, or PX4 SITL with its
    ground truth) in a child process, so their physics does not share the agents' event loop.

    Parameters
    ----------
    cfg : SwarmConfig
        ``backend: mock`` or ``sitl``.
    log_path : Path
        The child's output.
    workdir : Path or None
        ``backend: sitl``: parent of the PX4 instances' folders (their ULogs end up there).
    """

    def __init__(self, cfg: SwarmConfig, log_path: Path, workdir: Path | None = None) -> None:
        self.cfg = cfg
        self.log_path = log_path
        self.workdir = workdir
        self.proc: subprocess.Popen | None = None
        self._copier: threading.Thread | None = None

    def start(self, timeout_s: float | None = None) -> None:
        """Start and wait until every vehicle is listed as up (SITL: ``sitl.boot_timeout_s`` + 10 s)."""
        if timeout_s is None:
            timeout_s = self.cfg.sitl.boot_timeout_s + 10.0 if self.cfg.backend == "sitl" else 30.0
        argv = [sys.executable, "-m", "swarmctl.cli", "sim", "--graph", self.cfg.path]
        if self.workdir is not None:
            argv += ["--workdir", str(self.workdir)]
        self._log = open(self.log_path, "w")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=self._log, text=True,
                                     preexec_fn=_die_with_parent)
        deadline = time.monotonic() + timeout_s
        up = 0
        while up < len(self.cfg.drones):
            line = self.proc.stdout.readline()
            if not line or time.monotonic() > deadline:
                self.stop()
                lines = self.log_path.read_text(errors="replace").strip().splitlines()
                last = next((ln for ln in reversed(lines) if ln.strip()), "no output")
                raise FlightSetupError(f"{self.cfg.backend} fleet did not start ({last.strip()}); "
                                       f"full log: {self.log_path}")
            self._log.write(line)
            if line.startswith("vehicle "):
                up += 1
        self._log.flush()
        # The rest of its output goes on into the log: unread, it would be lost at exit (the
        # emulator's frame counts), and 64 KiB of it would block the child on a full pipe.
        self._copier = threading.Thread(target=self._copy_output, name="sim-fleet-output", daemon=True)
        self._copier.start()

    def _copy_output(self) -> None:
        for line in self.proc.stdout:
            self._log.write(line)
            self._log.flush()

    def stop(self) -> None:
        """Ctrl-C the fleet, then make sure it is gone."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._copier is not None:
            self._copier.join(5.0)  # EOF once the child is gone
        if getattr(self, "_log", None):
            self._log.close()


#: State messages per second the embedded broker relays in time (10 drones at 50 Hz fly; 20 drones at
#: 50 Hz: no follower heard the leader for 10 s, and all landed; docs/performance.md).
EMBEDDED_BROKER_MAX_STATES_PER_S = 500.0


#: Agent ticks per second one process flew as well as 3 drones on a 2-core machine (10 agents at
#: 100 Hz, 20 at 50 Hz; 20 at 100 Hz flew 4x worse: docs/performance.md, "Agents per process").
PROCESS_MAX_TICKS_PER_S = 1000.0


def warn_if_process_overloaded(n_agents: int, rate_hz: float) -> bool:
    """Warn (and return True) when ``n_agents`` agents at ``rate_hz`` in one process tick more often
    than :data:`PROCESS_MAX_TICKS_PER_S`: late ticks and a worse synchronization are then expected."""
    ticks = n_agents * rate_hz
    if ticks <= PROCESS_MAX_TICKS_PER_S:
        return False
    log.warning("%d agents at %g Hz in one process: %g ticks/s, more than one process flew well on 2 cores "
                "(%g): expect late ticks and a worse synchronization; lower loop_rate_hz, or spread the agents "
                "(swarmctl agent on more machines, --distributed --agents-per-process)", n_agents, rate_hz, ticks,
                PROCESS_MAX_TICKS_PER_S)
    return True


def _mosquitto_installed() -> bool:
    return bool(shutil.which("mosquitto")) or Path("/usr/sbin/mosquitto").exists()


def _embedded_broker_overloaded(cfg: SwarmConfig) -> bool:
    """True when the swarm sends more state messages than the embedded broker relays in time; then
    a mosquitto is started instead when one is installed (said in the log), else a warning."""
    rate = len(cfg.drones) * cfg.loop_rate_hz
    if rate <= EMBEDDED_BROKER_MAX_STATES_PER_S:
        return False
    if _mosquitto_installed():
        log.warning("%d drones at %g Hz send %g state messages/s, more than the embedded broker relays in time "
                    "(%g): starting mosquitto instead", len(cfg.drones), cfg.loop_rate_hz, rate,
                    EMBEDDED_BROKER_MAX_STATES_PER_S)
        return True
    log.warning("%d drones at %g Hz send %g state messages/s, more than the embedded broker relays in time (%g): "
                "followers may not hear their in-neighbours (they then land); install mosquitto or pass "
                "--broker mqtt://...", len(cfg.drones), cfg.loop_rate_hz, rate, EMBEDDED_BROKER_MAX_STATES_PER_S)
    return False


@contextlib.asynccontextmanager
async def flight_environment(cfg: SwarmConfig, run_dir: Path, broker: str | None = None,
                             mosquitto: bool = False):
    """What a flight needs around its agents; yields the broker URL.

    The broker is ``broker``, else the config's, else one started here (amqtt in a child process,
    or a mosquitto subprocess with ``mosquitto=True``); with ``sim: true`` the mock fleet runs in a
    child process. Everything started here is stopped on exit, in reverse order.
    """
    from swarmctl.bus.broker import AmqttProcess, MosquittoBroker
    from swarmctl.bus.peer_bus import redact_url
    from swarmctl.security.join import prepare, secure_broker

    url = broker or cfg.broker
    kind = "external"
    prepare(cfg)  # the swarm's keys (and TLS files) when missing
    async with contextlib.AsyncExitStack() as stack:
        if not url:
            kind = "started here, 127.0.0.1 only"
            if cfg.security.tls:  # the secure bus: TLS, per-drone passwords, the ACL
                b = secure_broker(cfg)
                await b.astart()
                stack.push_async_callback(b.astop)
            elif mosquitto or _embedded_broker_overloaded(cfg):
                b = MosquittoBroker()
                await b.astart()
                stack.push_async_callback(b.astop)
            else:
                if cfg.loop_rate_hz > 100:
                    log.warning("the embedded broker (amqtt, pure Python) lags above 100 Hz (docs/performance.md: "
                                "relay p99 289 ms at 250 Hz, measured in the agents' process); use --broker "
                                "mqtt://... or --distributed at %g Hz", cfg.loop_rate_hz)
                b = AmqttProcess(log_path=run_dir / "broker.log")  # off the agents' loop (docs/bus.md)
                await b.start()
                stack.push_async_callback(b.stop)
            url = b.url
        print_broker(cfg, url, kind)
        if cfg.backend == "mock" or (cfg.backend == "sitl" and (cfg.sitl.start or cfg.mocap.source == "natnet")):
            fleet = SimFleetProcess(cfg, run_dir / f"{cfg.backend}_fleet.log",
                                    workdir=run_dir / "px4" if cfg.backend == "sitl" else None)
            await asyncio.to_thread(fleet.start)
            stack.callback(fleet.stop)
        (run_dir / "broker.txt").write_text(redact_url(url) + "\n")
        yield url


def print_broker(cfg: SwarmConfig, url: str, kind: str) -> None:
    """One line on stderr at the start of every flight: the broker (redacted) and how to watch it."""
    from swarmctl.bus.peer_bus import parse_broker_url, redact_url

    shown = redact_url(url)
    if parse_broker_url(url).tls or shown != url:  # TLS or credentials: the monitor takes them from the config
        watch = f"swarmctl monitor --graph {shlex.quote(str(cfg.path))}"
    else:
        watch = f"swarmctl monitor --broker {shown} --swarm {cfg.swarm}"
    print(f"swarmctl: broker {shown} ({kind}); watch: {watch}", file=sys.stderr, flush=True)


async def common_start(agents: list) -> None:
    """The in-process common start: once every agent (``wait_for_go``) is in ``standby``, go for
    all; when one ends before (it failed its preflight), every other one is stopped before it arms."""
    from swarmctl.modes import ENDED_MODES

    while True:
        modes = {a.drone.id: a.mode for a in agents}
        if all(m == "standby" for m in modes.values()):
            for a in agents:
                a.go("every drone in standby")
            return
        ended = [f"{d} is {m}" for d, m in modes.items() if m in ENDED_MODES]
        if ended:
            for a in agents:
                a.request_stop(why=f"no common start: {', '.join(ended)}")
            return
        await asyncio.sleep(0.05)


async def run_agents(agents: list, name: str, progress=None, starter=None) -> dict:
    """Run agents in this event loop until each has ended; Ctrl-C lands them all.

    Parameters
    ----------
    agents : list of Agent
    name : str
        Command name for the Ctrl-C message.
    progress : coroutine or None
        Progress printer, cancelled at the end.
    starter : coroutine or None
        What starts agents waiting for a go (:func:`common_start`), cancelled at the end.

    Returns
    -------
    dict
        drone id -> {mode, reason, landed, ticks}; a crashed agent is ``failed`` with the exception.
    """
    loop = asyncio.get_running_loop()

    def on_sigint() -> None:
        print(f"\n{name}: Ctrl-C: landing every drone", file=sys.stderr)
        for a in agents:
            a.request_stop()

    with contextlib.suppress(NotImplementedError, RuntimeError):
        loop.add_signal_handler(signal.SIGINT, on_sigint)
    helpers = [asyncio.create_task(c) for c in (progress, starter) if c is not None]
    try:
        done = await asyncio.gather(*(a.run() for a in agents), return_exceptions=True)
    finally:
        for task in helpers:
            task.cancel()
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.remove_signal_handler(signal.SIGINT)
    results = {}
    for a, res in zip(agents, done, strict=True):
        if isinstance(res, BaseException):
            log.error("%s: agent crashed: %r", a.drone.id, res)
            results[a.drone.id] = {"mode": "failed", "reason": f"agent crashed: {res!r}", "landed": False,
                                   "crashed": True}
        else:
            results[a.drone.id] = {"mode": res.mode, "reason": res.reason, "landed": res.landed, "ticks": res.ticks}
    return results


async def fly_swarm(cfg: SwarmConfig, run_dir: Path, broker: str | None = None, distributed: bool = False,
                    progress: bool = True, dry_run: bool = False, formats: tuple[str, ...] | None = None,
                    agents_per_process: int = 1) -> dict:
    """Fly ``cfg`` and return the summary (also written to ``run_dir``, with its figures in ``formats``:
    :func:`swarmctl.report.summarize`); ``distributed``: ``swarmctl agent`` processes of
    ``agents_per_process`` drones each (:func:`process_groups`)."""
    from swarmctl.agent import Agent
    from swarmctl.report import flight_summary

    check_ports_free(cfg, listen_s=0.3 if starts_vehicles(cfg) else 0.0)
    async with flight_environment(cfg, run_dir, broker, mosquitto=distributed) as url:
        if distributed:
            warn_if_process_overloaded(min(agents_per_process, len(cfg.drones)), cfg.loop_rate_hz)
            results = await _fly_distributed(cfg, url, run_dir, progress, dry_run, agents_per_process)
        else:
            warn_if_process_overloaded(len(cfg.drones), cfg.loop_rate_hz)
            agents = [Agent(cfg, d.id, url, run_dir, dry_run=dry_run, wait_for_go=not dry_run) for d in cfg.drones]
            view = _progress(cfg, lambda: {a.drone.id: _agent_view(a) for a in agents}) if progress else None
            results = await run_agents(agents, "swarmctl fly", view, None if dry_run else common_start(agents))
    return flight_summary(run_dir, cfg, results, dry_run=dry_run, formats=formats)


def _agent_view(a) -> dict:
    st, core = a.link.state, a.core
    return {"mode": a.mode, "alt_m": -st.z_m, "vz_mps": st.vz_mps, "r_mps": core.r_mps if core else math.nan,
            "sync_err_mps": core.sync_err_mps if core else math.nan, "battery_v": st.battery_v}


async def _progress(cfg: SwarmConfig, view, period_s: float = 1.0) -> None:
    t0 = time.monotonic()
    try:
        while True:
            await _progress_line(t0, view, period_s)
    finally:  # cancelled at the end of the flight: end the rewritten line
        if sys.stderr.isatty():
            print(file=sys.stderr, flush=True)


async def _progress_line(t0: float, view, period_s: float) -> None:
    await asyncio.sleep(period_s)
    parts = []
    for name, v in view().items():
        def f(x, fmt):
            return format(x, fmt) if isinstance(x, float) and math.isfinite(x) else "-"
        parts.append(f"{name}:{v['mode']} alt {f(v['alt_m'], '.2f')} vz {f(v['vz_mps'], '+.2f')}"
                     + (f" e {f(v['sync_err_mps'], '+.2f')}" if v.get("sync_err_mps") is not None else ""))
    line = f"[{time.monotonic() - t0:6.1f} s] " + " | ".join(parts)
    if sys.stderr.isatty():  # one line rewritten in place on a terminal, one line per second in a log
        print("\r" + line, end="   ", file=sys.stderr, flush=True)
    else:
        print(line, file=sys.stderr, flush=True)


def process_groups(drone_ids: list[str], agents_per_process: int) -> list[list[str]]:
    """The drones of each agent process of ``--distributed``: consecutive runs of the config's
    order, ``agents_per_process`` each (the last one shorter)."""
    if agents_per_process < 1:
        raise ValueError(f"agents per process must be >= 1, got {agents_per_process}")
    return [drone_ids[i:i + agents_per_process] for i in range(0, len(drone_ids), agents_per_process)]


async def _fly_distributed(cfg: SwarmConfig, url: str, run_dir: Path, progress: bool, dry_run: bool = False,
                           agents_per_process: int = 1) -> dict:
    procs: dict = {}  # log name ("f1", or "f1+f2" for a process of two) -> (its drones, the process)
    extra = ["--dry-run"] if dry_run else []  # the agents wait for the go: fly had the confirmation
    stopping = asyncio.Event()  # Ctrl-C: no late drone starts any more

    async def spawn(group: list[str]) -> asyncio.subprocess.Process:
        name = "+".join(group)
        ids = [arg for drone_id in group for arg in ("--id", drone_id)]
        # the URL goes through stdin: it may hold a password, and argv is world-readable
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "swarmctl.cli", "agent", "--graph", cfg.path, *ids, "--broker", "-",
            "--run-dir", str(run_dir), "--json", *extra, stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE,
            stderr=open(run_dir / f"{name}.agent.log", "w"))  # noqa: SIM115 - owned by the child
        proc.stdin.write(url.encode() + b"\n")
        await proc.stdin.drain()
        proc.stdin.close()
        procs[name] = (group, proc)
        return proc

    for group in process_groups([d.id for d in cfg.drones] if dry_run else cfg.starters, agents_per_process):
        await spawn(group)  # a dry run checks the late drones too, at once
    starters = dict(procs)
    loop = asyncio.get_running_loop()

    def on_sigint() -> None:
        print("\nswarmctl fly: Ctrl-C: landing every drone", file=sys.stderr)
        stopping.set()
        for _group, p in procs.values():
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGINT)

    with contextlib.suppress(NotImplementedError, RuntimeError):
        loop.add_signal_handler(signal.SIGINT, on_sigint)
    watcher = _GroundWatch(cfg, url)  # the ground station: the go, and the progress line
    await watcher.start()
    helpers = [asyncio.create_task(_progress(cfg, watcher.view))] if progress else []
    go = asyncio.create_task(_distributed_go(cfg, watcher, starters)) if not dry_run else None
    late = {} if dry_run else {d: asyncio.create_task(_join_late(cfg, watcher, go, d, after_s, spawn, stopping,
                                                                 starters))
                               for d, after_s in cfg.network.late.items()}
    try:
        outs = dict(zip(starters, await asyncio.gather(*(p.communicate() for _group, p in starters.values())),
                        strict=True))
        for drone_id, task in late.items():  # a late drone not started by now never starts: its flight is over
            if drone_id not in procs:
                task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                if (out := await task) is not None:
                    outs[drone_id] = out
    finally:
        for task in [*helpers, *([go] if go else []), *late.values()]:
            task.cancel()
        await watcher.close()
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.remove_signal_handler(signal.SIGINT)
    results = {}
    for name, (group, p) in procs.items():
        lines = {}
        for text in outs.get(name, (b"", b""))[0].decode(errors="replace").splitlines():  # one JSON line per drone
            with contextlib.suppress(ValueError, TypeError, KeyError):
                line = json.loads(text)
                lines[line["drone_id"]] = line
        for drone_id in group:
            results[drone_id] = lines.get(drone_id) or {
                "mode": "failed", "reason": f"agent process exited {p.returncode}; see "
                f"{run_dir / (name + '.agent.log')}", "landed": False, "crashed": True}
    for drone_id in cfg.network.late:  # never started: on the ground, disarmed, but not what was asked
        results.setdefault(drone_id, {"mode": "failed", "landed": False,
                                      "reason": "late drone not started: no go, or the flight ended first"})
    return {d.id: results[d.id] for d in cfg.drones}


async def _join_late(cfg: SwarmConfig, watcher: _GroundWatch, go: asyncio.Task, drone_id: str, after_s: float,
                     spawn, stopping: asyncio.Event, starters: dict) -> tuple[bytes, bytes] | None:
    """A late drone (``network.late``): ``after_s`` after the common go, start its agent and send it
    its own go (a land, should it fail, is for it alone: the others fly on); a flight that ended
    while it was getting ready gets it a land instead (nothing left to join). None when it is not
    started (no go, Ctrl-C); else its process's output."""
    from swarmctl.go import go_when_ready

    if not await go or stopping.is_set():
        return None
    await asyncio.sleep(after_s)
    if stopping.is_set():
        return None
    log.info("%s joins the flight (network.late: %g s after the go)", drone_id, after_s)
    proc = await spawn([drone_id])

    def gone() -> str | None:
        if proc.returncode is not None:
            return f"{drone_id}: agent process exited {proc.returncode}"
        if all(p.returncode is not None for _group, p in starters.values()):
            return "the flight it was to join has ended"
        return None

    result = await go_when_ready(watcher.bus, [drone_id], 3 * cfg.failsafe.connect_timeout_s + 30.0, gone=gone,
                                 target=drone_id)
    if not result.sent:
        log.warning("%s: no go: %s; land sent to it, nothing armed", drone_id, result.reason)
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGINT)
    return await proc.communicate()


async def _distributed_go(cfg: SwarmConfig, watcher: _GroundWatch, procs: dict) -> bool:
    """The ground station's go (:func:`swarmctl.go.go_when_ready`) to the agent processes of the
    common start; True when sent. A refusal (land sent, nothing armed) is logged with its reason,
    and every agent process still running is stopped (SIGINT: in standby it ends without arming).
    An agent that connected after the land would otherwise wait out its go timeout (600 s), and
    ``fly`` with it."""
    from swarmctl.go import go_when_ready

    def gone() -> str | None:
        ended = [f"{name}: agent process exited {p.returncode}" for name, (_group, p) in procs.items()
                 if p.returncode is not None]
        return "; ".join(ended) or None

    if not await watcher.bus.wait_connected(cfg.failsafe.connect_timeout_s):
        log.warning("no go: the ground station cannot reach the broker %s", watcher.bus.address)
    else:
        result = await go_when_ready(watcher.bus, cfg.starters, 3 * cfg.failsafe.connect_timeout_s + 30.0, gone=gone)
        if result.sent:
            return True
        log.warning("no go: %s; land sent, nothing armed", result.reason)
    for _group, p in procs.values():
        if p.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGINT)
    return False


class _GroundWatch:
    """The ground station of the distributed mode: the go, and the progress view from the bus."""

    def __init__(self, cfg: SwarmConfig, url: str) -> None:
        from swarmctl.security.join import member_bus
        from swarmctl.security.store import GROUND

        self.cfg = cfg
        self.bus = member_bus(cfg, url, "fly-ground", [d.id for d in cfg.drones], member=GROUND, role="ground")

    async def start(self) -> None:
        await self.bus.start()

    async def close(self) -> None:
        await self.bus.close()

    def view(self) -> dict:
        out = {}
        for d in self.cfg.drones:
            m = self.bus.latest(d.id)
            msg = m[0] if m else None
            out[d.id] = {"mode": msg.mode if msg else "-", "alt_m": -msg.z_m if msg else math.nan,
                         "vz_mps": msg.x[0] if msg else math.nan, "sync_err_mps": msg.sync_err if msg else None}
        return out
