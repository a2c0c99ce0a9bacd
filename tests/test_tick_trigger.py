"""The data-driven tick's schedule (swarmctl.tick_trigger), in simulated time."""

from __future__ import annotations

import itertools

import pytest

from swarmctl.tick_trigger import DataTickTrigger

PERIOD_S = 0.01  # 100 Hz


def tick_times(arrivals_s: list[float], until_s: float, period_s: float = PERIOD_S) -> list[float]:
    """Run the trigger as the agent's loop does: a tick at 0, then wait for input or the wake time.
    Input arriving at ``arrivals_s`` wakes the loop at once; a tick consumes all input so far."""
    trig = DataTickTrigger(period_s)
    ticks, seen, last = [0.0], 0, 0.0
    now = 0.0
    pending = sorted(a for a in arrivals_s if a > 0.0)
    while now <= until_s:
        new = any(a <= now for a in pending[seen:])
        wake = trig.next_wake(now, last, new)
        if wake is None:
            ticks.append(now)
            last = now
            seen = sum(1 for a in pending if a <= now)
            continue
        nxt = [a for a in pending[seen:] if a > now]
        now = min([wake, *nxt[:1]])
    return ticks


def test_input_at_the_rate_is_followed_tick_for_tick_even_when_px4_quantizes_it():
    # PX4 SIH's 100 Hz stream: 8 and 12 ms apart (its estimator runs at 250 Hz)
    arrivals, t = [], 0.0
    for k in range(100):
        t += 0.008 if k % 2 else 0.012
        arrivals.append(round(t, 6))
    ticks = tick_times(arrivals, arrivals[-1])
    assert ticks[1:] == arrivals  # every sample starts a tick, with no latency


def test_input_faster_than_the_rate_is_not_followed_sample_by_sample():
    arrivals = [round(0.004 * k, 6) for k in range(1, 251)]  # 250 Hz for a 100 Hz loop
    ticks = tick_times(arrivals, 1.0)
    gaps = [b - a for a, b in itertools.pairwise(ticks)]
    # a sample inside the minimum gap waits for its end: ticks 7.5 ms apart, never closer, each on
    # a sample at most 3.5 ms old (the agent asks PX4 for its stream at the loop rate)
    assert gaps and all(g == pytest.approx(0.75 * PERIOD_S) for g in gaps)


def test_silent_input_still_ticks_first_after_1_5_periods_then_every_period():
    ticks = tick_times([0.010, 0.020], 0.1)
    assert ticks[:3] == [0.0, 0.010, 0.020]
    assert ticks[3] == pytest.approx(0.035)  # 1.5 periods after the last tick that had input
    gaps = [b - a for a, b in itertools.pairwise(ticks[3:])]
    assert gaps and all(g == pytest.approx(PERIOD_S) for g in gaps)


def test_input_that_returns_after_a_starved_tick_ticks_at_once():
    ticks = tick_times([0.010, 0.030], 0.05)
    # 0.025 (1.5 periods after 0.010) without input, then the sample at 0.030 at once, 5 ms later
    # (a sample is never left waiting for the min gap after a tick that had none)
    assert ticks[:4] == [0.0, 0.010, pytest.approx(0.025), 0.030]


def test_a_sample_just_inside_the_minimum_gap_waits_for_it_and_one_just_outside_does_not():
    trig = DataTickTrigger(PERIOD_S)
    assert trig.next_wake(0.0074, 0.0, input_new=True) == pytest.approx(0.0075)
    assert trig.next_wake(0.0075, 0.0, input_new=True) is None
    assert not trig.starved
    trig = DataTickTrigger(PERIOD_S)
    assert trig.next_wake(0.0149, 0.0, input_new=False) == pytest.approx(0.015)
    assert trig.next_wake(0.0150, 0.0, input_new=False) is None
    assert trig.starved
    assert trig.next_wake(0.0001, 0.0, input_new=True) is None  # starved: at once
    assert not trig.starved
