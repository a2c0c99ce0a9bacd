"""The ``swarmctl`` command line: sub-commands and their arguments, no flight logic.

Each sub-command lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; this file only wires them. Configuration errors exit with status 2 and
one line per problem (file, key path, reason), never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import sys

from swarmctl import __version__
from swarmctl.config import ConfigError
from swarmctl.security.store import SecretsError

#: sub-command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "init": ("swarmctl.init_cmd", "write a self-contained starting config (and its models) to edit"),
    "check": ("swarmctl.check_cmd", "validate a swarm config and print its communication graph"),
    "identify": ("swarmctl.identify_cmd", "identify the vertical-velocity model from an excitation flight log"),
    "tune": ("swarmctl.tune", "loop-shaping PID design for the leader from an identified model"),
    "sim": ("swarmctl.sim.sim_cmd", "run the simulated vehicles of a swarm config (mock PX4 or PX4 SITL)"),
    "fly": ("swarmctl.fly", "fly a swarm: agents, broker and (backend mock or sitl) the simulated vehicles"),
    "agent": ("swarmctl.agent_cmd", "run one drone's agent alone (as on a companion computer)"),
    "go": ("swarmctl.go", "the common start: send the go once every agent is in standby"),
    "command": ("swarmctl.command_cmd", "send a signed ground command (hold, resume, land, abort, kill) from a script"),
    "monitor": ("swarmctl.monitor", "live ground-station view of a swarm on a broker"),
    "bus": ("swarmctl.bus.dump_cmd", "read the bus: `bus dump` prints every message decoded, as JSON lines"),
    "excite": ("swarmctl.excite", "identification flight: altitude hold + PRBS on the vertical force"),
    "endurance": ("swarmctl.endurance", "battery-endurance experiment (paper Experiment 4)"),
    "mocap-emulate": ("swarmctl.mocap.emulate_cmd", "stream NatNet frames like OptiTrack Motive"),
    "experiment": ("swarmctl.experiment_cmd", "the paper's five experiments, their figures and Table I (fast or mock)"),
    "report": ("swarmctl.report_cmd", "rebuild a run folder's summary and figures; write its self-contained HTML"),
    "secure": ("swarmctl.security.secure_cmd", "make the swarm's keys, certificates, passwords, ACL; run its broker"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser with every available sub-command.

    ``only``: import and fully build that sub-command alone (the others are listed with their help
    but not imported); ``""``: none of them (``swarmctl --help``, ``--version``, a mistyped
    command). Every ``swarmctl`` process — a flight, its mock fleet, each agent of
    ``--distributed``, every CLI call of the test suite — otherwise imported all the commands'
    modules first: ~1 s of CPU at start, most of it SciPy for ``identify`` (``swarmctl --help``
    took 3-5 s).
    """
    parser = argparse.ArgumentParser(
        prog="swarmctl", description="Fly a network of PX4 drones whose vertical velocities synchronize: the leader "
        "on a loop-shaped PID, every follower on a distributed MRAC fed by its in-neighbour over MQTT.")
    parser.add_argument("--version", action="version", version=f"swarmctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if only is None or name == only:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    return parser


def configure_logging(verbose: bool) -> None:
    """Log to stderr: warnings, or with ``-v`` every agent transition; third-party chatter stays quiet."""
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    for noisy in ("amqtt", "transitions", "mavsdk"):
        logging.getLogger(noisy).setLevel(logging.WARNING)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``swarmctl`` console script.

    Run as a program (``argv`` None) by a command that loaded MAVSDK's native library, it does not
    return: it ends the process with the exit status once Python's own exit handlers ran (see
    :func:`_exit_past_native_teardown`).
    """
    code = _main(argv)
    if argv is None and "mavsdk.cmavsdk_loader" in sys.modules:
        _exit_past_native_teardown(code)
    return code


def _exit_past_native_teardown(code: int) -> None:
    """Exit with ``code`` after Python's atexit handlers and a flush, skipping the C runtime's.

    With ~20 vehicles connected in one process (and every ``Mavsdk`` already destroyed, the summary
    written), the process died after ``main`` had returned, in glibc's ``__run_exit_handlers``
    (``free(): invalid pointer`` / ``munmap_chunk(): invalid pointer``: SIGABRT, exit 134, or a
    SIGSEGV, 139) -- the C++ static teardown of the native MAVSDK library, where nothing of ours
    runs any more, and it turned a truthful exit status into 134. Everything the process owes the
    outside world is done by then (Python's atexit handlers: brokers, MAVSDK's live instances;
    files closed; streams flushed here), so the C-level teardown is skipped with ``os._exit``.
    """
    import atexit
    import os

    try:
        atexit._run_exitfuncs()
        logging.shutdown()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
    finally:
        os._exit(code)


#: Environment variable naming the event loop every swarmctl process runs on (children inherit it).
EVENT_LOOP_ENV = "SWARMCTL_EVENT_LOOP"


def use_event_loop() -> str | None:
    """Install the event loop ``$SWARMCTL_EVENT_LOOP`` names (``asyncio``, the default, or
    ``uvloop``); an error message when it cannot, else None."""
    import os

    name = os.environ.get(EVENT_LOOP_ENV, "asyncio") or "asyncio"
    if name == "asyncio":
        return None
    if name != "uvloop":
        return f"{EVENT_LOOP_ENV}={name!r}: expected 'asyncio' or 'uvloop'"
    try:
        import uvloop
    except ImportError:
        return f"{EVENT_LOOP_ENV}=uvloop but uvloop is not installed: pip install 'swarmctl[uvloop]'"
    import asyncio

    asyncio.set_event_loop_policy(uvloop.EventLoopPolicy())
    return None


def _main(argv: list[str] | None) -> int:
    if argv is None:  # a native crash (MAVSDK's C++ library) prints every Python thread's stack to stderr
        import faulthandler

        faulthandler.enable()
    words = sys.argv[1:] if argv is None else argv
    command = next((w for w in words if not w.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS else "")  # "": the list, nothing imported
    args = parser.parse_args(argv)
    configure_logging(getattr(args, "verbose", False))
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    if (problem := use_event_loop()) is not None:
        print(f"swarmctl {args.command}: {problem}", file=sys.stderr)
        return 2
    try:
        return int(args._run(args) or 0)
    except ConfigError as err:
        print(f"swarmctl {args.command}: configuration error:\n{err}", file=sys.stderr)
        return 2
    except SecretsError as err:
        print(f"swarmctl {args.command}: secrets: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"swarmctl {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `swarmctl check ... | head`: the reader left; say nothing more
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
