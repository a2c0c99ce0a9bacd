"""The Python heap of a control process, frozen before it flies.

CPython's cyclic garbage collector stops the whole process while it runs, and a full pass
(generation 2) scans every container object alive: the imports, MAVSDK's wrappers, the MQTT
clients, the config. Measured in ``bench/bench_scale.py`` (3 agents in one process, 100 Hz): 9 full
passes of 64-111 ms over two flights, one of them inside a flight's profile (a 89-ms tick gap, 3
missed ticks), against 0.06 ms for a young-generation pass (docs/performance.md). Nearly all of
those objects live until the process ends, so scanning them finds nothing. :func:`freeze_before_flight`
collects once and moves every survivor into the collector's permanent generation (:func:`gc.freeze`),
which no later pass scans: full passes then cost what the flight itself allocated.

Called where a process is about to fly: an agent just before it arms (after the go, when it waits
for one), the mock fleet once its vehicles run, the embedded broker's process once it listens.
Harmless to call again: a second call collects and freezes only what appeared since.
"""

from __future__ import annotations

import gc

__all__ = ["freeze_before_flight"]


def freeze_before_flight() -> int:
    """Collect garbage once, then freeze every surviving object out of the collector's passes.

    Returns
    -------
    int
        Objects in the permanent generation after the call (:func:`gc.get_freeze_count`).
    """
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
