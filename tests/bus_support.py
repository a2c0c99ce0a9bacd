"""Shared helper for the bus tests: publishing states one at a time.

A state replaces one not yet sent (``BusCounters.superseded``), so a test that
counts deliveries publishes each state once the previous one has left.
"""

from __future__ import annotations

from collections.abc import Iterable

from mock_px4_support import wait_until
from swarmctl.bus.peer_bus import PeerBus
from swarmctl.bus.schema import StateMsg


async def publish_each(bus: PeerBus, msgs: Iterable[StateMsg], deadline_s: float = 15.0) -> None:
    """Publish ``msgs`` in order, each after the transmit task has sent (or dropped) the one before."""
    for msg in msgs:
        c = bus.counters
        done = c.sent + c.dropped_outbound
        bus.publish_state(msg)
        await wait_until(lambda done=done: bus.counters.sent + bus.counters.dropped_outbound > done,
                         f"{bus.drone}'s state {msg.seq} sent", deadline_s=deadline_s, poll_s=0.002)
