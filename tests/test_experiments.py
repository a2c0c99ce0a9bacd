"""``swarmctl experiments``: the paper's experiments 2, 3, 5 on the fast simulator, as a subprocess."""

from __future__ import annotations

import json

from swarm_configs import swarmctl


def test_experiments_json():
    proc = swarmctl("experiments", "--json", "--duration", "16", timeout=120)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    runs = res["experiment_3"]["runs"]
    assert [r["payload_kg"] for r in runs] == [0.02, 0.06, 0.08, 0.1, 0.12]
    for r in runs:
        for law in ("pid", "dmrac"):
            m = r[law]  # 16 s of a 4 s period: 7 reference steps after the first value
            assert m["steps"] == 7 and m["settling_time_s"] is not None and m["overshoot_pct"] < 50
    # more mass, slower PID: the loop gain falls as 1/m (the DMRAC adapts part of it away)
    assert runs[-1]["pid"]["settling_time_s"] > runs[0]["pid"]["settling_time_s"]
    chain = res["experiment_5"]
    assert set(chain) == {"leader", "f1", "f2"}
    for d in ("f1", "f2"):
        assert chain[d]["rms_sync_neighbour_mps"] < 0.05
        assert chain[d]["rms_sync_leader_mps"] < 0.1


def test_experiments_table():
    proc = swarmctl("experiments", "--duration", "8", timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "| # | PID overshoot % | DMRAC overshoot % | PID Ts s | DMRAC Ts s |" in proc.stdout
