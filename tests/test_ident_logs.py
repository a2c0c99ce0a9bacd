"""Readers: swarmctl tick logs (with or without exc_n) and PX4 ULog files; errors name file and column.

The ULog path is tested on files generated here with a minimal ULog writer (tests/ident_support.py)
and parsed by the real pyulog: no third-party sample is committed.  PX4/pyulog's
``test/sample_log_small.ulg`` (a real PX4 log, 0.9 MB, 6.5 s, thrust at 10 Hz) was read with the
same code when this was written; it is too short to identify from (docs/identification.md).
"""

from __future__ import annotations

import numpy as np
import pytest

from ident_support import SIH, closed_loop, write_excite_csv, write_sitl_ulog, write_ulog
from swarmctl.ident.excitation import design_prbs
from swarmctl.ident.logs import LogError, crop, logging_interval_s, read_flight_csv, read_series, read_ulog


@pytest.fixture(scope="module")
def rec():
    num, den, delay, gains = SIH
    return closed_loop(num, den, delay, gains, design_prbs(1.0, 12.0, band_rps=30.0, seed=1), 12.0, 0.01, 1)


def test_csv_excite_rows_and_columns(tmp_path, rec):
    s = read_flight_csv(write_excite_csv(tmp_path / "leader.csv", rec))
    assert s.t_s.size == 500  # 12 s at 50 Hz minus 2 s of 'ready'
    assert s.t_s[0] == pytest.approx(2.0, abs=1e-3)  # from the first row of the file
    assert s.u_n == pytest.approx(rec.u_n[100:], rel=1e-5, abs=1e-6)
    assert s.exc_n == pytest.approx(rec.exc_n[100:])
    assert "rows with mode 'excite': 500 of 600" in s.notes
    assert read_flight_csv(tmp_path / "leader.csv", mode="all").t_s.size == 600


def test_csv_without_exc_n_still_reads(tmp_path, rec):
    s = read_flight_csv(write_excite_csv(tmp_path / "old.csv", rec, exc_column=False))
    assert s.exc_n is None and any("no 'exc_n' column" in n for n in s.notes)


@pytest.mark.parametrize(("text", "expected"), [
    ("t_s,mode,u_n\n1,excite,0.1\n", "missing column 'vz_mps'"),
    ("t_s,mode,u_n,vz_mps\n1,excite,abc,0.1\n2,excite,0.2,0.1\n", "column 'u_n'"),
    ("t_s,mode,u_n,vz_mps\n1,climb,0.1,0.1\n2,land,0.2,0.1\n",
     "no rows with mode 'excite' in column 'mode' (found: climb, land)"),
    ("t_s,mode,u_n,vz_mps\n2,excite,0.1,0.1\n1,excite,0.2,0.1\n", "column 't_s' must increase"),
    ("", "empty file"),
])
def test_csv_errors_name_file_and_column(tmp_path, text, expected):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(LogError) as err:
        read_flight_csv(path)
    assert str(path) in str(err.value) and expected in str(err.value)


def test_missing_file(tmp_path):
    with pytest.raises(LogError, match="cannot read"):
        read_series(tmp_path / "nope.csv")


def test_ulog_ground_truth_thrust_and_offboard_window(tmp_path, rec):
    path = write_sitl_ulog(tmp_path / "sitl.ulg", rec, mass_kg=1.0, hover_thrust=0.49)
    s = read_ulog(path)
    assert "output vehicle_local_position_groundtruth.vz (600 samples)" in s.notes
    assert "mass SIH_MASS = 1 kg" in s.notes and "hover thrust MPC_THR_HOVER = 0.49" in s.notes
    assert s.t_s.size == 500  # offboard from 2 s on
    assert s.u_n == pytest.approx(rec.u_n[100:], abs=1e-5)  # dF_z = m g (1 - T/T_h)
    assert s.vz_mps == pytest.approx(rec.vz_mps, abs=1e-6) and s.exc_n is None
    est = read_ulog(path, velocity="estimate", window="all", mass_kg=2.0, hover_thrust=0.49)
    assert est.vz_mps == pytest.approx(rec.vz_mps + 0.05, abs=1e-6) and est.t_s.size == 600
    assert est.u_n == pytest.approx(2.0 * rec.u_n, abs=1e-4)
    assert crop(s, 4.0, 6.0).t_s.size == pytest.approx(100, abs=1)


def test_ulog_thrust_may_be_stamped_one_logging_interval_late(tmp_path, rec):
    """vehicle_thrust_setpoint is republished every controller cycle and logged once per interval:
    the reader says its input may be stamped up to that interval late; the resampled record and a
    crop keep it; a swarmctl CSV (stamped when sent) and the attitude-setpoint fallback (stamped when
    published) say 0."""
    from swarmctl.ident.dataset import resample

    s = read_ulog(write_sitl_ulog(tmp_path / "sitl.ulg", rec))
    assert s.input_late_max_s == pytest.approx(0.02, abs=1e-9)
    assert any("logged every 20 ms" in n for n in s.notes)
    assert crop(s, 4.0, 6.0).input_late_max_s == s.input_late_max_s
    assert resample(s).input_late_max_s == s.input_late_max_s
    assert read_flight_csv(write_excite_csv(tmp_path / "leader.csv", rec)).input_late_max_s == 0.0
    t = [1_000_000 + 20_000 * k for k in range(50)]
    topics = {"vehicle_local_position": ([("uint64_t", "timestamp"), ("float", "vz")], [(x, 0.1) for x in t]),
              "vehicle_attitude_setpoint": ([("uint64_t", "timestamp"), ("float[3]", "thrust_body")],
                                            [(x, 0.0, 0.0, -0.5) for x in t])}
    old = read_ulog(write_ulog(tmp_path / "old.ulg", topics, {"MPC_THR_HOVER": 0.5}), mass_kg=1.0, window="all")
    assert old.input_late_max_s == 0.0


def test_logging_interval_is_the_median_step_between_distinct_stamps():
    assert logging_interval_s([0.0, 0.02, 0.02, 0.04, 0.1]) == pytest.approx(0.02)
    assert logging_interval_s([1.0]) == 0.0


def test_ulog_attitude_setpoint_fallback_and_errors(tmp_path):
    t = [1_000_000 + 20_000 * k for k in range(50)]
    topics = {"vehicle_local_position": ([("uint64_t", "timestamp"), ("float", "vz")], [(x, 0.1) for x in t]),
              "vehicle_attitude_setpoint": ([("uint64_t", "timestamp"), ("float[3]", "thrust_body")],
                                            [(x, 0.0, 0.0, -0.5) for x in t])}
    path = write_ulog(tmp_path / "old.ulg", topics, {"MPC_THR_HOVER": 0.5})
    with pytest.raises(LogError, match=r"--mass-kg"):
        read_ulog(path, window="all")
    with pytest.raises(LogError, match="vehicle_status"):
        read_ulog(path, mass_kg=1.0)
    with pytest.raises(LogError, match=r"vehicle_local_position_groundtruth"):
        read_ulog(path, mass_kg=1.0, velocity="groundtruth", window="all")
    s = read_ulog(path, mass_kg=1.0, window="all")
    assert any("vehicle_attitude_setpoint.thrust_body[2]" in n for n in s.notes)
    assert s.u_n == pytest.approx(np.zeros(50), abs=1e-9)  # hover thrust -> dF_z = 0
    bad = tmp_path / "junk.ulg"
    bad.write_bytes(b"not a ulog at all")
    with pytest.raises(LogError, match=r"junk\.ulg"):
        read_ulog(bad, mass_kg=1.0)
