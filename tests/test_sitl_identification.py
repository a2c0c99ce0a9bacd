"""The identification pipeline on real PX4 firmware data: two `swarmctl excite` flights of the SIH
quadrotor in PX4 v1.16 SITL (90 s each, PRBS 1.18 N, seeds 1 and 2, mocap-grade v_z), committed as
tests/data/sih_excite_seed{1,2}.csv (the columns `swarmctl identify` reads). Runs without PX4.

SIH's vertical axis from its parameters: drag SIH_KDV / SIH_MASS = 1 /s, 20 N per unit thrust on
1 kg, motor lag 50 ms (20 rad/s) plus ~20-40 ms of delay: v_z / dF_z = 1/((s+1)(0.05 s+1)) e^(-0.04 s)
m/s per N. The shipped configs/models/sih_vz.yaml and its gains were made by exactly this command.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml

from swarm_configs import swarmctl
from swarmctl.config import SHIPPED_CONFIGS

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    out = tmp_path_factory.mktemp("ident") / "sih_vz.yaml"
    proc = swarmctl("identify", str(DATA / "sih_excite_seed1.csv"), "--validate", str(DATA / "sih_excite_seed2.csv"),
                    "--name", "sih_vz", "--out", str(out), "--json", env={"OPENBLAS_NUM_THREADS": "1"},
                    timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout), out


def test_sih_is_identified_as_its_physics_from_closed_loop_flight_data(identified):
    result, _ = identified
    slow, fast = sorted(-p[0] for p in result["poles_rps"])
    assert result["order"] == 2 and result["order_suggested"] == 2
    assert slow == pytest.approx(1.0, rel=0.05)  # SIH_KDV / SIH_MASS
    assert 12.0 < fast < 22.0  # the 50 ms motor lag (20 rad/s), part of the delay folded in
    assert result["dc_gain"] == pytest.approx(1.0, rel=0.05)  # 1 m/s per N on 1 kg with 1 N s/m drag
    assert 0.0 <= result["delay_s"] <= 0.06
    assert result["vaf_validation_pct"] >= 95.0  # the paper: 96 % on its airframe
    assert result["validation_is_separate"] is True


def test_the_shipped_sih_model_and_gains_are_what_the_pipeline_gives(identified, tmp_path):
    _, model_path = identified
    shipped = yaml.safe_load((SHIPPED_CONFIGS / "models" / "sih_vz.yaml").read_text())
    fresh = yaml.safe_load(model_path.read_text())
    for key in ("num", "den"):
        assert fresh[key] == pytest.approx(shipped[key], rel=1e-6), key
    gains_path = tmp_path / "gains.yaml"
    proc = swarmctl("tune", "--model", str(model_path), "--out", str(gains_path), env={"OPENBLAS_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr
    fresh_gains = yaml.safe_load(gains_path.read_text())
    shipped_gains = yaml.safe_load((SHIPPED_CONFIGS / "models" / "sih_vz_gains.yaml").read_text())
    for key in ("kp", "ki", "kd", "tau_f_s"):
        assert fresh_gains[key] == pytest.approx(shipped_gains[key], rel=1e-6), key
    assert shipped_gains["provenance"]["achieved"]["phase_margin_deg"] > 60.0
    assert os.path.basename(shipped_gains["provenance"]["model"]) == "sih_vz.yaml"
