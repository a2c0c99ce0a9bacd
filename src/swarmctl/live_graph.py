"""The graph a flight actually flew: which in-neighbour each drone followed, when (issue 32).

A follower starts on its configured in-neighbour; every re-attachment (``attach`` event) and
succession (``lead`` event) in its ``<drone>.events.jsonl`` changes it from that moment on
(docs/architecture.md, "Time-varying networks"). Pure functions on plain data, plus
:func:`read_live_graph` for a run folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarmctl.flight_log import read_events

__all__ = ["LINK_EVENTS", "changes", "neighbour_at", "read_live_graph", "segments"]

#: The events that change a drone's in-neighbour.
LINK_EVENTS = ("attach", "lead")


def changes(events: list[dict]) -> list[dict]:
    """A drone's graph changes, in order: ``t_s`` [s, wall clock], ``event`` ('attach' / 'lead'),
    ``previous``, ``neighbour`` (None: it leads), ``reason``."""
    return [{"t_s": float(e["t_s"]), "event": e["event"], "previous": e.get("previous"),
             "neighbour": e.get("neighbour"), "reason": e.get("reason", "")}
            for e in events if e.get("event") in LINK_EVENTS and "t_s" in e]


def segments(first: str | None, drone_changes: list[dict]) -> list[tuple[float, str | None]]:
    """``[(from_t_s, neighbour), ...]``: the configured in-neighbour ``first`` from -inf, then each
    change's (None: no in-neighbour, it leads)."""
    out: list[tuple[float, str | None]] = [(-np.inf, first)]
    out += [(c["t_s"], c["neighbour"] if c["event"] == "attach" else None) for c in drone_changes]
    return out


def neighbour_at(segs: list[tuple[float, str | None]], t_s) -> np.ndarray:
    """The in-neighbour followed at each time of ``t_s`` (object array; None where it led)."""
    t = np.asarray(t_s, float)
    starts = np.array([s for s, _ in segs])
    idx = np.searchsorted(starts, t, side="right") - 1
    names = np.array([n for _, n in segs], dtype=object)
    return names[np.clip(idx, 0, len(segs) - 1)]


def read_live_graph(run_dir: Path, cfg) -> dict[str, list[dict]]:
    """Every drone's graph changes in a run folder (drones without any are left out)."""
    out = {}
    for d in cfg.drones:
        path = Path(run_dir) / f"{d.id}.events.jsonl"
        if path.exists() and (got := changes(read_events(path))):
            out[d.id] = got
    return out
