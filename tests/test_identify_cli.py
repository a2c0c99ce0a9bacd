"""`swarmctl identify` end to end: the CLI as a subprocess on fabricated excitation logs."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from ident_support import SIH, closed_loop, write_excite_csv, write_sitl_ulog
from swarmctl.ident.excitation import design_prbs
from swarmctl.tune import load_model


def swarmctl(*args: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarmctl.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Excitation flights of the SIH-like plant: 92 s to identify, 62 s to validate (2 s of hover each)."""
    d = tmp_path_factory.mktemp("logs")
    num, den, delay, gains = SIH
    est = closed_loop(num, den, delay, gains, design_prbs(1.0, 92.0, band_rps=30.0, seed=21), 92.0, 0.01, 21)
    val = closed_loop(num, den, delay, gains, design_prbs(1.0, 62.0, band_rps=30.0, seed=22), 62.0, 0.01, 22)
    return {"est": write_excite_csv(d / "leader.csv", est), "val": write_excite_csv(d / "leader_val.csv", val),
            "ulog": write_sitl_ulog(d / "sitl.ulg", est), "dir": d}


def test_identify_writes_a_model_tune_reads(logs, tmp_path):
    out, plots = tmp_path / "sih_vz.yaml", tmp_path / "plots"
    p = swarmctl("identify", str(logs["est"]), "--validate", str(logs["val"]), "--json", "--out", str(out),
                 "--plots", str(plots), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["order"] == 2 and s["order_suggested"] == 2
    assert s["delay_s"] == pytest.approx(0.04) and s["delay_samples"] == 2
    assert s["vaf_validation_pct"] >= 95.0 and s["validation_is_separate"]
    assert np.sort([re for re, _ in s["poles_rps"]]) == pytest.approx([-20.0, -1.0], rel=0.05)
    assert s["dc_gain"] == pytest.approx(1.0, rel=0.05)
    assert "delay: scanning" in p.stderr  # progress on stderr, JSON alone on stdout
    model = load_model(out)  # the tune reader accepts it
    assert model["num"] == pytest.approx(s["num"]) and model["delay_s"] == pytest.approx(0.04)
    prov = yaml.safe_load(out.read_text())["provenance"]
    assert (prov["past"], prov["future"], prov["order"]) == (30, 30, 2)
    assert prov["vaf_validation_pct"] == pytest.approx(s["vaf_validation_pct"]) and len(prov["log_sha256"]) == 64
    for stem in ("data", "singular_values", "validation", "bode"):
        assert (plots / f"{stem}.png").read_bytes()[:4] == b"\x89PNG"
        assert b"<svg" in (plots / f"{stem}.svg").read_bytes()[:400]
    t = swarmctl("tune", "--model", str(out), "--no-write", "--json", cwd=tmp_path)
    assert t.returncode == 0, t.stderr
    assert json.loads(t.stdout)["phase_margin_deg"] > 60.0


def test_held_out_validation_and_text_report(logs, tmp_path):
    p = swarmctl("identify", str(logs["est"]), "--order", "2", "--no-write", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "held-out last 30 %" in p.stdout and "imposed" not in p.stdout.split("order")[1].split("\n")[0]
    assert "G_vz(s) = e^{-0.04 s}" in p.stdout and "VAF" in p.stdout
    assert not list(tmp_path.glob("*.yaml"))


def test_identify_from_a_ulog(logs, tmp_path):
    p = swarmctl("identify", str(logs["ulog"]), "--json", "--no-write", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert any("vehicle_local_position_groundtruth" in n for n in s["notes"])
    assert s["delay_samples"] == 2 and s["dc_gain"] == pytest.approx(1.0, rel=0.05)
    assert s["delay_scan"]["samples"][0] == -1 and s["input_advance_s"] == 0.0  # tried, not taken
    assert s["frequency_response"]["instrument"] == "none"


def test_a_late_stamped_ulog_reports_its_input_advance(tmp_path):
    """A ULog whose thrust is stamped by PX4's logger 0-20 ms after it began to act (ident_support.
    px4_logged_loop): the report names the advance, the model file keeps it apart from the delay,
    and --max-advance-s 0 gives the old scan (delays only)."""
    from ident_support import px4_logged_loop

    rec = px4_logged_loop((20.0,), (1.0, 21.0, 20.0), SIH[3], design_prbs(1.18, 90.0, band_rps=20.0, seed=1), 90.0, 1)
    ulog, out = write_sitl_ulog(tmp_path / "late.ulg", rec, truth_offset_us=0), tmp_path / "late_vz.yaml"
    p = swarmctl("identify", str(ulog), "--out", str(out), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "input advanced 0.02 s = 1 samples" in p.stdout
    assert "+ 1 for the sub-sample lead an input advance leaves" in p.stdout
    assert "-1:1.000" in p.stdout  # the scan's table shows the advance as shift -1
    prov = yaml.safe_load(out.read_text())["provenance"]
    assert (prov["input_advance_samples"], prov["input_advance_s"], prov["delay_s"]) == (1, pytest.approx(0.02), 0.0)
    assert load_model(out)["delay_s"] == 0.0
    old = swarmctl("identify", str(ulog), "--max-advance-s", "0", "--json", "--no-write", cwd=tmp_path)
    assert old.returncode == 0, old.stderr
    s = json.loads(old.stdout)
    assert s["input_advance_s"] == 0.0 and s["delay_scan"]["samples"][0] == 0
    bad = swarmctl("identify", str(ulog), "--max-advance-s", "-0.02", cwd=tmp_path)
    assert bad.returncode == 2 and "--max-advance-s must be >= 0" in bad.stderr


@pytest.mark.parametrize(("text", "column"), [
    ("t_s,mode,u_n\n1,excite,0.1\n", "vz_mps"),
    ("t_s,mode,vz_mps,u_n\n1,excite,0.1,oops\n", "u_n"),
])
def test_bad_log_exits_2_naming_file_and_column(tmp_path, text, column):
    bad = tmp_path / "bad.csv"
    bad.write_text(text)
    p = swarmctl("identify", str(bad), cwd=tmp_path)
    assert p.returncode == 2
    assert "bad.csv" in p.stderr and f"'{column}'" in p.stderr
    assert "Traceback" not in p.stderr


def test_missing_file_and_bad_options_exit_2(logs, tmp_path):
    p = swarmctl("identify", str(tmp_path / "nope.csv"), cwd=tmp_path)
    assert p.returncode == 2 and "nope.csv" in p.stderr and "Traceback" not in p.stderr
    p = swarmctl("identify", str(logs["est"]), "--future", "40", cwd=tmp_path)
    assert p.returncode == 2 and "--future" in p.stderr
    p = swarmctl("identify", str(logs["est"]), "--t-end", "3.0", cwd=tmp_path)
    assert p.returncode == 2 and "identification failed" in p.stderr and "too few" in p.stderr
