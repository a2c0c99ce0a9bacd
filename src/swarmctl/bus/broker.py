"""MQTT brokers the swarm can start itself: amqtt (in a child process or in the caller's loop), or mosquitto.

Both bind 127.0.0.1 by default and expose :attr:`url` (``mqtt://127.0.0.1:PORT``) for
:class:`swarmctl.bus.peer_bus.PeerBus`. A :class:`MosquittoBroker` given the swarm's broker files
(:class:`swarmctl.security.store.BrokerFiles`) is the *secure bus*: TLS only (client certificates
signed by the swarm CA required), no anonymous clients, the password file and the ACL; its
:attr:`~MosquittoBroker.url` is then ``mqtts://``.

* :class:`AmqttProcess` — amqtt in a child process (:func:`serve_amqtt`),
  off the agents' event loop and GIL; starts in ~1 s. The default of ``swarmctl fly`` when the
  user gives no broker URL. Async only: ``async with``.
* :class:`EmbeddedBroker` — amqtt inside the current event loop (MQTT 3.1.1 only; starts in
  ~20 ms): the child's broker, and the tests' that reach into amqtt. Sharing a loop with agents,
  its routing falls behind them when the machine is short of CPU (docs/bus.md, "The embedded
  broker falls behind"). Async only: ``async with``.
* :class:`MosquittoBroker` — ``/usr/sbin/mosquitto -c <generated config>`` in a private temporary
  directory. Sync (``with``) and async (``async with``) use; :meth:`MosquittoBroker.restart` keeps
  the port, for reconnect tests and for ``swarmctl fly --distributed``.

Running as root, mosquitto 2.x drops privileges to user ``mosquitto`` after reading its config,
so it cannot open a log file inside a root-owned 0700 temp dir ("Unable to open log file"). We
therefore log to stderr, which is an fd the parent opened (the broker inherits it, so no
permission check applies), and, when root and the user exists, chown the temp dir and its files
to ``mosquitto`` so later additions (password/ACL/key files) are readable after the drop.
"""

from __future__ import annotations

import asyncio
import atexit
import contextlib
import ctypes
import logging
import os
import pwd
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import weakref
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from swarmctl.security.store import BrokerFiles

__all__ = ["AmqttProcess", "BrokerError", "EmbeddedBroker", "MosquittoBroker", "free_tcp_port"]

_log = logging.getLogger(__name__)

MOSQUITTO_INSTALL_HINT = "install it with: apt-get install -y mosquitto"
#: Environment variable naming the mosquitto executable (default: ``mosquitto`` on PATH, else
#: ``/usr/sbin/mosquitto``).
MOSQUITTO_ENV = "SWARMCTL_MOSQUITTO"


