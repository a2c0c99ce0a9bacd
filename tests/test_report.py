"""swarmctl.report: the flight metrics against signals computed by hand.

The sample period is 0.25 s (exact in binary) and the steps are sized so that the settling band
(10 % of the step) is exact too; each case is built so that an off-by-one tick, a band edge counted on
the wrong side or a sign error changes the answer.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarmctl.report import (
    PROFILE_SLACK_S,
    SETTLING_BAND,
    _delay_quantiles,
    _halves,
    _rms,
    flew_whole_profile,
    markdown,
    step_metrics,
)

DT = 0.25


def signal(r: list[float], y: list[float]):
    assert len(r) == len(y)
    return np.arange(len(r)) * DT, np.asarray(y, dtype=float), np.asarray(r, dtype=float)


def test_one_step_overshoot_and_settling_by_hand():
    # step 0 -> 1 at tick 2; |y - 1| > 0.1 at ticks 2 (0.5) and 3 (1.3), inside from tick 4 on:
    # overshoot 30 %, settled at tick 4 = 2 ticks after the step = 0.5 s
    t, y, r = signal([0, 0, 1, 1, 1, 1, 1, 1], [0, 0, 0.5, 1.3, 0.95, 1.05, 1.0, 1.0])
    over, settle, steps = step_metrics(t, y, r)
    assert steps == 1
    assert over == pytest.approx(30.0)
    assert settle == 2 * DT


def test_settling_is_measured_from_the_first_tick_of_the_new_reference():
    # same response, the step one tick later: settling time the same, not one tick more
    t, y, r = signal([0, 0, 0, 1, 1, 1, 1, 1, 1], [0, 0, 0, 0.5, 1.3, 0.95, 1.05, 1.0, 1.0])
    assert step_metrics(t, y, r)[1] == 2 * DT


def test_a_late_excursion_restarts_the_settling_clock():
    # inside at ticks 4-5, out again at tick 6 (1.2), inside from tick 7: settled 5 ticks after the step
    t, y, r = signal([0, 0, 1, 1, 1, 1, 1, 1, 1, 1], [0, 0, 0.5, 1.05, 1.0, 1.0, 1.2, 1.0, 1.0, 1.0])
    over, settle, _ = step_metrics(t, y, r)
    assert settle == 5 * DT and over == pytest.approx(20.0)


def test_the_band_edge_counts_as_settled():
    # a 2.5 step: band exactly 0.25; y = 2.75 is on the edge (inside), the next float above is outside
    assert SETTLING_BAND * 2.5 == 0.25
    on_edge = [0, 0, 2.75, 2.75, 2.75, 2.5]
    t, y, r = signal([0, 0, 2.5, 2.5, 2.5, 2.5], on_edge)
    assert step_metrics(t, y, r)[1] == 0.0  # never outside the band
    past = [0, 0, 2.75, math.nextafter(2.75, 3.0), 2.75, 2.5]
    t, y, r = signal([0, 0, 2.5, 2.5, 2.5, 2.5], past)
    assert step_metrics(t, y, r)[1] == 2 * DT
    assert step_metrics(t, y, r)[0] == pytest.approx(10.0)


def test_a_step_down_overshoots_below_and_an_undershoot_is_no_overshoot():
    # 0 -> -1: y reaching -1.25 overshoots by 25 %; a response stuck at -0.75 (never there) is 0 %
    t, y, r = signal([0, 0, -1, -1, -1, -1], [0, 0, -1.25, -1.0, -1.0, -1.0])
    over, settle, _ = step_metrics(t, y, r)
    assert over == pytest.approx(25.0) and settle == 1 * DT
    t, y, r = signal([0, 0, -1, -1, -1, -1], [0, 0, -0.75, -0.75, -0.75, -0.75])
    over, settle, steps = step_metrics(t, y, r)
    assert over == 0.0 and steps == 1
    assert math.isnan(settle)  # still outside at the end: not settled, not averaged in


def test_the_overshoot_is_relative_to_the_step_not_to_the_level():
    # a square wave +0.5 <-> -0.5 (steps of size 1): 0.1 past each new level is 10 %, whatever the sign
    r = [0.5] * 4 + [-0.5] * 4 + [0.5] * 4
    y = [0.5, 0.5, 0.5, 0.5, -0.2, -0.6, -0.5, -0.5, 0.1, 0.6, 0.5, 0.5]
    over, settle, steps = step_metrics(*signal(r, y))
    assert steps == 2 and over == pytest.approx(10.0)
    assert settle == 1 * DT  # both settle one tick after their step


def test_means_over_steps_and_only_settled_steps_count_for_the_settling_time():
    # step 1 (0 -> 1): 40 %, settles after 1 tick; step 2 (1 -> 0): 20 %, never settles (last sample out)
    r = [0, 1, 1, 1, 1, 0, 0, 0, 0]
    y = [0, 1.4, 1.0, 1.0, 1.0, -0.2, 0.0, 0.0, 0.5]
    over, settle, steps = step_metrics(*signal(r, y))
    assert steps == 2
    assert over == pytest.approx(30.0)
    assert settle == 1 * DT


def test_a_step_with_fewer_than_three_samples_is_not_a_step():
    r3 = [0, 0, 0, 1, 1, 1]
    assert step_metrics(*signal(r3, [0, 0, 0, 1.5, 1.0, 1.0]))[2] == 1  # three samples: counted
    r2 = [0, 0, 0, 0, 1, 1]
    over, settle, steps = step_metrics(*signal(r2, [0, 0, 0, 0, 1.5, 1.0]))
    assert steps == 0 and math.isnan(over) and math.isnan(settle)


def test_a_step_at_the_second_sample_is_measured_from_the_first():
    # the value before the step is r[0], not the last sample of the record (r[-1] wraps around)
    over, settle, steps = step_metrics(*signal([0, 1, 1, 1, 1, 1], [0, 1.2, 1.0, 1.0, 1.0, 1.0]))
    assert steps == 1 and over == pytest.approx(20.0) and settle == 1 * DT


def test_a_skipped_step_does_not_hide_the_next_one():
    # a step lasting two samples (not measured), then a real one
    r = [0, 0, 1, 1, 0, 0, 0, 0]
    y = [0, 0, 0, 0, -0.3, 0, 0, 0]
    over, settle, steps = step_metrics(*signal(r, y))
    assert steps == 1 and over == pytest.approx(30.0) and settle == 1 * DT


def test_settled_on_the_last_sample_counts():
    # outside until the second-to-last sample, inside on the last: settled, after 4 ticks
    t, y, r = signal([0, 0, 1, 1, 1, 1, 1], [0, 0, 0.5, 0.5, 0.5, 0.5, 1.0])
    assert step_metrics(t, y, r)[1] == 4 * DT


def test_a_reference_change_of_exactly_1e9_is_not_an_edge():
    # it would cut the step before it short: the overshoot at ticks 4-6 belongs to the step at tick 1
    r = [-1, 0, 0, 0, 1e-9, 1e-9, 1e-9]
    y = [-1, 0, 0, 0, 0.5, 0, 0]
    over, _, steps = step_metrics(*signal(r, y))
    assert steps == 1 and over == pytest.approx(50.0)


@pytest.mark.filterwarnings("error")  # and no "mean of empty slice" warning on the way
def test_too_short_or_flat_records_have_no_metrics():
    for n in (0, 1, 2):
        over, settle, steps = step_metrics(np.arange(n) * DT, np.zeros(n), np.arange(n, dtype=float))
        assert steps == 0 and math.isnan(over) and math.isnan(settle)
    over, settle, steps = step_metrics(*signal([1.0] * 6, [0, 2, 1, 1, 1, 1]))  # no step at all
    assert steps == 0 and math.isnan(over)
    # a reference change below 1e-9 is noise, not a step
    assert step_metrics(*signal([0, 0, 1e-10, 1e-10, 1e-10, 1e-10], [0] * 6))[2] == 0
    # ... and one above it but below 1e-6 is too small to measure against
    assert step_metrics(*signal([0, 0, 1e-7, 1e-7, 1e-7, 1e-7], [0] * 6))[2] == 0
    assert step_metrics(*signal([0, 0, 1e-6, 1e-6, 1e-6, 1e-6], [0] * 6))[2] == 1  # 1e-6 itself is measured
    assert step_metrics(*signal([0, 0, 1e-5, 1e-5, 1e-5, 1e-5], [0] * 6))[2] == 1


@pytest.mark.filterwarnings("error")
def test_rms_skips_non_finite_samples_and_halves_split_at_mid_time():
    assert _rms(np.array([3.0, -4.0])) == pytest.approx(math.sqrt(12.5))
    assert _rms(np.array([3.0, math.nan, -4.0, math.inf])) == pytest.approx(math.sqrt(12.5))
    assert math.isnan(_rms(np.array([math.nan])))
    # uneven times from t = 10: mid = 10 + (18 - 10) / 2 = 14, a sample exactly at mid is in the second half
    t = np.array([10.0, 12.0, 13.0, 14.0, 18.0])
    e = np.array([1.0, 1.0, 1.0, 3.0, 5.0])
    assert _halves(t, e) == (pytest.approx(1.0), pytest.approx(math.sqrt(17.0)))
    assert _halves(np.array([10.0, 11.0]), np.array([2.0, 4.0])) == (2.0, 4.0)  # two samples: one each
    assert all(math.isnan(v) for v in _halves(np.array([0.0]), np.array([1.0])))


def test_neighbour_delay_quantiles_by_hand_and_in_the_markdown():
    # 101 samples 0, 1, ..., 100 ms: numpy's linear quantiles p50 = 50 ms, p99 = 99 ms exactly
    q = _delay_quantiles(np.arange(101) * 1e-3)
    assert q == {"nb_delay_p50_s": pytest.approx(0.050), "nb_delay_p99_s": pytest.approx(0.099),
                 "nb_delay_max_s": pytest.approx(0.100)}
    assert all(math.isnan(v) for v in _delay_quantiles(np.array([])).values())  # an older log: no column
    summary = {"swarm": "s", "config": "c.yaml", "loop_rate_hz": 50.0, "settling_band": 0.1,
               "profile": {"kind": "square", "amplitude_mps": 0.3, "period_s": 4.0, "duration_s": 24.0},
               "drones": {"leader": {"role": "leader", "law": "pid"},
                          "f1": {"role": "follower", "law": "eq6a", **q}}}
    text = markdown(summary)
    assert "- f1: p50 50 / p99 99 / max 100 ms" in text and "- leader: p50" not in text


# ------------------------------------------------------------------ flew_whole_profile


class _Drone:
    def __init__(self, id_):
        self.id = id_


class _Cfg:
    def __init__(self, duration_s):
        self.drones = [_Drone("leader"), _Drone("f1")]
        self.leader = self.drones[0]
        self.profile = type("P", (), {"duration_s": duration_s})()


def write_log(path, spans):
    """A tick log whose ``profile`` rows span each (start, end) in 0.25 s ticks, other rows 'ready'."""
    lines = ["t_s,mode"]
    t = 0.0
    for start, end in spans:
        while t < start:
            lines.append(f"{t},ready")
            t += DT
        while t <= end:
            lines.append(f"{t},profile")
            t += DT
    lines.append(f"{t},land")
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(("leader_end", "follower_end", "expected"), [
    (10.0 + 20.0 - PROFILE_SLACK_S, 10.0 + 20.0 - 2 * PROFILE_SLACK_S, (True, True)),  # both exactly at the slack
    (10.0 + 20.0 - PROFILE_SLACK_S - DT, 29.0, (False, False)),  # leader one tick short: nobody flew it
    (30.0, 30.0 - PROFILE_SLACK_S - DT, (True, False)),  # follower left one tick too early
    (30.0, 30.0 - PROFILE_SLACK_S, (True, True)),
])
def test_flew_whole_profile_at_the_slack(tmp_path, leader_end, follower_end, expected):
    write_log(tmp_path / "leader.csv", [(10.0, leader_end)])
    write_log(tmp_path / "f1.csv", [(12.0, follower_end)])  # a follower may start late
    flew = flew_whole_profile(tmp_path, _Cfg(duration_s=20.0))
    assert (flew["leader"], flew["f1"]) == expected


def test_no_log_is_not_a_flight(tmp_path):
    write_log(tmp_path / "leader.csv", [(0.0, 30.0)])
    assert flew_whole_profile(tmp_path, _Cfg(duration_s=20.0)) == {"leader": True, "f1": False}
