"""Shared fixtures: real MQTT brokers on free ports; the suite's parallel layout.

``mosquitto_broker`` FAILS (never skips) when mosquitto is missing: the integration suite is
meaningless without a real broker, and a skip would hide that. Install: apt-get install -y mosquitto.

Parallel runs (``scripts/test.sh`` runs pytest-xdist workers, ``--dist loadgroup``):
- every port a test picks comes from its worker's own block (``free_ports``): the brokers' TCP
  ports too, by pointing ``swarmctl.bus.broker.free_tcp_port`` at it for the test process (the
  CLI subprocesses a test starts keep the kernel's choice);
- a test that uses a module- or class-scoped fixture (one flight shared by a module's tests) is
  grouped with its module on one worker, so that the flight is flown once, not once per worker;
  a test that uses a flight shared across modules (a session fixture of :data:`SHARED_FLIGHTS`)
  is grouped with that flight's other tests;
- the tests marked ``slow`` (real-time flights, mostly waiting) are collected first, so that the
  workers start on them and the fast tests fill the gaps instead of trailing behind;
- the flights share the machine (:func:`cpu_share`): a ``slow`` test (and the shared flight) flies
  beside the other worker's flight, an ``alone`` test -- one that fills a core or more for seconds:
  a mocap flight (1.1 of the 2 cores), a process pool, a wheel build -- waits until no other flight
  runs and keeps any from starting until it is done (docs/performance.md);
- a ``slow`` test that fails in a flight whose own logs show it was starved of CPU (an agent's
  tick 5 periods late, its telemetry stuck on one sample for more than 5 ticks, the NatNet
  emulator dropping late frames: :mod:`flight_starvation`) is
  flown once more (pytest-rerunfailures); every such rerun is listed, with its evidence, at the
  end of the run. A failure without that evidence, or a second one, fails the run.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

import swarmctl.bus.broker
from flight_starvation import starvation_evidence
from free_ports import free_port
from swarm_configs import fly_json, swarm_config
from swarmctl.bus.broker import BrokerError, EmbeddedBroker, MosquittoBroker

swarmctl.bus.broker.free_tcp_port = lambda host="127.0.0.1": free_port()  # before the test modules import it

# Property tests must not pass or fail by luck: the default profile ("ci") is derandomized, so
# every run of the suite draws the same examples. `HYPOTHESIS_PROFILE=explore` runs a longer
# randomized search outside CI; what it finds becomes an explicit @example (docs/testing.md).
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", max_examples=2000, print_blob=True)
# scripts/mutation.sh: the same examples as "ci", without the timing health checks (a mutant run on a
# loaded machine is slow by nature, and a failed health check would stop the whole module's run)
settings.register_profile("mutation", derandomize=True, database=None, deadline=None,
                          suppress_health_check=list(HealthCheck))
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


#: Session fixtures that fly once for the tests of several modules (grouped on one xdist worker).
SHARED_FLIGHTS = ("shipped_chain_flight",)
#: The folder a flight test flies in (its ``tmp_path``), read when it fails.
_FLIGHT_DIR = pytest.StashKey[Path]()
#: File the workers append their starvation reruns to; the controller prints it at the end.
_RERUN_LOG = "SWARMCTL_TEST_RERUN_LOG"


pytest_plugins = ("run_guard",)  # hung tests ended, nothing left running (tests/run_guard.py, issue 37)


def pytest_configure(config):
    if not hasattr(config, "workerinput"):  # the controller, before its workers (its own, in a nested run too)
        fd, path = tempfile.mkstemp(prefix="swarmctl-reruns-", suffix=".txt")
        os.close(fd)
        os.environ[_RERUN_LOG] = path


def _rerun_if_starved(item):
    """pytest-rerunfailures' condition for ``item``: True (fly it again) when its flight folder shows
    CPU starvation; the rerun is logged with the failure and the evidence."""
    def condition(error) -> bool:
        if error is None:  # asked after every attempt, a passing one too: nothing to fly again
            return False
        evidence = starvation_evidence(item.stash.get(_FLIGHT_DIR, None))
        if evidence and (log := os.environ.get(_RERUN_LOG)):
            again = getattr(item, "execution_count", 1) > 1  # the rerun failed too: it fails the run
            with open(log, "a") as f:
                f.write(f"{item.nodeid}{' (failed again, starved again)' if again else ''}\n"
                        f"    failed: {type(error).__name__}: {str(error)[:400]!r}\n    starved: {evidence}\n")
        return evidence is not None
    return condition


def pytest_terminal_summary(terminalreporter, config):
    log = os.environ.get(_RERUN_LOG)
    if hasattr(config, "workerinput") or not log or not os.path.exists(log):
        return
    text = Path(log).read_text()
    if text:
        terminalreporter.section("flights flown again: their first flight was starved of CPU")
        terminalreporter.write(text)
    os.unlink(log)


def pytest_collection_modifyitems(config, items):
    for item in items:
        flight = item.get_closest_marker("slow") is not None or item.get_closest_marker("alone") is not None
        if flight and item.get_closest_marker("flaky") is None:  # a test's own flaky(reruns=0) opts out
            item.add_marker(pytest.mark.flaky(reruns=1, condition=_rerun_if_starved(item)))
        info = getattr(item, "_fixtureinfo", None)
        names = info.names_closure if info is not None else ()
        defs = info.name2fixturedefs.values() if info is not None else ()
        shared = [name for name in SHARED_FLIGHTS if name in names]
        if shared:
            item.add_marker(pytest.mark.xdist_group(shared[0]))
        elif any(fd and fd[-1].scope in ("module", "class", "package") for fd in defs):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # stable: slow first


@contextlib.contextmanager
def cpu_share(tmp_path_factory, alone: bool):
    """Fly beside the other workers' flights (a shared lock), or ``alone`` (an exclusive one).

    The locks are files beside the workers' base folders, so one pytest run's workers share them.
    A gate lock, held while a test waits for its share, makes a waiting ``alone`` test stop new
    flights from starting; otherwise the two workers' flights could keep it out for good.
    """
    root = tmp_path_factory.getbasetemp().parent
    with open(root / "flights-gate.lock", "a") as gate, open(root / "flights.lock", "a") as share:
        fcntl.flock(gate, fcntl.LOCK_EX)
        fcntl.flock(share, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        fcntl.flock(gate, fcntl.LOCK_UN)
        yield  # closing the files releases the share


@pytest.fixture(autouse=True)
def _flights_share_the_machine(request, tmp_path_factory):
    alone = request.node.get_closest_marker("alone") is not None
    if not alone and request.node.get_closest_marker("slow") is None:
        yield
        return
    request.node.stash[_FLIGHT_DIR] = request.getfixturevalue("tmp_path")
    with cpu_share(tmp_path_factory, alone):
        yield


@pytest.fixture(autouse=True, scope="session")
def swarmctl_home(tmp_path_factory):
    """Generated swarm secrets go to a temporary SWARMCTL_HOME (inherited by the CLI subprocesses),
    never to the user's ~/.swarmctl."""
    home = tmp_path_factory.mktemp("swarmctl-home")
    old = os.environ.get("SWARMCTL_HOME")
    os.environ["SWARMCTL_HOME"] = str(home)
    yield home
    if old is None:
        os.environ.pop("SWARMCTL_HOME", None)
    else:
        os.environ["SWARMCTL_HOME"] = old