class BrokerError(RuntimeError):
    """A broker could not be started (binary missing, port busy, crashed on start)."""


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """Return a TCP port on ``host`` that was free a moment ago (bind to port 0, then close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


_RUNNING: weakref.WeakSet[MosquittoBroker] = weakref.WeakSet()


@atexit.register
def _terminate_leftovers() -> None:
    """Interpreter exit without stop(): do not leave brokers behind."""
    for broker in list(_RUNNING):
        with contextlib.suppress(Exception):
            broker.stop()


def _die_with_parent() -> None:
    """In the child before exec: ask Linux to SIGTERM it when the spawning thread dies.

    Linux clears this setting when the process changes its uid, which mosquitto does when started
    as root (it drops to user ``mosquitto``): as root, a SIGKILLed parent still orphans the broker.
    """
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # 1 = PR_SET_PDEATHSIG


def _port_accepts(host: str, port: int, timeout_s: float = 0.2) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


# ---------------------------------------------------------------------------------------- amqtt


class EmbeddedBroker:
    """amqtt broker running in the caller's event loop.

    Parameters
    ----------
    port : int or None
        TCP port on 127.0.0.1; ``None`` picks a free one.

    Attributes
    ----------
    host : str
        Always ``"127.0.0.1"``.
    port : int
        The bound port.
    """

    def __init__(self, port: int | None = None) -> None:
        self.host = "127.0.0.1"
        self.port = port if port is not None else free_tcp_port(self.host)
        self._broker = None

    @property
    def url(self) -> str:
        """Broker URL for PeerBus, ``mqtt://127.0.0.1:PORT``."""
        return f"mqtt://{self.host}:{self.port}"

    @property
    def running(self) -> bool:
        """True between a successful :meth:`start` and :meth:`stop`."""
        return self._broker is not None

    async def start(self) -> EmbeddedBroker:
        """Start listening (~20 ms). Raises :class:`BrokerError` if the port is taken."""
        from amqtt.broker import Broker  # local import: amqtt is heavy and only needed here

        if self._broker is not None:
            return self
        config = {
            "listeners": {"default": {"type": "tcp", "bind": f"{self.host}:{self.port}"}},
            # Only anonymous auth: the default plugin set adds $SYS publishing and packet logging.
            "plugins": {
                "amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True},
            },
        }
        broker = Broker(config)
        try:
            await broker.start()
        except Exception as exc:
            raise BrokerError(f"amqtt could not start on {self.url}: {exc}") from exc
        self._broker = broker
        return self

    async def stop(self) -> None:
        """Shut the broker down; connected clients see their connection drop. Idempotent."""
        broker, self._broker = self._broker, None
        if broker is not None:
            with contextlib.suppress(Exception):
                await broker.shutdown()

    async def __aenter__(self) -> EmbeddedBroker:
        return await self.start()

    async def __aexit__(self, *exc_info: object) -> None:
        await self.stop()


class _ChildProcess:
    """What the brokers that run as a child process have in common: ``_proc``, ``running``, ``pid``."""

    _proc: subprocess.Popen | None = None

    @property
    def running(self) -> bool:
        """True while the child process is alive."""
        return self._proc is not None and self._proc.poll() is None

    @property
    def pid(self) -> int | None:
        """Process id of the child, or None."""
        return self._proc.pid if self._proc is not None else None


_SERVE_AMQTT = "import sys; from swarmctl.bus.broker import serve_amqtt; sys.exit(serve_amqtt(int(sys.argv[1])))"


