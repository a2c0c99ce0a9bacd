"""Crash-tolerant flight logs: one CSV row per control tick, one JSON line per event.

Rows are appended to an OS-level file and flushed at least every ``flush_s`` seconds, so a
crash (even SIGKILL) of the writing process loses at most the last ``flush_s`` seconds and
leaves a readable file (at worst one truncated last line, which :func:`read_log` skips).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import time
from pathlib import Path


class FlightLog:
    """CSV tick log plus JSONL event log of one drone.

    Parameters
    ----------
    path : Path
        CSV file (created with a header); the event log is ``<stem>.events.jsonl`` beside it.
    columns : list of str
        Column names, in order.
    flush_s : float
        Longest time between flushes to the OS [s].
    """

    def __init__(self, path: Path, columns: list[str], flush_s: float = 1.0) -> None:
        self.path = Path(path)
        self.columns = list(columns)
        self.flush_s = flush_s
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w", newline="", buffering=1 << 16)  # noqa: SIM115 - lives with the log
        self._w = csv.writer(self._f)
        self._w.writerow(self.columns)
        self._f.flush()
        self.events_path = self.path.with_suffix(".events.jsonl")
        self._ev = open(self.events_path, "a", buffering=1)  # noqa: SIM115 - line-buffered event log
        self._last_flush = time.monotonic()
        self.rows = 0

    def row(self, values: list) -> None:
        """Append one tick (values in column order); floats keep 6 significant digits, times 0.1 ms."""
        self._w.writerow([_fmt(v) if isinstance(v, float) else v for v in values])
        self.rows += 1
        now = time.monotonic()
        if now - self._last_flush >= self.flush_s:
            self._f.flush()
            self._last_flush = now

    def event(self, kind: str, **fields) -> None:
        """Append one event line (flushed at once): time, kind and the fields."""
        rec = {"t_s": round(time.time(), 4), "event": kind, **fields}
        self._ev.write(json.dumps(rec, default=str) + "\n")

    def close(self) -> None:
        """Flush and fsync both files."""
        for f in (self._f, self._ev):
            if not f.closed:
                f.flush()
                os.fsync(f.fileno())
                f.close()


def _fmt(v: float) -> str:
    return f"{v:.4f}" if abs(v) >= 1e5 else f"{v:.6g}"


def read_log(path: Path) -> dict[str, list]:
    """Read a tick log into columns; numeric columns become floats, a truncated last line is skipped."""
    text = Path(path).read_text()
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        return {}
    header, body = rows[0], rows[1:]
    if body and (len(body[-1]) != len(header) or not text.endswith("\n")):
        body = body[:-1]
    cols: dict[str, list] = {h: [] for h in header}
    for r in body:
        if len(r) != len(header):
            continue
        for h, v in zip(header, r, strict=True):
            cols[h].append(v)
    for h, vals in cols.items():
        with contextlib.suppress(ValueError):
            cols[h] = [float(v) if v != "" else math.nan for v in vals]
    return cols


def read_events(path: Path) -> list[dict]:
    """Events of a ``.events.jsonl`` file (a truncated last line is skipped)."""
    out = []
    for line in Path(path).read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out
