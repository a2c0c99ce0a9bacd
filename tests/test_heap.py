"""swarmctl.heap: the collector's full passes kept out of a flight."""

from __future__ import annotations

import gc
import weakref

from swarmctl.heap import freeze_before_flight


class _Node:
    pass


def test_garbage_is_collected_first_and_the_survivors_frozen():
    cycle = _Node()
    cycle.self = cycle  # garbage only the cyclic collector frees
    dead = weakref.ref(cycle)
    del cycle
    alive = [_Node()]
    try:
        frozen = freeze_before_flight()
        assert dead() is None  # collected, not frozen with the rest
        # frozen objects can still be freed (e.g. by another thread of the process: 2 of 237,625 in a suite
        # run at 611a29b), never added: the count after the call is an upper bound
        assert 0 < gc.get_freeze_count() <= frozen
        assert not any(o is alive for o in gc.get_objects())  # no pass scans it any more
        after = [_Node()]
        assert any(o is after for o in gc.get_objects())  # what comes later is scanned as before
    finally:
        gc.unfreeze()
    assert any(o is alive for o in gc.get_objects())