class AmqttProcess(_ChildProcess):
    """The embedded amqtt broker in a child process of its own.

    In the caller's event loop (:class:`EmbeddedBroker`) amqtt routes one message per task, a few
    loop turns each, between the agents' ticks: on a machine short of CPU the loop stays on time
    while the states queue in the broker, and followers flew on states seconds old
    (bench/bench_broker_backlog.py). In its own process it has its own loop and its own share of
    the CPU. The child serves until it is told to stop, its stdin closes (this process died) or,
    on Linux, this process dies; it is in a session of its own, so a Ctrl-C aimed at ``swarmctl``
    does not end it before the agents have said goodbye.

    Parameters
    ----------
    port : int or None
        TCP port on 127.0.0.1; ``None`` picks a free one.
    log_path : Path or None
        The child's stderr (amqtt's warnings); ``None``: a temporary file, deleted on stop.
    start_timeout_s : float
        How long :meth:`start` waits for the child to listen [s].

    Attributes
    ----------
    host : str
        Always ``"127.0.0.1"``.
    port : int
        The listener port.
    """

    def __init__(self, port: int | None = None, log_path: Path | None = None,
                 start_timeout_s: float = 20.0) -> None:
        self.host = "127.0.0.1"
        self.port = port if port is not None else free_tcp_port(self.host)
        self.log_path = log_path
        self.start_timeout_s = start_timeout_s
        self._proc: subprocess.Popen[str] | None = None
        self._log = None

    @property
    def url(self) -> str:
        """Broker URL for PeerBus, ``mqtt://127.0.0.1:PORT``."""
        return f"mqtt://{self.host}:{self.port}"

    async def start(self) -> AmqttProcess:
        """Start the child and wait until it listens.

        Raises
        ------
        BrokerError
            The child exited first (e.g. the port is taken; its stderr is included) or did not
            listen within ``start_timeout_s``.
        """
        if self.running:
            return self
        if self.log_path is not None:
            self._log = open(self.log_path, "w+")  # noqa: SIM115 - closed in stop()
        else:
            self._log = tempfile.TemporaryFile("w+")  # noqa: SIM115
        # spawned from the calling thread: the parent-death signal is tied to the spawning thread
        self._proc = subprocess.Popen(
            [sys.executable, "-c", _SERVE_AMQTT, str(self.port)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._log, text=True,
            start_new_session=True, preexec_fn=_die_with_parent)
        line = await asyncio.to_thread(self._first_line)
        if not line.startswith("listening"):
            self._log.seek(0)
            err = self._log.read()[-2000:]
            await self.stop()
            raise BrokerError(f"amqtt could not start on {self.url} ({line or 'exited'}):\n{err}")
        return self

    def _first_line(self) -> str:
        assert self._proc is not None and self._proc.stdout is not None
        ready = select.select([self._proc.stdout], [], [], self.start_timeout_s)[0]
        return self._proc.stdout.readline().strip() if ready else f"no answer within {self.start_timeout_s:g} s"

    async def stop(self) -> None:
        """Tell the child to stop (its stdin closes) and wait for it; SIGKILL after 5 s.
        Idempotent."""
        proc, self._proc = self._proc, None
        if proc is not None:
            await asyncio.to_thread(self._end, proc)
        if self._log is not None:
            self._log.close()
            self._log = None

    @staticmethod
    def _end(proc: subprocess.Popen[str]) -> None:
        with contextlib.suppress(OSError):
            proc.stdin.close()
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        proc.stdout.close()

    async def __aenter__(self) -> AmqttProcess:
        return await self.start()

    async def __aexit__(self, *exc_info: object) -> None:
        await self.stop()


def serve_amqtt(port: int) -> int:
    """The child of :class:`AmqttProcess`: an :class:`EmbeddedBroker` on ``port`` until stdin
    closes or SIGTERM; prints ``listening on URL`` once it accepts connections. Exit 2 when
    amqtt cannot start (the reason on stderr)."""
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(levelname)s %(message)s")

    async def main() -> int:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        loop.add_reader(sys.stdin.fileno(), stop.set)  # EOF: the parent closed it, or died
        try:
            broker = await EmbeddedBroker(port).start()
        except BrokerError as err:
            print(err, file=sys.stderr, flush=True)
            return 2
        try:
            from swarmctl.heap import freeze_before_flight

            freeze_before_flight()  # amqtt's imports out of the full GC passes, as in the agents
            print(f"listening on {broker.url}", flush=True)
            await stop.wait()
        finally:
            await broker.stop()
        return 0

    return asyncio.run(main())


# ------------------------------------------------------------------------------------ mosquitto


class MosquittoBroker(_ChildProcess):
    """A mosquitto subprocess with a generated config on 127.0.0.1.

    Parameters
    ----------
    port : int or None
        TCP port; ``None`` picks a free one. The same port is reused by :meth:`restart`.
    binary : str or None
        Path of the mosquitto executable; default: ``$SWARMCTL_MOSQUITTO``, else ``mosquitto`` on
        PATH, else ``/usr/sbin/mosquitto``.
    extra_config : str
        Lines appended verbatim to the generated config (e.g. ``password_file ...``).
    start_timeout_s : float
        How long :meth:`start` waits for the port to accept connections [s].
    tcp_nodelay : bool
        Write ``set_tcp_nodelay true`` (default): no Nagle delay towards subscribers.
    host : str
        Listener address (default ``127.0.0.1``; a lab broker listens on the ground station's
        address).
    secure : BrokerFiles or None
        The secure bus: TLS with required client certificates, ``allow_anonymous false``, the
        password file and ACL. The files are copied into :attr:`workdir` (readable by the
        ``mosquitto`` user after the privilege drop).

    Attributes
    ----------
    host : str
        Listener address.
    port : int
        The listener port.
    workdir : pathlib.Path or None
        Temporary directory holding ``mosquitto.conf`` and ``mosquitto.log`` while running.
    """

    def __init__(
        self,
        port: int | None = None,
        *,
        binary: str | None = None,
        extra_config: str = "",
        start_timeout_s: float = 10.0,
        tcp_nodelay: bool = True,
        host: str = "127.0.0.1",
        secure: BrokerFiles | None = None,
    ) -> None:
        self.host = host
        self.secure = secure
        self.port = port if port is not None else free_tcp_port(self.host)
        self.binary = binary or os.environ.get(MOSQUITTO_ENV) or shutil.which("mosquitto") or "/usr/sbin/mosquitto"
        self.extra_config = extra_config
        self.start_timeout_s = start_timeout_s
        self.tcp_nodelay = tcp_nodelay
        self.workdir: Path | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._log_file = None
        self._log_tail = ""

    @property
    def url(self) -> str:
        """Broker URL for PeerBus, ``mqtt://HOST:PORT`` (``mqtts://`` when secure)."""
        return f"{'mqtts' if self.secure is not None else 'mqtt'}://{self.host}:{self.port}"

    @property
    def log_path(self) -> Path | None:
        """The broker's log file (stderr of the subprocess)."""
        return self.workdir / "mosquitto.log" if self.workdir is not None else None

    def log_text(self) -> str:
        """Everything mosquitto has logged so far (kept after :meth:`stop` too)."""
        path = self.log_path
        if path is not None and path.exists():
            return path.read_text(errors="replace")
        return self._log_tail

    def _write_config(self) -> Path:
        assert self.workdir is not None
        conf = self.workdir / "mosquitto.conf"
        conf.write_text(
            "# generated by swarmctl.bus.broker.MosquittoBroker\n"
            f"listener {self.port} {self.host}\n"
            f"{self._security_config()}"
            "persistence false\n"
            f"set_tcp_nodelay {'true' if self.tcp_nodelay else 'false'}\n"  # see docs/bus.md
            "log_dest stderr\n"
            "log_type error\nlog_type warning\nlog_type notice\nlog_type information\n"
            "connection_messages true\n"
            "log_timestamp true\n"
            f"{self.extra_config}\n"
        )
        if os.geteuid() == 0:
            try:
                pw = pwd.getpwnam("mosquitto")
            except KeyError:
                pw = None
            if pw is not None:
                os.chown(self.workdir, pw.pw_uid, pw.pw_gid)
                for path in self.workdir.iterdir():
                    os.chown(path, pw.pw_uid, pw.pw_gid)
        return conf

    def _security_config(self) -> str:
        """Config lines after the listener: anonymous access, or TLS + passwords + ACL."""
        if self.secure is None:
            return "allow_anonymous true\n"
        wd = self.workdir
        assert wd is not None
        for name, src in (("ca.crt", self.secure.ca), ("server.crt", self.secure.cert),
                          ("server.key", self.secure.key), ("passwd", self.secure.passwd), ("acl", self.secure.acl)):
            shutil.copyfile(src, wd / name)
            os.chmod(wd / name, 0o600)
        return (f"cafile {wd / 'ca.crt'}\ncertfile {wd / 'server.crt'}\nkeyfile {wd / 'server.key'}\n"
                "require_certificate true\nuse_identity_as_username false\ntls_version tlsv1.2\n"
                "per_listener_settings false\nallow_anonymous false\n"
                f"password_file {wd / 'passwd'}\nacl_file {wd / 'acl'}\n")

    def start(self) -> MosquittoBroker:
        """Launch mosquitto and block until it reports running and its port accepts connections.

        Raises
        ------
        BrokerError
            If the binary is missing (message includes ``apt-get install -y mosquitto``), the
            process exits early (e.g. port in use; its log is included) or the port does not open
            within ``start_timeout_s``.
        """
        if self.running:
            return self
        self._wait_ready(self._spawn())
        return self

    def _spawn(self) -> int:
        """Start the subprocess; return the log offset where this run's output begins."""
        if not (os.path.isfile(self.binary) and os.access(self.binary, os.X_OK)):
            named = f" (${MOSQUITTO_ENV})" if os.environ.get(MOSQUITTO_ENV) == self.binary else ""
            raise BrokerError(f"mosquitto binary not found at {self.binary!r}{named}; {MOSQUITTO_INSTALL_HINT}")
        if self.workdir is None:
            self.workdir = Path(tempfile.mkdtemp(prefix="swarmctl-mosquitto-"))
        conf = self._write_config()
        self._log_file = open(self.workdir / "mosquitto.log", "ab")  # noqa: SIM115
        log_start = self._log_file.tell()  # after a restart, only this run's lines count
        self._proc = subprocess.Popen(
            [self.binary, "-c", str(conf)],
            stdin=subprocess.DEVNULL,
            stdout=self._log_file,
            stderr=self._log_file,
            # own session: a Ctrl-C aimed at swarmctl does not kill the broker before the agents
            # have said goodbye; the death signal still ends it if this process dies first
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )
        _RUNNING.add(self)
        return log_start

    def _wait_ready(self, log_start: int) -> None:
        assert self._proc is not None
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                log = self.log_text()
                self._reap()
                raise BrokerError(f"mosquitto exited with code {self._proc.returncode} on port "
                                  f"{self.port}:\n{log[-2000:]}")
            # The port alone is not proof: another process may hold it. mosquitto logs
            # "... running" only after all its listeners are bound.
            if self._logged_since(log_start, b" running") and _port_accepts(self.host, self.port):
                _log.debug("mosquitto pid %s listening on %s", self._proc.pid, self.url)
                return
            time.sleep(0.02)
        log = self.log_text()
        self.stop()
        raise BrokerError(f"mosquitto did not open port {self.port} within "
                          f"{self.start_timeout_s} s:\n{log[-2000:]}")

    def _logged_since(self, offset_b: int, needle: bytes) -> bool:
        path = self.log_path
        if path is None:
            return False
        with open(path, "rb") as log:
            log.seek(offset_b)
            return needle in log.read()

    def _reap(self) -> None:
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None

    def kill(self) -> None:
        """SIGKILL the broker (a crash, for failure tests); the workdir is kept for restart."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait(timeout=10)
        self._reap()

    def terminate(self, timeout_s: float = 5.0) -> None:
        """SIGTERM the broker and wait; SIGKILL if it does not exit within ``timeout_s``."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout=10)
        self._reap()

    def restart(self) -> MosquittoBroker:
        """Terminate and start again on the same port (retained messages are lost)."""
        self.terminate()
        return self.start()

    def stop(self) -> None:
        """Terminate the broker and delete its temp dir (the log is kept in memory). Idempotent."""
        self.terminate()
        if self.workdir is not None:
            self._log_tail = self.log_text()
            shutil.rmtree(self.workdir, ignore_errors=True)
            self.workdir = None

    def __enter__(self) -> MosquittoBroker:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    async def astart(self) -> MosquittoBroker:
        """:meth:`start` without blocking the event loop (the wait runs in a worker thread)."""
        if self.running:
            return self
        # spawn in the calling thread: the parent-death signal is tied to the spawning thread
        log_start = self._spawn()
        await asyncio.to_thread(self._wait_ready, log_start)
        return self

    async def astop(self) -> None:
        """:meth:`stop` in a worker thread."""
        await asyncio.to_thread(self.stop)

    async def __aenter__(self) -> MosquittoBroker:
        return await self.astart()

    async def __aexit__(self, *exc_info: object) -> None:
        await self.astop()
