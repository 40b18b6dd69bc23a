"""The swarm's clock: what the drones' wall clocks agree on, without trusting any one of them.

Nothing in flight depends on wall clocks agreeing (ages go by local arrival time,
:mod:`companion.drone.ring_view`), but two things want a common time: flight logs of several
drones, analysed together, and a warning when this drone's clock is far off. Every roster
entry carries its sender's UNIX time; its offset to this drone is that time minus the local
UNIX time at arrival (plus the network delay, a few ms). Each peer's offset is remembered (a
clock does not drift by much in a flight), so drones that land and leave do not move it. The
swarm's clock is this drone's clock plus the **median** of the remembered offsets and its own
(0): the majority's clock wins, one drone a minute off moves it by nothing, and two drones meet
in the middle — the same way on both, so their logs line up. Small changes of the estimate
(network jitter) are slewed at :data:`MAX_STEP_S` per tick; a change beyond :data:`JUMP_S` (the
first drones heard, a new majority as drones join) is taken at once, so the log's time can step
then. Alone, a drone logs its own clock. It warns only where there is a majority to be off
from (at least two others heard).
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field

from companion.link.swarm.store import Received

#: Warn when this drone's clock is this far from the swarm's.
WARN_OFFSET_S = 1.0
#: The swarm clock slews towards a new estimate at most this much a tick ...
MAX_STEP_S = 0.01
#: ... unless the estimate moved by more than this (a new majority): then it is taken at once.
JUMP_S = 0.5
#: A peer's remembered offset follows its new measurements with this weight (jitter filter).
SMOOTHING = 0.2


@dataclass
class SwarmClock:
    offset_s: float | None = None
    warned: bool = False
    peers: dict[int, float] = field(default_factory=dict)
    #: each peer's message folded in last (its arrival time): one measurement is folded once
    folded: dict[int, float] = field(default_factory=dict)
    target_s: float = 0.0

    def update(self, others: dict[int, Received], now_s: float, unix_s: float) -> str | None:
        """Fold in this tick's news; a note when this drone's clock is (no longer) far off."""
        unix_minus_mono = unix_s - now_s
        news = False
        for i, rx in others.items():
            if self.folded.get(i) == rx.rx_mono_s:
                continue
            self.folded[i], news = rx.rx_mono_s, True
            measured = rx.state.time_s - (rx.rx_mono_s + unix_minus_mono)
            old = self.peers.get(i)
            self.peers[i] = measured if old is None or abs(measured - old) > JUMP_S else (
                old + SMOOTHING * (measured - old))
        if not self.peers:
            return None
        if news:
            self.target_s = statistics.median([0.0, *self.peers.values()])
        target = self.target_s
        if self.offset_s is None or abs(target - self.offset_s) > JUMP_S:
            self.offset_s = target  # first heard, or a new majority: take it at once
        else:
            self.offset_s += max(-MAX_STEP_S, min(MAX_STEP_S, target - self.offset_s))
        far = abs(self.offset_s) > WARN_OFFSET_S and len(self.peers) >= 2
        if far == self.warned:
            return None
        self.warned = far
        if far:
            return (f"clock: this drone's wall clock is {-self.offset_s:+.1f} s off the "
                    "swarm's (flight unaffected; logs use the swarm's clock)")
        return "clock: back within a second of the swarm's"

    def swarm_unix_s(self, unix_s: float) -> float:
        """``unix_s`` (this drone's wall clock) on the swarm's clock."""
        return unix_s + (self.offset_s or 0.0)
