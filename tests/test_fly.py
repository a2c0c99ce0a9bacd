"""swarmctl.fly: the choice of broker for a flight, the processes of ``--distributed`` (the flights
themselves: test_fly_e2e.py)."""

from __future__ import annotations

import dataclasses
import logging
import signal
from types import SimpleNamespace

import pytest

from swarm_configs import swarm_config, swarmctl
from swarmctl import fly
from swarmctl.config import load_swarm


def sized(n_drones: int, rate_hz: float):
    cfg = load_swarm("three_chain.yaml")
    return dataclasses.replace(cfg, drones=[cfg.drones[0]] * n_drones, loop_rate_hz=rate_hz)


def test_the_embedded_broker_is_kept_up_to_its_measured_capacity(caplog):
    with caplog.at_level(logging.WARNING, logger="swarmctl.fly"):
        assert not fly._embedded_broker_overloaded(sized(3, 50.0))
        assert not fly._embedded_broker_overloaded(sized(10, 50.0))  # 500 states/s: flown, all synchronized
    assert not caplog.records


def test_beyond_it_mosquitto_is_started_instead_and_the_log_says_why(caplog, monkeypatch):
    monkeypatch.setattr(fly, "_mosquitto_installed", lambda: True)
    with caplog.at_level(logging.WARNING, logger="swarmctl.fly"):
        assert fly._embedded_broker_overloaded(sized(11, 50.0))
        assert fly._embedded_broker_overloaded(sized(3, 250.0))
    assert "11 drones at 50 Hz send 550 state messages/s" in caplog.text
    assert "starting mosquitto instead" in caplog.text


def test_without_mosquitto_the_embedded_broker_flies_with_a_warning(caplog, monkeypatch):
    monkeypatch.setattr(fly, "_mosquitto_installed", lambda: False)
    with caplog.at_level(logging.WARNING, logger="swarmctl.fly"):
        assert not fly._embedded_broker_overloaded(sized(20, 50.0))
    assert "install mosquitto or pass --broker" in caplog.text


def test_distributed_processes_take_the_drones_in_config_order():
    ids = ["leader", "f1", "f2", "f3", "f4"]
    assert fly.process_groups(ids, 1) == [[d] for d in ids]
    assert fly.process_groups(ids, 2) == [["leader", "f1"], ["f2", "f3"], ["f4"]]
    assert fly.process_groups(ids, 9) == [ids]
    with pytest.raises(ValueError, match="agents per process must be >= 1"):
        fly.process_groups(ids, 0)


def test_agents_per_process_needs_distributed(tmp_path):
    cfg = swarm_config(tmp_path)
    for extra in (["--agents-per-process", "2"], ["--distributed", "--agents-per-process", "0"]):
        proc = swarmctl("fly", "--graph", str(cfg), "--runs", str(tmp_path / "runs"), *extra)
        assert proc.returncode == 2, proc.stderr
        assert "--agents-per-process needs --distributed and N >= 1" in proc.stderr
    assert not (tmp_path / "runs").exists()  # refused before anything started


async def test_no_go_stops_every_agent_process_still_waiting(monkeypatch):
    """An agent that connected after the ground station's land would wait out its go timeout
    (600 s) in standby, and ``fly --distributed`` with it."""
    from swarmctl import go
    from swarmctl.go import GoResult

    async def refuse(*_a, **_kw):
        return GoResult(False, "leader is failed", {})

    class Proc:
        def __init__(self, returncode):
            self.returncode, self.signals = returncode, []

        def send_signal(self, sig):
            self.signals.append(sig)

    class Bus:
        async def wait_connected(self, _timeout_s):
            return True

    monkeypatch.setattr(go, "go_when_ready", refuse)
    procs = {"leader": (["leader"], Proc(3)), "f1+f2": (["f1", "f2"], Proc(None))}
    await fly._distributed_go(load_swarm("three_chain.yaml"), SimpleNamespace(bus=Bus()), procs)
    assert procs["f1+f2"][1].signals == [signal.SIGINT] and procs["leader"][1].signals == []


def test_more_agent_ticks_than_one_process_flew_well_get_a_warning(caplog):
    with caplog.at_level(logging.WARNING, logger="swarmctl.fly"):
        assert not fly.warn_if_process_overloaded(10, 100.0)  # flew as well as 3 drones
        assert not fly.warn_if_process_overloaded(20, 50.0)
        assert not caplog.records
        assert fly.warn_if_process_overloaded(20, 100.0)  # flew 4x worse
    assert "20 agents at 100 Hz in one process: 2000 ticks/s" in caplog.text
    assert "--distributed --agents-per-process" in caplog.text