@pytest.fixture
def mosquitto_broker():
    """A running mosquitto on a free 127.0.0.1 port; yields the MosquittoBroker (``.url``)."""
    broker = MosquittoBroker()
    try:
        broker.start()
    except BrokerError as exc:
        pytest.fail(f"mosquitto_broker fixture: {exc}\n(apt-get install -y mosquitto)", pytrace=False)
    try:
        yield broker
    finally:
        broker.stop()


@pytest.fixture
async def amqtt_broker():
    """An in-process amqtt broker on a free 127.0.0.1 port; yields the EmbeddedBroker (``.url``)."""
    broker = EmbeddedBroker()
    await broker.start()
    try:
        yield broker
    finally:
        await broker.stop()


@pytest.fixture(params=["mosquitto", "amqtt"])
def any_broker(request):
    """Parametrized over both brokers: the same test runs through mosquitto and through amqtt."""
    if request.param == "mosquitto":
        return request.getfixturevalue("mosquitto_broker")
    return request.getfixturevalue("amqtt_broker")


@pytest.fixture(scope="session")
def shipped_chain_flight(tmp_path_factory):
    """One flight of the shipped three_chain.yaml as shipped, on free ports and its embedded broker, with
    every figure format; yields ``(summary, run_dir)``. Shared by the shipped-chain check of
    tests/test_fly_e2e.py and the run-folder tests (tests/test_run_folder.py): they check independent
    things of the same flight, which then flies once instead of twice."""
    tmp = tmp_path_factory.mktemp("shipped-chain")
    with cpu_share(tmp_path_factory, alone=False):
        summary, _ = fly_json(swarm_config(tmp, "three_chain.yaml"), tmp / "runs", figures="all")
    (run_dir,) = [p for p in (tmp / "runs").iterdir() if p.is_dir()]
    return summary, run_dir
