"""swarmctl.cli: what every command shares (the sub-commands are tested in their own modules)."""

from __future__ import annotations

from swarm_configs import swarmctl


def test_an_unknown_event_loop_is_a_clear_error():
    proc = swarmctl("check", "--graph", "three_chain.yaml", env={"SWARMCTL_EVENT_LOOP": "trio"})
    assert proc.returncode == 2 and "SWARMCTL_EVENT_LOOP='trio': expected 'asyncio' or 'uvloop'" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_uvloop_is_accepted():
    proc = swarmctl("check", "--graph", "three_chain.yaml", env={"SWARMCTL_EVENT_LOOP": "uvloop"})
    assert proc.returncode == 0, proc.stderr
