"""Exit codes of the flight commands (swarmctl.outcome): every row of the table, and precedence."""

from __future__ import annotations

import pytest

from swarmctl.outcome import DroneOutcome, ExitCode, drone_outcome, exit_code, summary_exit_code

FLEW = DroneOutcome(took_off=True, landed=True, completed=True)
EARLY = DroneOutcome(took_off=True, landed=True, completed=False)
GROUNDED = DroneOutcome(took_off=False, landed=False, completed=False)
UP = DroneOutcome(took_off=True, landed=False, completed=False)
CRASHED_DOWN = DroneOutcome(took_off=True, landed=True, completed=False, crashed=True)
CRASHED_ON_GROUND = DroneOutcome(took_off=False, landed=False, completed=False, crashed=True)


@pytest.mark.parametrize(("outcomes", "code"), [
    ([FLEW, FLEW, FLEW], ExitCode.OK),
    ([FLEW, EARLY, FLEW], ExitCode.FAILSAFE),         # a failsafe, land command or Ctrl-C cut one short
    ([FLEW, GROUNDED], ExitCode.FAILSAFE),            # one never took off while the others flew
    ([GROUNDED, GROUNDED], ExitCode.SETUP),           # nothing took off
    ([FLEW, UP], ExitCode.NOT_LANDED),                # killed, link lost, landing timed out
    ([CRASHED_DOWN, FLEW], ExitCode.CRASHED),
    ([CRASHED_ON_GROUND, GROUNDED], ExitCode.CRASHED),
    ([CRASHED_DOWN, UP, EARLY], ExitCode.NOT_LANDED),  # most serious first: 4, then 1, then 3
    ([CRASHED_DOWN, EARLY], ExitCode.CRASHED),
])
def test_exit_code_table_and_precedence(outcomes, code):
    assert exit_code(outcomes) is code


def test_codes_are_distinct_and_documented():
    assert [int(c) for c in ExitCode] == [0, 1, 2, 3, 4]
    assert all(c.meaning for c in ExitCode)


def test_from_a_summary_entry():
    assert drone_outcome({"took_off": True, "mode": "landed", "landed": True, "completed": True}) == FLEW
    # killed: the vehicle may be on the ground and disarmed, but it fell: not "landed"
    assert drone_outcome({"took_off": True, "mode": "killed", "landed": True}).landed is False
    assert summary_exit_code({"drones": {"a": {"took_off": True, "mode": "landed", "landed": True,
                                               "completed": False}}}) is ExitCode.FAILSAFE
    assert summary_exit_code({"dry_run": True, "drones": {"a": {"mode": "checked"}}}) is ExitCode.OK
    assert summary_exit_code({"dry_run": True, "drones": {"a": {"mode": "failed"}}}) is ExitCode.SETUP
