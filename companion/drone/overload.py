"""An overloaded control loop hands the drone to PX4's Hold.

A companion whose CPU is taken (a camera pipeline on the same computer, a SITL rehearsal of more
drones than the laptop can carry) ticks late: its setpoints and its state reach the autopilot
and the neighbours late, and the formation is flown on an old picture (measured: 20 drones on
this project's 2-core machine missed 4.9 % of their deadlines and came within 0.5 m of each
other, though with the SITL then flying setpoints seconds old). A tick more than ``LATE_FACTOR``
periods after the previous one is late: no setpoint for more than three periods. A tick one
period behind (a sample that came late, a busy core) is the jitter of any computer with other
work to do; at 50 Hz it leaves PX4 flying a setpoint 20 ms longer, in which a vehicle at its
acceleration limit strays under a millimetre, and counting it held whole 4- and 10-drone swarms
that flew well (13 of 250 ticks 30–40 ms apart on a busy 2-core machine). When at least
``LATE_FRACTION`` of the ticks due in the last ``WINDOW_S`` were late, the loop is overloaded,
and a drone joining or flying the formation holds once offboard runs (PX4 Hold keeps the
position without the companion; the others see a drone out of formation and hold around it; a
hold queued behind the offboard start would leave PX4 flying the last join setpoint until its
offboard-loss timeout, so the core waits for offboard). It stays held until the operator resumes
(``start``) or lands it: an overload that comes and goes would otherwise fly the swarm in fits.
That start judges the loop afresh (:meth:`LoopWatch.restart`): the late ticks before it, still in
the window, would hold the drone again on its first tick, and another window must pass before
an overload that goes on holds it again.

A single gap longer than the position timeout (``flight.position_timeout_s``) is a **stall**
of the companion itself (SIGSTOP, a swap storm, a frozen VM): every thread of the process
stopped, the autopilot's included, so the newest position sample is as old as the gap though
PX4 streamed all along. The tick after it does not judge the position stale by that sample:
its age counts from the resumption (:func:`stall`), which gives the receive side one position
timeout to catch up — a position that is really lost still fails safe then. A stalled drone
that was joining or flying the formation holds in PX4 Hold, as an overloaded one does: it flew
the gap on its last setpoint. One that was leaving holds, then leaves on by the transit layers
(PX4 left offboard in a stall past its offboard-loss timeout: no failsafe landing in place).
Pure: tick times in, a verdict out.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field

#: A tick more than this many periods after the previous one is late (the benchmark counts its
#: missed deadlines at 1.5 periods, a stricter measure of the loop than this trigger of a hold).
LATE_FACTOR = 3.0
#: The loop is overloaded when this fraction of the ticks due in the window were late…
LATE_FRACTION = 0.05
#: …over this window, s (it must have ticked this long first).
WINDOW_S = 5.0


@dataclass
class LoopWatch:
    """Late ticks of a loop of ``period_s``; see the module docstring."""

    period_s: float
    late: collections.deque[float] = field(default_factory=collections.deque)
    first_s: float | None = None
    last_s: float | None = None
    #: the gap before the newest tick, s
    gap_s: float = 0.0

    def restart(self) -> None:
        """Forget the late ticks so far; the next tick starts a new window."""
        self.late.clear()
        self.first_s = None

    def tick(self, now_s: float) -> str | None:
        """Record a tick at ``now_s``; why the loop is overloaded, or ``None``."""
        self.gap_s = 0.0 if self.last_s is None else now_s - self.last_s
        if self.first_s is None:
            self.first_s = now_s
        if self.last_s is not None and now_s - self.last_s > LATE_FACTOR * self.period_s:
            self.late.append(now_s)
        self.last_s = now_s
        while self.late and self.late[0] <= now_s - WINDOW_S:
            self.late.popleft()
        due = WINDOW_S / self.period_s
        if now_s - self.first_s < WINDOW_S or len(self.late) < LATE_FRACTION * due:
            return None
        return (f"control loop overloaded: {len(self.late)} of the last {due:.0f} ticks late "
                f"(more than {LATE_FACTOR:g} periods apart)")


def stall(gap_s: float, position_timeout_s: float) -> str | None:
    """Why the gap of ``gap_s`` before this tick is a stall (longer than the position
    timeout), or ``None``; see the module docstring."""
    if gap_s <= position_timeout_s:
        return None
    return (f"control loop stalled {gap_s:.2f} s (longer than flight.position_timeout_s = "
            f"{position_timeout_s:g} s)")
