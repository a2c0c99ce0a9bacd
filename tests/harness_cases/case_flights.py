"""Flight tests made to fail or hang, for tests/test_harness.py: never part of the suite itself
(not a ``test_*.py`` file). The harness runs one of them and then ``test_the_suite_goes_on`` in a
pytest of their own (``-o python_files=case_*.py``), with ``HARNESS_RECORD`` naming a file where the
case writes what it started (pids, ports): the next test checks those are gone.

Each case flies as tests/test_agent.py does: two in-process agents (real MAVSDK) on two mock PX4s,
a real mosquitto; the last one also runs ``swarmctl sim`` as a child process.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agent_support import start_agents
from run_guard import RUN_ENV, _alive
from test_agent import leader_and_follower, wait_for


def record(**what) -> None:
    path = Path(os.environ["HARNESS_RECORD"])
    old = json.loads(path.read_text()) if path.exists() else {}
    for key, values in what.items():
        old.setdefault(key, []).extend(values)
    old["run"] = [os.environ[RUN_ENV]]
    path.write_text(json.dumps(old))


@contextlib.asynccontextmanager
async def flying(tmp_path, broker):
    """The leader and its follower in their profile (60 s long), recorded; the agents end on exit."""
    def edit(data):
        data["profile"]["duration_s"] = 60.0

    async with contextlib.AsyncExitStack() as stack:
        cfg, _vehicles, leader, f1, _run_dir = await stack.enter_async_context(
            leader_and_follower(tmp_path, broker.url, edit))
        record(pids=[broker.pid], udp=[d.udp_port for d in cfg.drones], tcp=[broker.port], dirs=[str(broker.workdir)])
        start_agents(stack, leader, f1)
        await wait_for(lambda: f1.mode == "profile", 60, "f1 in profile", (leader, f1))
        yield cfg, leader, f1


@pytest.mark.timeout(90)
async def test_a_flight_that_fails(tmp_path, mosquitto_broker):
    async with flying(tmp_path, mosquitto_broker) as (_cfg, leader, _f1):
        await wait_for(lambda: leader.mode == "released", 3, "the leader released (nobody takes it over)")


async def busy() -> None:
    """Keeps the event loop inside a task's step most of the time (a slow computation; the agents'
    ticks are 20 ms apart: they fly on, a tick late at most)."""
    while True:
        time.sleep(0.02)
        await asyncio.sleep(0)


@pytest.mark.timeout(20)
async def test_a_flight_that_hangs(tmp_path, mosquitto_broker):
    """A wait that never ends (a lost message, a missing timeout) while the loop is busy: SIGALRM
    arrives inside another task's step, where pytest-timeout's exception would end that task, not
    the test."""
    async with flying(tmp_path, mosquitto_broker):
        hog = asyncio.create_task(busy(), name="busy")
        try:
            await asyncio.Event().wait()
        finally:
            hog.cancel()


@pytest.mark.timeout(90)
async def test_a_failed_flight_that_leaves_its_agents_flying(tmp_path, mosquitto_broker):
    """The test of issue 37 as it was written: the agents' tasks created by hand, nobody ends them."""
    def edit(data):
        data["profile"]["duration_s"] = 60.0

    stack = contextlib.AsyncExitStack()
    cfg, _vehicles, leader, f1, _run_dir = await stack.enter_async_context(
        leader_and_follower(tmp_path, mosquitto_broker.url, edit))
    record(pids=[mosquitto_broker.pid], udp=[d.udp_port for d in cfg.drones], tcp=[mosquitto_broker.port])
    try:
        _tasks = [asyncio.create_task(a.run()) for a in (leader, f1)]
        await wait_for(lambda: f1.mode == "profile", 60, "f1 in profile", (leader, f1))
        await wait_for(lambda: leader.mode == "released", 3, "the leader released (nobody takes it over)")
    finally:
        await stack.aclose()  # the vehicles stop under the flying agents


@pytest.mark.timeout(15)
async def test_a_hang_the_timeout_cannot_end(tmp_path, mosquitto_broker):
    """Blocked where no signal gets through (as in native code): only the watchdog ends it."""
    async with flying(tmp_path, mosquitto_broker) as (cfg, _leader, _f1):
        sim = subprocess.Popen([sys.executable, "-m", "swarmctl.cli", "sim", "--graph", str(cfg.path)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        record(pids=[sim.pid])
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM})
        time.sleep(3600)


@pytest.fixture
def a_cleanup_that_hangs():
    yield
    time.sleep(3600)


@pytest.mark.timeout(10)
def test_a_failed_test_whose_teardown_hangs(a_cleanup_that_hangs, mosquitto_broker):
    """pytest-timeout alone stops timing a test when it fails (pytest-dev/pytest-timeout#196)."""
    record(pids=[mosquitto_broker.pid], tcp=[mosquitto_broker.port])
    raise AssertionError("made to fail")


def _free(port: int, kind: int) -> bool:
    """Nothing bound to ``port`` (TCP: a connection of a broker gone, in TIME_WAIT, is not bound)."""
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1" if kind == socket.SOCK_STREAM else "0.0.0.0", port))
        except OSError:
            return False
    return True


def test_the_suite_goes_on():
    """Runs after a case: nothing the case started is alive, none of its ports is bound."""
    seen = json.loads(Path(os.environ["HARNESS_RECORD"]).read_text())
    alive = [p for p in seen.get("pids", []) if _alive(p)]
    bound = [p for p in seen.get("udp", []) if not _free(p, socket.SOCK_DGRAM)]
    bound += [p for p in seen.get("tcp", []) if not _free(p, socket.SOCK_STREAM)]
    assert not alive and not bound, f"left by the case: processes {alive}, ports {bound}"
    for d in seen.get("dirs", []):  # the folder of a broker the watchdog killed (its stop() removes it)
        shutil.rmtree(d, ignore_errors=True)
    Path(os.environ["HARNESS_RECORD"]).with_suffix(".next").write_text("ran")
