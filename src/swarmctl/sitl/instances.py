"""PX4 SITL instances (SIH quadrotor) started from a PX4 build folder.

Instance ``i`` is what ``px4 -i i`` makes of it (``px4-rc.mavlink``): MAV_SYS_ID ``i + 1``, its
onboard/API link listens on UDP ``14580 + i`` and sends to ``127.0.0.1:14540 + i`` (where the
agent's MAVSDK listens), its GCS link binds ``18570 + i``, its SIH display link (the ground
truth, :mod:`swarmctl.sitl.truth`) binds ``19450 + i`` and sends to ``19410 + i``.

Each instance runs in its own working folder (its parameters, its ULog flight logs under
``log/``), in a process group of its own so that stopping it also stops PX4's startup shell.
Parameters can be given at boot: PX4's ``rcS`` applies every ``PX4_PARAM_<NAME>`` environment
variable before the modules start, so the estimator boots with the configuration the flight
needs (the agent still sets, reads back and verifies every parameter at preflight, as on a real
vehicle).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

#: Environment variable naming the PX4 build folder when the config does not.
PX4_DIR_ENV = "SWARMCTL_PX4_DIR"
#: UDP port PX4 instance i listens on for the onboard/API link (+i).
API_PORT_BASE = 14580
#: UDP port PX4 instance i sends the onboard/API link to (+i).
CLIENT_PORT_BASE = 14540


class SitlError(RuntimeError):
    """PX4 SITL could not be found or started; the message says what to fix."""


@dataclass(frozen=True)
class Px4Build:
    """A PX4-Autopilot checkout with a ``px4_sitl_default`` build.

    Attributes
    ----------
    root : Path
        The checkout (holds ``build/px4_sitl_default``).
    """

    root: Path

    @property
    def build_dir(self) -> Path:
        """``build/px4_sitl_default`` of the checkout."""
        return self.root / "build" / "px4_sitl_default"

    @property
    def binary(self) -> Path:
        """The ``px4`` executable."""
        return self.build_dir / "bin" / "px4"

    @property
    def etc_dir(self) -> Path:
        """The ROMFS folder ``px4`` boots from."""
        return self.build_dir / "etc"

    @classmethod
    def locate(cls, px4_dir: str = "") -> Px4Build:
        """The build named by ``px4_dir``, else by ``$SWARMCTL_PX4_DIR``.

        Raises
        ------
        SitlError
            Neither names a folder with ``build/px4_sitl_default/bin/px4``.
        """
        raw = px4_dir or os.environ.get(PX4_DIR_ENV, "")
        if not raw:
            raise SitlError(f"no PX4 build named: set sitl.px4_dir in the config or ${PX4_DIR_ENV} to a "
                            "PX4-Autopilot checkout built with `make px4_sitl_default` (see sitl/README.md)")
        build = cls(Path(raw).expanduser().resolve())
        if not os.access(build.binary, os.X_OK):
            raise SitlError(f"{build.binary} not found or not executable: is {build.root} a PX4-Autopilot "
                            "checkout built with `make px4_sitl_default`?")
        return build


def instance_of_port(port: int) -> int | None:
    """SITL instance that sends to UDP ``port`` (14540 + i), None if ``port`` is not such a port."""
    i = port - CLIENT_PORT_BASE
    return i if 0 <= i <= 9 else None


def _udp_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


class Px4SitlInstance:
    """One PX4 SITL process with the SIH quadrotor.

    Parameters
    ----------
    build : Px4Build
        Where the ``px4`` binary is.
    instance : int
        Instance number ``i`` (0..9): MAV_SYS_ID ``i + 1``, ports as in the module docstring.
    workdir : Path
        Its working folder (created; parameters and ULogs land here).
    model : str
        ``PX4_SIM_MODEL`` (``sihsim_quadx``: the SIH quadrotor).
    params : mapping of str to float
        Parameters applied at boot (``PX4_PARAM_<NAME>``).
    speed_factor : float
        ``PX4_SIM_SPEED_FACTOR`` (1 = real time). Any other value makes PX4's rcS overwrite the
        link-loss timeouts (COM_OF_LOSS_T = factor x 1 s, COM_DL_LOSS_T, COM_RC_LOSS_T,
        COM_OBC_LOSS_T) after the boot parameters; the agent's preflight sets them back.
    """

    def __init__(self, build: Px4Build, instance: int, workdir: Path, model: str = "sihsim_quadx",
                 params: Mapping[str, float] | None = None, speed_factor: float = 1.0) -> None:
        if not 0 <= instance <= 9:
            raise SitlError(f"SITL instance {instance}: PX4 numbers its API ports 14540+i only for i in 0..9")
        self.build = build
        self.instance = instance
        self.workdir = Path(workdir)
        self.model = model
        self.params = dict(params or {})
        self.speed_factor = speed_factor
        self.proc: subprocess.Popen | None = None
        self._log = None

    @property
    def system_id(self) -> int:
        """MAV_SYS_ID PX4 gives this instance."""
        return self.instance + 1

    @property
    def log_path(self) -> Path:
        """PX4's console output."""
        return self.workdir / "px4.log"

    def start(self) -> None:
        """Start ``px4 -i <i> -d`` in the working folder.

        Raises
        ------
        SitlError
            The instance's API port is taken (another PX4 with this instance number, or the mock
            fleet), or the process could not start.
        """
        port = API_PORT_BASE + self.instance
        if not _udp_port_free(port):
            raise SitlError(f"SITL instance {self.instance}: UDP port {port} is taken: a PX4 instance {self.instance} "
                            "is already running (stop it first) or another program uses the port")
        self.workdir.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, PX4_SIM_MODEL=self.model)
        env.pop("PX4_SIM_SPEED_FACTOR", None)
        if self.speed_factor != 1.0:  # rcS then also sets COM_OF_LOSS_T = factor x 1 s (and other timeouts)
            env["PX4_SIM_SPEED_FACTOR"] = f"{self.speed_factor:g}"
        for name, value in self.params.items():
            env[f"PX4_PARAM_{name}"] = _param_text(value)
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        try:
            argv = [str(self.build.binary), "-i", str(self.instance), "-d", str(self.build.etc_dir)]
            self.proc = subprocess.Popen(argv, cwd=self.workdir, env=env, stdin=subprocess.DEVNULL, stdout=self._log,
                                         stderr=subprocess.STDOUT, start_new_session=True)
        except OSError as err:
            self._log.close()
            raise SitlError(f"SITL instance {self.instance}: cannot start {self.build.binary}: {err}") from None

    def alive(self) -> bool:
        """The process is running."""
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGTERM the instance's process group, SIGKILL it if it does not exit (idempotent)."""
        if self.proc is not None and self.proc.poll() is None:
            pgid = self.proc.pid  # start_new_session: the px4 pid is its group id
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pgid, signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(pgid, signal.SIGKILL)
                self.proc.wait()
            with contextlib.suppress(ProcessLookupError, PermissionError):  # leftovers of the group (the rcS shell)
                os.killpg(pgid, signal.SIGKILL)
        if self._log is not None:
            self._log.close()
            self._log = None

    def tail(self, lines: int = 5) -> str:
        """The last lines of PX4's console output (for error messages)."""
        try:
            text = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return " | ".join(text[-lines:])

    def ulogs(self) -> list[Path]:
        """ULog flight logs this instance wrote, oldest first."""
        return sorted(self.workdir.glob("log/**/*.ulg"), key=lambda p: p.stat().st_mtime)


def _param_text(value: float) -> str:
    """A parameter value as PX4's ``param set`` reads it (integers without a decimal point)."""
    v = float(value)
    return str(int(v)) if v.is_integer() else repr(v)
