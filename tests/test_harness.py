"""The test harness itself (issue 37): a flight test made to fail, or to hang, ends within its bound,
says why, leaves nothing running (processes, ports), and the tests after it run.

Each test here runs cases of tests/harness_cases/case_flights.py in a pytest of its own (serially
like ``python -m pytest FILE``, or on one pytest-xdist worker like scripts/test.sh), with the
suite's own conftest, pyproject settings and tests/run_guard.py, and looks at what it printed, how
long it took, and what is left. The inner run is bounded too: if the harness failed to end a case,
this test fails (its process group is killed), saying so.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from run_guard import GRACE_ENV, _alive, describe, started_processes
from swarm_configs import end_group

# the cases fly (in the inner run, inside this test's share of the machine); their flights are made to
# fail, and one to starve its loop: no rerun for starvation (tests/conftest.py)
pytestmark = [pytest.mark.slow, pytest.mark.flaky(reruns=0)]

CASES = Path(__file__).parent / "harness_cases" / "case_flights.py"
#: The issue's target: a failing or hung test costs at most its bound plus this [s].
OVER_BOUND_S = 30.0


def inner_run(tmp_path: Path, select: str, *args: str, budget_s: float, env: dict | None = None):
    """Run the cases matching ``select`` (and ``test_the_suite_goes_on``) in a pytest of their own;
    returns (exit code, output, wall time [s], per-test times [s] from its JUnit XML, its record)."""
    record, junit = tmp_path / "record.json", tmp_path / "junit.xml"
    argv = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-o", "python_files=case_*.py",
            "-o", "junit_duration_report=total", str(CASES), "-k", f"{select} or test_the_suite_goes_on",
            f"--basetemp={tmp_path / 'inner'}", f"--junitxml={junit}", "-rA", *args]
    full_env = {**os.environ, "HARNESS_RECORD": str(record), **(env or {})}
    start = time.monotonic()
    with subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=full_env,
                          cwd=Path(__file__).parent.parent, start_new_session=True) as proc:
        try:
            out, _ = proc.communicate(timeout=budget_s)
        except subprocess.TimeoutExpired:
            end_group(proc)
            out, _ = proc.communicate()
            pytest.fail(f"the inner run of {select!r} did not end within {budget_s:g} s: the harness did not end "
                        f"the case (its process group killed)\n{out[-6000:]}", pytrace=False)
        except BaseException:
            end_group(proc)
            raise
    wall_s = time.monotonic() - start
    times = {}
    if junit.exists():
        for case in ET.parse(junit).getroot().iter("testcase"):
            times[case.get("name")] = float(case.get("time") or 0)
    return proc.returncode, out, wall_s, times, json.loads(record.read_text()) if record.exists() else {}


def assert_nothing_left(record: dict, out: str, nodeid: str) -> None:
    """No process the inner run started is alive (nor any this test did: the inner pytest's), and the
    test after the case found the case's processes gone and its ports free."""
    (run,) = record["run"]
    left = started_processes(run=run) + started_processes(node=nodeid)
    assert not left, f"processes of the inner run still alive: {[describe(p) for p in left]}\n{out[-4000:]}"
    assert not [p for p in record.get("pids", []) if _alive(p)], record
    assert "PASSED tests/harness_cases/case_flights.py::test_the_suite_goes_on" in out, out[-4000:]


def test_a_failing_flight_test_ends_its_flight_and_the_suite_goes_on(tmp_path, request):
    """Three failing cases, serially (as ``python -m pytest FILE``): a flight whose assertion fails
    while the agents fly (the issue's reproduction), the same written the old way (agents' tasks
    created by hand and left flying), and a failed test whose cleanup hangs."""
    code, out, _wall_s, times, record = inner_run(
        tmp_path, "flight_that_fails or leaves_its_agents or teardown_hangs", budget_s=240)
    assert code == 1, out[-4000:]
    assert re.search(r"= 3 failed, 1 passed, \d+ deselected, 1 error in", out), out[-4000:]
    assert "AssertionError: timed out after 3 s waiting for: the leader released (nobody takes it over)" in out
    assert "ERROR at teardown of test_a_failed_test_whose_teardown_hangs" in out, out[-4000:]
    assert "Failed: Timeout (>10.0s) from pytest-timeout." in out, out[-4000:]
    # each within its bound (90 s, 90 s and 10 s, marked in the cases) plus 30 s, teardown included
    for name, bound_s in (("test_a_flight_that_fails", 90), ("test_a_failed_flight_that_leaves_its_agents_flying", 90),
                          ("test_a_failed_test_whose_teardown_hangs", 10)):
        assert 0 < times[name] <= bound_s + OVER_BOUND_S, (name, times)
    # the flight through agent_support ended itself; the one left flying was ended by run_guard
    assert "test_a_flight_that_fails: left" not in out
    assert "test_a_failed_flight_that_leaves_its_agents_flying: left 2 agent(s) flying after its teardown" in out
    assert_nothing_left(record, out, request.node.nodeid)


def test_a_hung_flight_test_is_cancelled_at_its_bound_and_lands(tmp_path, request):
    """A flight test that waits forever, serially: cancelled at its bound (20 s), its agents ended."""
    code, out, _wall_s, times, record = inner_run(tmp_path, "flight_that_hangs", budget_s=180)
    assert code == 1, out[-4000:]
    assert re.search(r"= 1 failed, 1 passed, \d+ deselected in", out), out[-4000:]
    assert ("CancelledError: Timeout (>20s): tests/harness_cases/case_flights.py::test_a_flight_that_hangs "
            "cancelled by tests/run_guard.py") in out, out[-4000:]
    assert "--- task busy: <coroutine object busy" in out  # the stacks of its tasks, in its captured stderr
    assert 20 <= times["test_a_flight_that_hangs"] <= 20 + OVER_BOUND_S, times
    assert "test_a_flight_that_hangs: left" not in out and "ENDED BY THE WATCHDOG" not in out
    assert_nothing_left(record, out, request.node.nodeid)


def test_a_hang_no_signal_can_end_is_ended_by_the_watchdog(tmp_path, request):
    """A flight test blocked where SIGALRM cannot get through (as in native code), with a broker and
    a ``swarmctl sim`` child process, on one xdist worker: the watchdog names it and says why, ends
    its processes and its worker; xdist replaces the worker and the next test runs."""
    grace_s = 5.0
    code, out, wall_s, _times, record = inner_run(tmp_path, "cannot_end", "-n", "1", budget_s=180,
                                                  env={GRACE_ENV: str(grace_s)})
    assert code == 1, out[-4000:]
    assert re.search(r"= 1 failed, 1 passed in", out), out[-4000:]  # under xdist, -k's deselected are not shown
    assert ("tests/harness_cases/case_flights.py::test_a_hang_the_timeout_cannot_end was still running" in out
            and "its bound is 15 s (pytest-timeout) and the watchdog's grace 5 s" in out), out[-4000:]
    assert "worker 'gw0' crashed while running 'tests/harness_cases/case_flights.py::test_a_hang_the_timeout" in out
    assert "ended: " in out and "mosquitto" in out and "swarmctl.cli sim" in out, out[-4000:]
    assert wall_s <= 15 + OVER_BOUND_S + 15, wall_s  # + the inner pytest's start and its worker's replacement
    assert_nothing_left(record, out, request.node.nodeid)


@pytest.mark.flaky(reruns=0)
def test_a_program_that_runs_pytest_inside_it_is_not_ended_after(tmp_path):
    """The exit guard ends a *pytest* process that does not exit; a program calling ``pytest.main``
    (mutmut runs every mutant's tests so) goes on after it. Before, mutmut's process was ended 30 s
    after its first test run, 94 of 810 mutants in."""
    record = tmp_path / "record.json"
    record.write_text("{}")
    host = (
        "import sys, time, pytest\n"
        f"code = pytest.main(['-q', '-p', 'no:cacheprovider', '-o', 'python_files=case_*.py', {str(CASES)!r},\n"
        f"                    '-k', 'test_the_suite_goes_on', '--basetemp={tmp_path / 'inner'}'])\n"
        "time.sleep(3.0)\n"
        "print('host still running after pytest', int(code))\n")
    env = {**os.environ, "HARNESS_RECORD": str(record), "SWARMCTL_TEST_EXIT_GRACE_S": "0.5"}
    proc = subprocess.run([sys.executable, "-c", host], capture_output=True, text=True, env=env, timeout=120,
                          cwd=Path(__file__).parent.parent)
    assert "host still running after pytest 0" in proc.stdout, (proc.stdout[-3000:], proc.stderr[-3000:])
    assert "has not exited" not in proc.stderr
