"""Did a real-time flight of the suite get the CPU it needed? The evidence in its own logs.

A flight test judges what the flight achieved (synchronization, altitude spread, dropout
warnings) on the premise that its processes ran on time. On a 2-core machine running two
pytest workers that premise sometimes fails: two flights side by side, or a flight beside a
CPU-heavy unit test, and one process waits 0.1-0.25 s for a core. Such a flight's quality
checks then fail for the machine, not for the code. Its logs show it, where a healthy flight's
never do (docs/testing.md, "A flight starved of CPU is flown once more"; one suite run's 32 flight
tests, 88 agent logs: the healthy agents' largest gap between two ticks 0.027-0.056 s at 50 Hz,
the two starved flights' 0.170-0.245 s):

* an agent's tick came more than ``TICK_GAP_PERIODS`` periods after the one before (its
  process did not run), in a flying mode;
* an agent's vehicle telemetry (altitude and v_z) stayed the same for more than
  ``TICK_GAP_PERIODS`` ticks in a row in a flying mode: the vehicle's process, or MAVSDK's receive
  path, did not run (the failed wheel flight of docs/testing.md: 8-10 ticks, and a climb into the
  |v_z| failsafe; the other flights of the kept runs 5 at most);
* the mock fleet's NatNet emulator dropped frames it was more than 25 ms late for (it says so
  itself: "this process was short of CPU").

tests/conftest.py flies a failed ``slow`` test once more when its folder holds that evidence
(pytest-rerunfailures, one rerun at most) and lists every such rerun with its evidence at the
end of the run. A test that fails again, or fails without the evidence, fails.
"""

from __future__ import annotations

import math
import re
import statistics
from collections.abc import Mapping
from pathlib import Path

from swarmctl.flight_log import read_log
from swarmctl.modes import FLYING_MODES

#: A tick this many median periods after the one before means the agent's process was not running.
TICK_GAP_PERIODS = 5.0
_DROPPED = re.compile(r"natnet emulator: sent \d+ frames, dropped (\d+) ")


def tick_gap_evidence(name: str, cols: Mapping[str, list]) -> str | None:
    """The largest tick gap of one agent's log (``cols``, as :func:`read_log` returns it) if it
    passes ``TICK_GAP_PERIODS`` median periods; ``name`` starts the message."""
    if "tick_dt_s" not in cols or "mode" not in cols:
        return None
    gaps = [dt for dt, mode in zip(cols["tick_dt_s"], cols["mode"], strict=True)
            if mode in FLYING_MODES and isinstance(dt, float) and math.isfinite(dt) and dt > 0.0]
    if len(gaps) < 50:
        return None
    period_s = statistics.median(gaps)
    worst_s = max(gaps)
    if worst_s <= TICK_GAP_PERIODS * period_s:
        return None
    return (f"{name}: a tick {worst_s:.3f} s after the one before "
            f"(> {TICK_GAP_PERIODS:g} x its median period {period_s * 1000:.1f} ms)")


def stale_telemetry_evidence(name: str, cols: Mapping[str, list]) -> str | None:
    """The longest run of ticks on one telemetry sample (the same altitude and v_z, in a flying mode,
    not resting on the ground) of one agent's log (``cols``), if it passes ``TICK_GAP_PERIODS`` ticks."""
    if not {"mode", "z_m", "vz_mps"} <= cols.keys():
        return None
    longest = run = 0
    previous = None
    for mode, z_m, vz_mps in zip(cols["mode"], cols["z_m"], cols["vz_mps"], strict=True):
        resting = vz_mps == 0.0  # on the ground before the climb lifts it: the estimate is exactly still
        sample = (z_m, vz_mps) if mode in FLYING_MODES and not resting else None
        run = run + 1 if sample is not None and sample == previous else (1 if sample is not None else 0)
        previous = sample
        longest = max(longest, run)
    if longest <= TICK_GAP_PERIODS:
        return None
    return f"{name}: {longest} ticks in a row on one telemetry sample (> {TICK_GAP_PERIODS:g})"


def emulator_evidence(fleet_log: Path) -> str | None:
    """The emulator's own count of frames it dropped late, if any."""
    try:
        text = fleet_log.read_text(errors="replace")
    except OSError:
        return None
    dropped = sum(int(n) for n in _DROPPED.findall(text))
    return f"mock fleet: the NatNet emulator dropped {dropped} frames late (short of CPU)" if dropped else None


def starvation_evidence(folder: Path | None) -> str | None:
    """Every sign of CPU starvation in the flights under ``folder`` (their CSVs, the mock fleet's
    log), joined with "; ", or None when there is none (or no flight there)."""
    if folder is None or not Path(folder).is_dir():
        return None
    found: dict[Path, str] = {}  # by resolved path: a folder reached twice (a symlink) counts once
    for events in sorted(Path(folder).rglob("*.events.jsonl")):
        csv_path = events.with_name(events.name.removesuffix(".events.jsonl") + ".csv")
        if not csv_path.is_file():
            continue
        try:
            cols = read_log(csv_path)
        except (OSError, ValueError, KeyError):  # unreadable: no evidence from it
            continue
        whys = [why for rule in (tick_gap_evidence, stale_telemetry_evidence) if (why := rule(csv_path.stem, cols))]
        if whys:
            found[csv_path.resolve()] = f"{csv_path.parent.name}/" + ", ".join(whys)
    for log in sorted(Path(folder).rglob("mock_fleet.log")):
        if why := emulator_evidence(log):
            found[log.resolve()] = f"{log.parent.name}/{why}"
    return "; ".join(found.values()) or None
