"""Shared fixtures: real MQTT brokers on free ports.

``mosquitto_broker`` FAILS (never skips) when mosquitto is missing: the integration suite is
meaningless without a real broker, and a skip would hide that. Install: apt-get install -y mosquitto.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import settings

from swarmctl.bus.broker import BrokerError, EmbeddedBroker, MosquittoBroker

# Property tests must not pass or fail by luck: the default profile ("ci") is derandomized, so
# every run of the suite draws the same examples. `HYPOTHESIS_PROFILE=explore` runs a longer
# randomized search outside CI; what it finds becomes an explicit @example (docs/testing.md).
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", max_examples=2000, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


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
