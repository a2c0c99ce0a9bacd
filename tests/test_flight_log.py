"""swarmctl.flight_log: rows and events survive the writer's death; the reader skips a torn last line.

The crash test kills a real writing process with SIGKILL (no handler, no atexit, no flush) while it
appends rows as fast as it can, then reads what it left. The flush period is driven by a fake
monotonic clock where it matters, never by waiting.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap

import pytest

import swarmctl.flight_log as flight_log
from swarmctl.flight_log import FlightLog, read_events, read_log

COLUMNS = ["t_s", "mode", "vz_mps", "note"]

WRITER = textwrap.dedent("""
    import sys
    from swarmctl.flight_log import FlightLog
    log = FlightLog(sys.argv[1], ["i", "t_s", "mode", "vz_mps", "pad"], flush_s=0.0)
    log.event("mode", new="climb", reason="started")
    i = 0
    while True:
        log.row([i, i * 0.02, "profile", -0.3 + i * 1e-6, "x" * 200])
        if i % 50 == 0:
            print(i, flush=True)  # rows 0..i are flushed to the OS (flush_s = 0)
        i += 1
""")


def test_rows_and_events_survive_sigkill_mid_write(tmp_path):
    path = tmp_path / "leader.csv"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        reported = -1
        for line in proc.stdout:  # wait on what the writer says it wrote, not on time
            reported = int(line)
            if reported >= 2000:
                break
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert reported >= 2000
    cols = read_log(path)
    n = len(cols["i"])
    assert n >= reported + 1  # everything it had reported flushed is there
    # every row read is whole and in order: nothing torn, shifted or duplicated
    assert cols["i"] == [float(k) for k in range(n)]
    assert cols["mode"] == ["profile"] * n
    assert all(p == "x" * 200 for p in cols["pad"])
    assert cols["vz_mps"][-1] == pytest.approx(-0.3 + (n - 1) * 1e-6, abs=1e-6)
    events = read_events(path.with_suffix(".events.jsonl"))
    assert [(e["event"], e["new"]) for e in events] == [("mode", "climb")]


def test_a_torn_last_line_is_skipped_and_the_rest_read(tmp_path):
    path = tmp_path / "f1.csv"
    log = FlightLog(path, COLUMNS)
    log.row([0.0, "climb", -0.5, "a"])
    log.row([0.02, "climb", -0.25, "b"])
    log.close()
    whole = path.read_bytes()
    for cut in range(len(whole) - 1, whole.index(b"\n") + 1, -1):  # every truncation point after the header
        path.write_bytes(whole[:cut])
        cols = read_log(path)
        # a row is whole once its terminator started (the CSV writer ends rows with \r\n)
        complete_rows = whole[:cut].replace(b"\r\n", b"\n").replace(b"\r", b"\n").count(b"\n") - 1
        assert len(cols["t_s"]) == complete_rows, (cut, whole[:cut])
    path.write_bytes(whole)
    assert read_log(path) == {"t_s": [0.0, 0.02], "mode": ["climb", "climb"], "vz_mps": [-0.5, -0.25],
                              "note": ["a", "b"]}


def test_the_header_is_on_disk_before_any_row(tmp_path):
    path = tmp_path / "f2.csv"
    log = FlightLog(path, COLUMNS, flush_s=3600.0)
    assert path.read_bytes() == b"t_s,mode,vz_mps,note\r\n"
    assert read_log(path) == {c: [] for c in COLUMNS}
    log.close()


def test_rows_reach_the_file_once_flush_s_has_passed(tmp_path, monkeypatch):
    now = [100.0]
    monkeypatch.setattr(flight_log.time, "monotonic", lambda: now[0])
    path = tmp_path / "f3.csv"
    log = FlightLog(path, COLUMNS, flush_s=0.5)
    log.row([0.0, "ready", 0.0, ""])
    now[0] = 100.25
    log.row([0.25, "ready", 0.0, ""])
    assert read_log(path)["t_s"] == []  # buffered: 0.25 s < flush_s
    now[0] = 100.5  # exactly flush_s after the last flush
    log.row([0.5, "ready", 0.0, ""])
    assert read_log(path)["t_s"] == [0.0, 0.25, 0.5]
    now[0] = 100.75
    log.row([0.75, "ready", 0.0, ""])
    assert len(read_log(path)["t_s"]) == 3  # the flush clock restarted at 100.5
    log.close()
    assert len(read_log(path)["t_s"]) == 4 and log.rows == 4


def test_events_are_on_disk_at_once(tmp_path):
    log = FlightLog(tmp_path / "f4.csv", COLUMNS, flush_s=3600.0)
    log.event("mode", new="land", reason="battery 9% below failsafe.battery_land_remaining (10%)")
    events = read_events(tmp_path / "f4.events.jsonl")
    assert len(events) == 1 and events[0]["new"] == "land" and events[0]["event"] == "mode"
    with open(tmp_path / "f4.events.jsonl", "a") as f:
        f.write('{"t_s": 1.0, "event": "mo')  # torn by a crash
    assert len(read_events(tmp_path / "f4.events.jsonl")) == 1
    log.close()


def test_numbers_keep_their_precision_and_blanks_read_as_nan(tmp_path):
    path = tmp_path / "f5.csv"
    log = FlightLog(path, ["t_s", "x", "y"])
    log.row([123456.78912, 0.000123456789, ""])
    log.row([1.0, -2.5, 3])
    log.close()
    assert path.read_text().splitlines()[1] == "123456.7891,0.000123457,"
    cols = read_log(path)
    assert cols["t_s"] == [123456.7891, 1.0] and cols["x"] == [0.000123457, -2.5]
    assert math.isnan(cols["y"][0]) and cols["y"][1] == 3.0
