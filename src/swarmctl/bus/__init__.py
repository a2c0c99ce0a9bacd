"""swarmctl.bus — the MQTT peer bus: wire schema, the PeerBus adapter and the brokers we start.

See docs/bus.md. aiomqtt is imported only by :mod:`swarmctl.bus.peer_bus` and :mod:`swarmctl.bus.tap`
(the read-only listener of ``bus dump`` and the monitor's swarm picker); amqtt only inside
:meth:`swarmctl.bus.broker.EmbeddedBroker.start` (in the child of ``AmqttProcess`` for a flight).
"""

from swarmctl.bus.broker import AmqttProcess, BrokerError, EmbeddedBroker, MosquittoBroker, free_tcp_port
from swarmctl.bus.peer_bus import BrokerAddress, BusCounters, PeerBus, parse_broker_url
from swarmctl.bus.schema import (
    SCHEMA_VERSION,
    CommandAction,
    CommandMsg,
    DecodeError,
    StateMsg,
    StatusMsg,
    cmd_topic,
    state_topic,
    status_topic,
)

__all__ = [
    "SCHEMA_VERSION",
    "AmqttProcess",
    "BrokerAddress",
    "BrokerError",
    "BusCounters",
    "CommandAction",
    "CommandMsg",
    "DecodeError",
    "EmbeddedBroker",
    "MosquittoBroker",
    "PeerBus",
    "StateMsg",
    "StatusMsg",
    "cmd_topic",
    "free_tcp_port",
    "parse_broker_url",
    "state_topic",
    "status_topic",
]
