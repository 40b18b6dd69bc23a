"""The control loop's clock: deadline-paced, and phase-locked to the telemetry when it can be.

The loop ticks every ``period_s`` whatever happens (a late or missing sample never stops the
setpoint stream). When position samples arrive at the same rate as the loop — the companion
asks the autopilot for exactly that — the deadlines are slid, a little each tick, to just after
each sample's arrival, so a sample waits at most ``lead_s`` for its setpoint instead of
anything up to a whole period; the control loop also ticks at once when the sample a deadline
waits for arrives (``SAMPLE_WINDOW``), so it usually waits only a thread hop. Pure: times in,
deadlines out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: A sample that arrives within this fraction of a period before a deadline starts the tick
#: at once (``companion.shell.app``'s control loop); one earlier is late for the previous tick.
SAMPLE_WINDOW = 0.5
#: The control loop's lead, as a fraction of a period: its deadlines lie this long after the
#: samples' expected arrival, so a sample that comes a little late (jitter) still starts its
#: own tick instead of finding the tick gone with the previous sample.
SAMPLE_LEAD = 0.25


@dataclass
class TickClock:
    period_s: float
    next_s: float
    lead_s: float = 0.001
    gain: float = 0.2
    lock_tolerance: float = 0.05
    overruns: int = 0
    _last_arrival_s: float | None = field(default=None, repr=False)
    _interval_s: float | None = field(default=None, repr=False)

    @property
    def locked(self) -> bool:
        """Samples come at the loop's rate (within ``lock_tolerance``), so we follow them."""
        i = self._interval_s
        return i is not None and abs(i - self.period_s) <= self.lock_tolerance * self.period_s

    def observe(self, arrival_s: float | None) -> None:
        """Tell the clock when the newest position sample arrived (monotonic s)."""
        if arrival_s is None or arrival_s == self._last_arrival_s:
            return
        if self._last_arrival_s is not None:
            gap = arrival_s - self._last_arrival_s
            if 0.0 < gap < 4.0 * self.period_s:
                self._interval_s = gap if self._interval_s is None else (
                    0.9 * self._interval_s + 0.1 * gap)
        self._last_arrival_s = arrival_s

    def advance(self, now_s: float) -> float:
        """The next deadline after the tick that just ran at ``now_s``."""
        self.next_s += self.period_s
        if self.locked and self._last_arrival_s is not None:
            half = 0.5 * self.period_s
            target = self._last_arrival_s + self.lead_s
            err = (self.next_s - target + half) % self.period_s - half
            limit = 0.25 * self.period_s
            self.next_s -= max(-limit, min(limit, self.gain * err))
        if self.next_s < now_s - self.period_s:  # fell behind by more than a tick: no catch-up
            self.overruns += 1
            self.next_s = now_s
        return self.next_s
