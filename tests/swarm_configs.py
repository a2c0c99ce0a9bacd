"""Helpers for tests that fly: shipped configs rewritten onto free ports, the CLI as a subprocess."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from free_ports import free_ports
from swarmctl.config import SHIPPED_CONFIGS, load_swarm
from swarmctl.control.followers import adaptive_config
from swarmctl.control.pid import PIDGains
from swarmctl.flight_log import read_events
from swarmctl.sim.fastsim import ControllerParams


def free_udp_ports(n: int) -> list[int]:
    """``n`` distinct UDP ports that are free right now (this xdist worker's block: ``free_ports``)."""
    return free_ports(n)


def swarm_config(tmp_path: Path, name: str = "three_chain.yaml", edit=None, free_ports: bool = True,
                 **top) -> Path:
    """A copy of a shipped config in ``tmp_path`` on free UDP ports, with ``edit(data)`` applied.

    The gains file reference is made absolute so the copy loads from anywhere.
    """
    data = yaml.safe_load((SHIPPED_CONFIGS / name).read_text())
    gains = data.get("control", {}).get("leader", {}).get("gains")
    if isinstance(gains, str):
        data["control"]["leader"]["gains"] = str((SHIPPED_CONFIGS / gains).resolve())
    if free_ports:
        for d, port in zip(data["drones"], free_udp_ports(len(data["drones"])), strict=True):
            d["url"] = f"udpin://0.0.0.0:{port}"
    data.update(top)
    if edit is not None:
        edit(data)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def swarmctl(*args: str, cwd: Path | None = None, timeout: float = 240.0, env: dict | None = None):
    """Run the CLI as a user would (``python -m swarmctl.cli``), capturing output.

    The CLI runs in a process group of its own, ended whole (its agents, simulated vehicles and
    broker too) if it outlives ``timeout`` -- the test then fails, saying so -- or if the test is
    interrupted while it runs (its pytest-timeout, Ctrl-C)."""
    full_env = {**os.environ, **(env or {})}
    argv = [sys.executable, "-m", "swarmctl.cli", *args]
    with subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd, env=full_env,
                          start_new_session=True) as proc:
        try:
            stdout, stderr = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            end_group(proc)
            stdout, stderr = proc.communicate()
            pytest.fail(f"`swarmctl {' '.join(args)}` still running after {timeout:g} s: its process group was "
                        f"killed\nstdout:\n{stdout[-3000:]}\nstderr:\n{stderr[-3000:]}", pytrace=False)
        except BaseException:
            end_group(proc)
            raise
    return subprocess.CompletedProcess(argv, proc.returncode, stdout, stderr)


def end_group(proc: subprocess.Popen, term_wait_s: float = 5.0) -> None:
    """End ``proc``'s process group (``proc`` started with ``start_new_session=True``): SIGTERM, then
    SIGKILL what is left after ``term_wait_s``."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(term_wait_s)
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)  # its children, if any is left in the group
            return
        except subprocess.TimeoutExpired:
            continue
    proc.wait(10)


def fly_json(config: Path, runs: Path, *extra: str, timeout: float = 240.0,
             returncode: int = 0, figures: str = "none") -> tuple[dict, subprocess.CompletedProcess]:
    """``swarmctl fly --graph CONFIG --runs RUNS --json --quiet --figures FIGURES``; the parsed
    summary and the process.

    ``returncode``: the expected exit status (1 when a drone is meant not to fly its whole profile).
    ``figures``: none by default, for the flights whose figures no test looks at (the five PNGs
    cost ~2.4 s of CPU and 2.5 s of wall time per flight at load 3.7, SVG and PDF ~4 s more);
    ``png`` where a test checks them (tests/test_fly_e2e.py), ``all`` for the run-folder tests.
    """
    proc = swarmctl("fly", "--graph", str(config), "--runs", str(runs), "--json", "--quiet", "--figures", figures,
                    *extra, timeout=timeout)
    assert proc.returncode == returncode, (
        f"exit {proc.returncode}\nstdout:\n{proc.stdout[-3000:]}\nstderr:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc


def wait_for_profile(proc: subprocess.Popen, runs: Path, drone: str, timeout_s: float) -> None:
    """Wait until ``drone`` of the flight ``proc`` (writing under ``runs``) enters its profile;
    fail if the process ends first or the deadline (a hang guard, not a measurement) passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ev = list(runs.glob(f"*/{drone}.events.jsonl"))
        if ev and any(e.get("new") == "profile" for e in read_events(ev[0])):
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    pytest.fail(f"the flight never reached {drone}'s profile")


def shipped_fast_controller(**dmrac):
    """The fast simulator's controllers from the shipped three_chain.yaml (leader gains, DMRAC
    adaptive config with some keys replaced, unsaturated law, the config's thrust ceiling)."""
    cfg = load_swarm("three_chain.yaml")
    cfg = dataclasses.replace(cfg, control=dataclasses.replace(
        cfg.control, dmrac=dataclasses.replace(cfg.control.dmrac, **dmrac)))
    g = cfg.leader_gains()
    return ControllerParams(PIDGains(g.kp, g.ki, g.kd, g.tau_f_s), adaptive_config(cfg, -math.inf, math.inf),
                            thrust_max=cfg.control.thrust.thrust_max)
