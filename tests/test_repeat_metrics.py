"""scripts/repeat_metrics.py on a hand-made repeat folder: the per-test figures of its flights."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "repeat_metrics.py"

JUNIT = """<?xml version="1.0" encoding="utf-8"?><testsuites><testsuite name="pytest">
<testcase classname="tests.test_fly_e2e" name="test_heterogeneous_chain_synchronizes" time="40"/>
<testcase classname="tests.test_fly_e2e" name="test_fly_bad_config_exits_2" time="1"/>
</testsuite></testsuites>"""


def _summary(run_dir: str, exit_code: int, f1: dict) -> dict:
    leader = {"role": "leader", "hold_ticks": 0}
    return {"run_dir": run_dir, "exit_code": exit_code, "drones": {"leader": leader, "f1": f1}}


def _write(folder: Path, name: str, summary: dict) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(json.dumps(summary))


def _run(out: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), str(out)], capture_output=True, text=True, timeout=60)


def test_each_tests_flights_are_summed_over_the_runs_and_a_copied_flight_counted_once(tmp_path):
    for run in (1, 2):
        (tmp_path / f"run-{run}.xml").write_text(JUNIT)
    hetero = "popen-gw0__test_heterogeneous_chain_synch0__runs__20261222-1200{}-het__summary.json"
    f1 = {"rms_sync_neighbour_second_half_mps": 0.012, "rms_sync_leader_second_half_mps": 0.02,
          "nb_delay_p99_s": 0.021, "hold_ticks": 0}
    _write(tmp_path / "summaries" / "run-1", hetero.format("00"), _summary("/x/20261222-120000-het", 0, f1))
    f1_late = dict(f1, rms_sync_neighbour_second_half_mps=0.031, nb_delay_p99_s=0.24, hold_ticks=7)
    _write(tmp_path / "summaries" / "run-2", hetero.format("01"), _summary("/y/20261222-120001-het", 0, f1_late))
    # a test that copies run 2's flight folder: the same flight, not another
    _write(tmp_path / "summaries" / "run-2", "popen-gw0__test_heterogeneous_chain_synch1__20261222-120001-het"
           "__summary.json", _summary("/z/20261222-120001-het", 0, f1_late))
    # the counter after a name that ends in a digit: "..._2" + "0"
    _write(tmp_path / "summaries" / "run-2", "popen-gw1__test_fly_bad_config_exits_20__summary.json",
           {"run_dir": "/w/bad", "exit_code": 2, "drones": {}})

    done = _run(tmp_path)

    assert done.returncode == 0, done.stderr
    rows = {line.split(" | ")[0].strip("| "): line for line in done.stdout.splitlines() if line.startswith("| test")}
    assert rows["test_fly_e2e::test_heterogeneous_chain_synchronizes"] == (
        "| test_fly_e2e::test_heterogeneous_chain_synchronizes | 2 | 0.012-0.031 | 0.020-0.020 | 0.240 | 7 | 0 |")
    assert rows["test_fly_e2e::test_fly_bad_config_exits_2"] == (
        "| test_fly_e2e::test_fly_bad_config_exits_2 | 1 | - | - | - | 0 | 2 |")
    assert "flights of 2 runs" in done.stdout


def test_a_torn_summary_is_skipped_and_named(tmp_path):
    (tmp_path / "run-1.xml").write_text(JUNIT)
    torn = tmp_path / "summaries" / "run-1" / "popen-gw0__test_heterogeneous_chain_synch0__summary.json"
    torn.parent.mkdir(parents=True)
    torn.write_text('{"drones": {')

    done = _run(tmp_path)

    assert done.returncode == 0
    assert f"skipped {torn}" in done.stderr
    assert not [line for line in done.stdout.splitlines() if line.startswith("| test_")]


def test_a_folder_that_is_not_there_is_a_usage_error(tmp_path):
    done = _run(tmp_path / "missing")

    assert done.returncode == 2
    assert "usage" in done.stderr
