"""What the flights of repeated suite runs achieved, per test: the margins of the flight checks.

``scripts/repeat_suite.sh`` copies every flight's ``summary.json`` to ``$REPEAT_DIR/summaries/run-N/``
(the file named after its path under the run's pytest folder). This prints, per test that flew,
over all runs: the flights, the followers' second-half RMS sync error to their in-neighbour and to
the leader [m/s] (min-max; the e2e checks' limits are 0.06 and 0.08, docs/testing.md "Thresholds
tied to what is achieved"), the worst ``nb_delay_p99_s`` (a neighbour's state age since it was
sent, p99) [s], the ticks spent holding and the exit codes seen.

Run: ``python3 scripts/repeat_metrics.py REPEAT_DIR`` (``repeat_suite.sh`` runs it at the end).
Standard library only: it runs with any Python 3.
"""

from __future__ import annotations

import glob
import json
import os
import re
import sys
import xml.etree.ElementTree as ET

# pytest names a test's tmp_path after the test: non-word characters -> "_", cut at 30 characters,
# then a counter ("0", "1", ...)
_TMP_NAME_CHARS = 30


def tmp_prefix(test_name: str) -> str:
    """The start of the folder pytest's ``tmp_path`` gives the test named ``test_name``."""
    return re.sub(r"\W", "_", test_name)[:_TMP_NAME_CHARS]


def test_names(out: str) -> dict[str, str]:
    """Folder prefix -> ``file::test`` over every run's JUnit XML (a prefix two tests share: both, comma-separated)."""
    names: dict[str, set[str]] = {}
    for path in glob.glob(os.path.join(out, "run-*.xml")):
        for case in ET.parse(path).getroot().iter("testcase"):
            name = case.get("name", "")
            module = case.get("classname", "").rsplit(".", 1)[-1]
            names.setdefault(tmp_prefix(name), set()).add(f"{module}::{name}")
    return {prefix: ", ".join(sorted(v)) for prefix, v in names.items()}


def flight_key(file_name: str, prefixes) -> str:
    """The test of a copied summary (``popen-gw1__<folder>__runs__...``): the longest of ``prefixes``
    that its folder is followed by a counter, else the folder without its counter."""
    parts = file_name.split("__")
    folder = parts[1] if len(parts) > 1 and parts[0].startswith("popen-gw") else parts[0]
    fits = [p for p in prefixes if folder.startswith(p) and re.fullmatch(r"\d+|current", folder[len(p):])]
    return max(fits, key=len) if fits else re.sub(r"(\d+|current)$", "", folder)


def collect(out: str, prefixes=()) -> dict[str, dict]:
    """Per test (its folder prefix, see :func:`flight_key`): the figures of every flight in
    ``out/summaries/run-*/``."""
    tests: dict[str, dict] = {}
    seen: set[tuple[str, str, str]] = set()
    for path in sorted(glob.glob(os.path.join(out, "summaries", "run-*", "*summary.json"))):
        try:
            with open(path) as f:
                summary = json.load(f)
        except (OSError, ValueError) as exc:
            print(f"skipped {path}: {exc}", file=sys.stderr)
            continue
        # a test that copies a shared flight's run folder keeps its name (<time>-<swarm>): one flight
        flight = (os.path.basename(os.path.dirname(path)), os.path.basename(path).split("__")[0],
                  os.path.basename(str(summary.get("run_dir", path))))
        if flight in seen:
            continue
        seen.add(flight)
        t = tests.setdefault(flight_key(os.path.basename(path), prefixes),
                             {"flights": 0, "nb": [], "leader": [], "delay": [], "holds": 0, "exits": set()})
        t["flights"] += 1
        t["exits"].add(summary.get("exit_code"))
        for drone in summary.get("drones", {}).values():
            t["holds"] += drone.get("hold_ticks") or 0
            for key, series in (("rms_sync_neighbour_second_half_mps", "nb"),
                                ("rms_sync_leader_second_half_mps", "leader"), ("nb_delay_p99_s", "delay")):
                value = drone.get(key)
                if isinstance(value, (int, float)):
                    t[series].append(float(value))
    return tests


def _span(values: list[float]) -> str:
    return f"{min(values):.3f}-{max(values):.3f}" if values else "-"


def report(out: str) -> str:
    """The per-test table of the flights under ``out`` (Markdown)."""
    names = test_names(out)
    tests = collect(out, names)
    runs = len(glob.glob(os.path.join(out, "summaries", "run-*")))
    lines = [f"flights of {runs} runs: per test, the followers' second-half RMS [m/s], to the in-neighbour / "
             "to the leader, the worst nb_delay p99 [s], hold ticks, exit codes",
             "", "| test | flights | to in-neighbour | to leader | nb_delay p99 max | hold ticks | exits |",
             "|---|---|---|---|---|---|---|"]
    for key in sorted(tests):
        t = tests[key]
        exits = ", ".join(str(e) for e in sorted(t["exits"], key=str))
        delay = f"{max(t['delay']):.3f}" if t["delay"] else "-"
        lines.append(f"| {names.get(key, key)} | {t['flights']} | {_span(t['nb'])} | {_span(t['leader'])} "
                     f"| {delay} | {t['holds']} | {exits} |")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    if len(argv) != 2 or not os.path.isdir(argv[1]):
        print("usage: python3 scripts/repeat_metrics.py REPEAT_DIR", file=sys.stderr)
        return 2
    print(report(argv[1]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
