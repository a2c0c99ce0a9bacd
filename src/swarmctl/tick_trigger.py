"""When a data-driven agent ticks (``tick_on: data``, docs/architecture.md "The tick").

A clock-driven agent ticks every ``1 / loop_rate_hz``; its input (the vehicle's velocity sample,
the in-neighbour's state) is then on average half a period old when the tick reads it, and a
follower's setpoint is a leader's tick wait, a relay and its own tick wait behind the leader's
sample. A data-driven agent ticks when its input arrives instead. PX4 streams its position
estimate from a 250 Hz loop, so a 100 Hz stream arrives 8 or 12 ms apart (measured on PX4 v1.16
SIH, docs/performance.md): the tick follows that input, within the bounds of
:class:`DataTickTrigger`, and the laws integrate over the interval it set.

Pure: times are plain floats in seconds (monotonic), the caller waits.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DataTickTrigger"]


@dataclass
class DataTickTrigger:
    """The next tick of a data-driven agent.

    A tick runs when new input has arrived and at least ``min_gap`` periods have passed since a
    tick that had new input (input faster than the rate is not followed tick by tick: ticks then
    come ``min_gap`` periods apart, which is why the agent asks for its stream at the loop rate),
    or at once after a tick that had none; and without new input ``max_gap`` periods after a tick that had
    input, then every period (a silent input leaves the agent ticking at its rate, so its
    failsafes see the silence as they would with the clock).

    Attributes
    ----------
    period_s : float
        ``1 / loop_rate_hz`` [s].
    min_gap : float
        Shortest interval after a tick with input, in periods.
    max_gap : float
        Longest wait for input after a tick with input, in periods.
    starved : bool
        The last tick ran without new input.
    """

    period_s: float
    min_gap: float = 0.75
    max_gap: float = 1.5
    starved: bool = False

    def next_wake(self, now_s: float, last_tick_s: float, input_new: bool) -> float | None:
        """Decide at ``now_s`` [s] about the tick after the one at ``last_tick_s`` [s].

        Parameters
        ----------
        now_s : float
            Now [s, monotonic].
        last_tick_s : float
            When the last tick ran [s, monotonic].
        input_new : bool
            Whether the input changed since that tick read it.

        Returns
        -------
        float or None
            None: tick now (and :attr:`starved` says whether without new input). Otherwise the time
            [s] to decide again at, unless input arrives before.
        """
        earliest = last_tick_s + (0.0 if self.starved else self.min_gap * self.period_s)
        latest = last_tick_s + (1.0 if self.starved else self.max_gap) * self.period_s
        if input_new:
            if now_s >= earliest:
                self.starved = False
                return None
            return earliest
        if now_s >= latest:
            self.starved = True
            return None
        return latest
