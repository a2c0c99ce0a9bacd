"""``swarmctl command``: what counts as obeyed, and its refusals (the flight: test_reliability.py)."""

from __future__ import annotations

import pytest

from swarm_configs import swarm_config, swarmctl
from swarmctl.bus.broker import free_tcp_port
from swarmctl.bus.schema import CommandAction
from swarmctl.command_cmd import obeyed


@pytest.mark.parametrize("action, mode, expected", [
    (CommandAction.HOLD, "hold", True), (CommandAction.HOLD, "profile", False),
    (CommandAction.RESUME, "profile", True), (CommandAction.RESUME, "hold", False),
    (CommandAction.RESUME, "-", False), (CommandAction.RESUME, "offline", False),
    (CommandAction.LAND, "land", True), (CommandAction.LAND, "landed", True), (CommandAction.LAND, "hold", False),
    (CommandAction.ABORT, "land", True), (CommandAction.ABORT, "profile", False),
    (CommandAction.KILL, "kill", True), (CommandAction.KILL, "killed", True), (CommandAction.KILL, "land", False),
    (CommandAction.HOLD, "failed", True), (CommandAction.KILL, "landed", True),  # ended: nothing left to obey
    (CommandAction.LAND, "-", False), (CommandAction.LAND, "offline", False),
])
def test_what_shows_a_command_took_effect(action, mode, expected):
    assert obeyed(action, mode) is expected


def test_an_attach_took_effect_when_the_drones_states_name_its_new_in_neighbour():
    assert obeyed(CommandAction.ATTACH, "profile", "leader", "leader")
    assert not obeyed(CommandAction.ATTACH, "profile", "f1", "leader")
    assert not obeyed(CommandAction.ATTACH, "profile", None, "leader")
    assert obeyed(CommandAction.ATTACH, "landed", None, "leader")  # ended: nothing left to obey


def test_command_refusals_say_what_is_wrong(tmp_path):
    cfg = swarm_config(tmp_path)
    url = f"mqtt://127.0.0.1:{free_tcp_port()}"
    p = swarmctl("command", "land", "--drone", "f9", "--graph", str(cfg), "--broker", url)
    assert p.returncode == 2 and "--drone f9: no such drone" in p.stderr and "known: leader, f1, f2" in p.stderr
    p = swarmctl("command", "hold", "--graph", str(cfg), "--broker", url, "--wait", "-1")
    assert p.returncode == 2 and "--wait must be >= 0 s" in p.stderr
    p = swarmctl("command", "land", "--graph", str(cfg))
    assert p.returncode == 2 and "no broker" in p.stderr
    p = swarmctl("command", "go", "--graph", str(cfg), "--broker", url)
    assert p.returncode == 2 and "invalid choice: 'go'" in p.stderr
    for argv in (["attach", "--drone", "f2"], ["attach", "--to", "leader"], ["land", "--to", "leader"]):
        p = swarmctl("command", *argv, "--graph", str(cfg), "--broker", url)
        assert p.returncode == 2 and "attach needs --drone ID and --to ID" in p.stderr, argv
    p = swarmctl("command", "attach", "--drone", "f2", "--to", "f7", "--graph", str(cfg), "--broker", url)
    assert p.returncode == 2 and "--to f7: no such drone" in p.stderr
    hw = swarm_config(tmp_path, edit=lambda d: d.update(backend="hardware"), name="three_chain.yaml")
    p = swarmctl("command", "kill", "--graph", str(hw), "--broker", url)
    assert p.returncode == 2 and "pass --yes to stop the motors of EVERY drone" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


def test_a_command_to_an_unreachable_broker_fails_in_its_connect_timeout(tmp_path):
    cfg = swarm_config(tmp_path, edit=lambda d: d["failsafe"].update(connect_timeout_s=1.0))
    assert swarmctl("secure", "init", "--graph", str(cfg)).returncode == 0  # the ground station's keys
    p = swarmctl("command", "land", "--graph", str(cfg), "--broker", f"mqtt://127.0.0.1:{free_tcp_port()}")
    assert p.returncode == 2 and "not reachable" in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_go_to_an_unreachable_broker_honours_its_timeout_and_says_nothing_was_sent(tmp_path):
    """issue 33: ``go --timeout 2`` waited the config's 30-s connect timeout, then said "land sent"
    though it had reached nobody."""
    cfg = swarm_config(tmp_path)
    assert swarmctl("secure", "init", "--graph", str(cfg)).returncode == 0
    p = swarmctl("go", "--graph", str(cfg), "--broker", f"mqtt://127.0.0.1:{free_tcp_port()}", "--timeout", "2")
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert "not reachable within 2 s; nothing sent" in p.stderr and "land sent" not in p.stderr, p.stderr
