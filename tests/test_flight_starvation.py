"""tests/flight_starvation.py (the evidence that a flight of the suite was starved of CPU) and the
conftest rule built on it: a failed flight test is flown again only with that evidence."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

from flight_starvation import (
    TICK_GAP_PERIODS,
    emulator_evidence,
    stale_telemetry_evidence,
    starvation_evidence,
    tick_gap_evidence,
)
from swarmctl.flight_log import FlightLog, read_log

pytest_plugins = ["pytester"]
TESTS = Path(__file__).parent


def agent_log(folder: Path, drone: str, gaps_s: list[tuple[str, float]]) -> tuple[str, dict]:
    """A drone's tick log and event log as the agent writes them (FlightLog): one row per
    ``(mode, tick_dt_s)``; returns ``(drone, the log read back)``."""
    log = FlightLog(folder / f"{drone}.csv", ["t_s", "mode", "tick_dt_s"])
    t = 0.0
    for mode, dt in gaps_s:
        t += dt
        log.row([t, mode, dt])
    log.event("mode", new="landed", reason="test")
    log.close()
    return drone, read_log(folder / f"{drone}.csv")


def healthy(n: int = 200, mode: str = "profile") -> list[tuple[str, float]]:
    return [(mode, 0.02 + 0.004 * math.sin(k)) for k in range(n)]  # 50 Hz with jitter (16-24 ms)


def test_a_healthy_log_is_no_evidence_and_one_late_tick_is(tmp_path):
    assert tick_gap_evidence(*agent_log(tmp_path, "f1", healthy())) is None
    late = [*healthy(100), ("profile", 0.171), *healthy(100)]
    why = tick_gap_evidence(*agent_log(tmp_path, "f2", late))
    assert why is not None and why.startswith("f2: a tick 0.171 s after the one before (> 5 x its median period")


def test_the_gap_limit_is_five_median_periods_in_the_flying_modes_only(tmp_path):
    flat = [("profile", 0.02)] * 100
    at_limit = [*flat, ("profile", TICK_GAP_PERIODS * 0.02)]
    assert tick_gap_evidence(*agent_log(tmp_path, "a", at_limit)) is None
    past = [*flat, ("profile", TICK_GAP_PERIODS * 0.02 + 1e-4)]  # the log keeps 6 significant digits
    assert tick_gap_evidence(*agent_log(tmp_path, "b", past)) is not None
    for mode in ("climb", "ready", "hold", "excite"):
        assert tick_gap_evidence(*agent_log(tmp_path, mode, [*flat, (mode, 0.3)])) is not None, mode
    # the descent and the ground are not real time (the agent polls PX4 at 10 Hz there)
    assert tick_gap_evidence(*agent_log(tmp_path, "c", [*flat, ("land", 0.3), ("landed", 2.0)])) is None
    assert tick_gap_evidence(*agent_log(tmp_path, "d", [("profile", 0.02)] * 10 + [("profile", 1.0)])) is None  # < 50


def telemetry_log(folder: Path, drone: str, samples: list[tuple[str, float, float]]) -> tuple[str, dict]:
    """A drone's log with one row per tick ``(mode, z_m, vz_mps)``, 50 Hz; returns ``(drone, the log
    read back)``."""
    log = FlightLog(folder / f"{drone}.csv", ["t_s", "mode", "z_m", "vz_mps", "tick_dt_s"])
    for k, (mode, z, vz) in enumerate(samples):
        log.row([0.02 * k, mode, z, vz, 0.02])
    log.close()
    return drone, read_log(folder / f"{drone}.csv")


def test_ticks_on_one_telemetry_sample_past_five_are_evidence(tmp_path):
    moving = [("climb", -0.01 * k, -0.5) for k in range(100)]
    assert stale_telemetry_evidence(*telemetry_log(tmp_path, "a", moving)) is None
    five = [*moving, *[("climb", -1.0, -0.5)] * 5, *moving]
    assert stale_telemetry_evidence(*telemetry_log(tmp_path, "b", five)) is None
    six = [*moving, *[("profile", -1.0, -0.5)] * 6, *moving]
    why = stale_telemetry_evidence(*telemetry_log(tmp_path, "c", six))
    assert why == "c: 6 ticks in a row on one telemetry sample (> 5)"
    on_ground = [*[("climb", 0.0, 0.0)] * 20, *moving]  # at rest before the climb lifts it
    assert stale_telemetry_evidence(*telemetry_log(tmp_path, "d", on_ground)) is None
    landing = [*moving, *[("land", -1.0, -0.5)] * 20]  # PX4 lands it: not the agent's real-time loop
    assert stale_telemetry_evidence(*telemetry_log(tmp_path, "e", landing)) is None


def test_the_emulator_says_when_it_dropped_frames(tmp_path):
    log = tmp_path / "mock_fleet.log"
    log.write_text("natnet emulator: sent 2702 frames, dropped 0 (more than 25 ms late: this process was short of "
                   "CPU)\nmock fleet stopped\n")
    assert emulator_evidence(log) is None
    log.write_text("natnet emulator: sent 2374 frames, dropped 49 (more than 25 ms late: this process was short of "
                   "CPU)\n")
    assert emulator_evidence(log) == "mock fleet: the NatNet emulator dropped 49 frames late (short of CPU)"
    assert emulator_evidence(tmp_path / "absent.log") is None


def test_the_evidence_of_a_folder_names_every_starved_drone_once(tmp_path):
    run = tmp_path / "runs" / "20261222-072142-three_chain"
    run.mkdir(parents=True)
    agent_log(run, "leader", healthy())
    agent_log(run, "f1", [*healthy(), ("profile", 0.25)])
    (tmp_path / "runs" / "latest").symlink_to(run)  # reached twice: counted once
    assert starvation_evidence(tmp_path) == (
        "20261222-072142-three_chain/f1: a tick 0.250 s after the one before (> 5 x its median period 20.1 ms)")
    assert starvation_evidence(tmp_path / "nothing") is None
    assert starvation_evidence(None) is None


def test_only_a_starved_failure_is_flown_again_and_it_is_listed(pytester, monkeypatch):
    """The suite's own conftest, in a pytest run of five slow tests: one fails in a starved flight,
    then passes (flown again, listed with its evidence); one fails without evidence (not flown
    again); one fails starved twice (fails); one that opted out (``flaky(reruns=0)``) is not flown
    again; one passes in a starved flight (not listed)."""
    monkeypatch.delenv("SWARMCTL_TEST_RERUN_LOG", raising=False)
    monkeypatch.setenv("PYTHONPATH", str(TESTS))
    pytester.makepyfile(test_inner=textwrap.dedent("""
        import pytest
        pytestmark = pytest.mark.slow
        attempts = {}

        def starved_flight(tmp_path):
            run = tmp_path / "runs" / "r"
            run.mkdir(parents=True)
            (run / "mock_fleet.log").write_text("natnet emulator: sent 9 frames, dropped 3 (late)\\n")

        def test_starved_once(tmp_path, request):
            attempts[request.node.name] = attempts.get(request.node.name, 0) + 1
            if attempts[request.node.name] == 1:
                starved_flight(tmp_path)
                assert False, "sync 0.41 m apart"

        def test_a_real_failure(tmp_path):
            assert False, "wrong sign"

        def test_starved_but_passing(tmp_path):
            starved_flight(tmp_path)  # its logs show starvation, and it passed: not listed

        def test_starved_twice(tmp_path):
            starved_flight(tmp_path)
            assert False, "still starved"

        @pytest.mark.flaky(reruns=0)  # a test that stalls its own agents opts out
        def test_opted_out(tmp_path):
            starved_flight(tmp_path)
            assert False, "stalled on purpose"
    """))
    result = pytester.runpytest_subprocess("-p", "conftest", "-p", "no:cacheprovider", "-q")
    outcomes = result.parseoutcomes()
    assert (outcomes["passed"], outcomes["failed"], outcomes["rerun"]) == (2, 3, 2), outcomes
    out = result.stdout.str()
    assert "flights flown again: their first flight was starved of CPU" in out
    assert "test_inner.py::test_starved_once\n    failed: AssertionError: 'sync 0.41 m apart" in out
    assert "starved: r/mock fleet: the NatNet emulator dropped 3 frames late (short of CPU)" in out
    listed = out.split("flights flown again")[1].split("short test summary")[0]
    assert "test_a_real_failure" not in listed and "test_opted_out" not in listed and "passing" not in listed
    assert "test_starved_twice (failed again, starved again)" in listed
