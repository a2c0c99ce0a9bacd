"""swarmctl.agent_cmd: ``swarmctl agent`` with one or several ``--id`` (its flights: test_fly_e2e.py's
distributed chain, test_reliability.py, test_monitor.py)."""

from __future__ import annotations

import argparse
import json
from typing import ClassVar

import pytest

from swarm_configs import swarm_config, swarmctl
from swarmctl import agent, agent_cmd
from swarmctl.agent import AgentResult
from swarmctl.outcome import ExitCode


def test_an_id_given_twice_is_refused(tmp_path):
    cfg = swarm_config(tmp_path)
    proc = swarmctl("agent", "--graph", str(cfg), "--id", "f1", "--id", "leader", "--id", "f1",
                    "--broker", "mqtt://127.0.0.1:1", "--run-dir", str(tmp_path / "run"))
    assert proc.returncode == 2, proc.stderr
    assert "--id f1 given more than once" in proc.stderr
    assert not (tmp_path / "run").exists()


def test_an_unknown_id_names_the_known_ones(tmp_path):
    cfg = swarm_config(tmp_path)
    proc = swarmctl("agent", "--graph", str(cfg), "--id", "f1", "--id", "f9", "--broker", "mqtt://127.0.0.1:1")
    assert proc.returncode != 0
    assert "f9" in proc.stderr and "leader" in proc.stderr


class _FakeAgent:
    """Stands in for Agent: ``f1`` raises in flight, every other one lands."""

    made: ClassVar[list[str]] = []

    def __init__(self, cfg, drone_id, url, run_dir, **_kw) -> None:
        self.drone = cfg.drone(drone_id)
        self.ticks = 7
        self.flog = argparse.Namespace(path=run_dir / f"{drone_id}.csv")
        self.link = argparse.Namespace(state=argparse.Namespace(landed_state="ON_GROUND", armed=False))
        _FakeAgent.made.append(drone_id)

    async def run(self) -> AgentResult:
        if self.drone.id == "f1":
            raise ZeroDivisionError("in f1's law")
        return AgentResult(self.drone.id, "landed", "profile complete", True, self.ticks, str(self.flog.path))


def test_several_agents_in_one_process_each_report_and_one_crash_does_not_stop_the_others(
        tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(agent, "Agent", _FakeAgent)
    cfg = swarm_config(tmp_path)
    args = argparse.Namespace(graph=str(cfg), ids=["leader", "f1", "f2"], broker="mqtt://127.0.0.1:1",
                              run_dir=str(tmp_path / "run"), dry_run=False, yes=False, no_go=False,
                              go_timeout=600.0, json=True, verbose=False)
    code = agent_cmd.run(args)
    out, err = capsys.readouterr()
    lines = [json.loads(text) for text in out.splitlines()]
    assert _FakeAgent.made == ["leader", "f1", "f2"]
    assert [ln["drone_id"] for ln in lines] == ["leader", "f1", "f2"]
    assert lines[0]["mode"] == lines[2]["mode"] == "landed"
    assert lines[1] == {"drone_id": "f1", "mode": "failed",
                        "reason": "agent crashed: ZeroDivisionError(\"in f1's law\")", "landed": True, "ticks": 7,
                        "log_path": str(tmp_path / "run" / "f1.csv"), "crashed": True}
    assert "ZeroDivisionError: in f1's law" in err  # its traceback
    assert code == ExitCode.CRASHED  # no tick log: nothing took off; the crash is the most serious


@pytest.fixture(autouse=True)
def _fresh_fakes():
    _FakeAgent.made = []
