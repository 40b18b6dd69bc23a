"""Obstacles: drones that are in the air but no longer fly the formation.

A drone that leaves the ring while airborne is still there: its companion died or froze (its
liveliness went away: an **orphan**, flown now by PX4's offboard-loss action, hold or land, at
its last known position), or it is live but holding, returning or in failsafe. The formation
must never fly a lap through it. The rule, from every drone's own picture:

- while any obstacle is known, the **formation holds**: the phase consensus stops (φ̇ = 0) and
  every drone stays at its point of the curve, so nobody moves into the obstacle's slot (the
  separation guard still pushes off anything that comes close, orphans included);
- an orphan is planned by what **its own PX4** does with it (the ``COM_OBL_RC_ACT`` it
  announced: orphan_plan.py): one that PX4 lands (or that falls) is its column down to the
  ground until it must be down, then forgotten, and the formation flies on around the empty
  slot; one that hovers (Hold, and every other action, and an unknown one) is an obstacle
  where it hovers — after ``safety.orphan_timeout_s`` (time to come back) the swarm lands
  around it; an orphan that is live again (it rejoins) is forgotten once its news says
  where its vehicle is (:func:`tells_where`): its liveliness alone does not;
- a **partition** — two or more drones lost within :data:`PARTITION_WINDOW_S` of each other,
  as when the network splits and each side loses the other — may still be flying a formation
  of its own: if it does not heal within the timeout, the swarm lands whatever their PX4s
  would do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.drone.leaving import layer_column
from companion.drone.orphan_plan import down_after_s
from companion.flight.machine import AIRBORNE, State
from companion.link.autopilot.protocol import Vec3
from companion.link.swarm.store import LinkSnapshot, Received
from companion.link.swarm.wire import AP_IN_AIR

#: Drones lost within this long of each other count as one partition.
PARTITION_WINDOW_S = 1.0
#: Lost in these states, a drone is an orphan in the formation's way. Leaving among them: a
#: leaving drone that hears nobody holds where it is (leaving.py's blind leave), and one whose
#: companion died is held or landed there by PX4: the formation keeps clear of it. Not when
#: landing or taking off: those fly
#: over their take-off spot, and PX4 finishes a landing by itself.
ORPHAN_STATES = frozenset(int(s) for s in (State.JOINING, State.FORMATION, State.HOLDING,
                                           State.RETURNING, State.FAILSAFE, State.LEAVING))
#: Live drones in these states are obstacles, not formation members. Leaving among them: it
#: climbs straight up through the curve's altitudes (under a lossy link the land command
#: reaches drones seconds apart; a formation flying on crossed a climb at 0.48 m, measured).
#: And landing: a drone steps aside from a descent from its held point, which a formation
#: flying on carries back under the descent (0.71 m, a leave that timed out and landed where
#: it was, measured).
OBSTACLE_STATES = frozenset(int(s) for s in (State.HOLDING, State.RETURNING, State.FAILSAFE,
                                             State.LEAVING, State.LANDING))
#: Live drones in these states may come straight down where they are (PX4's land): the column
#: below them is in the way too (guard.column_yield_m); so may every orphan whose PX4 lands it
#: (orphan_plan.py).
DESCENDING_STATES = frozenset(int(s) for s in (State.FAILSAFE, State.LANDING))
#: A leaving drone climbs straight up to its transit layer first: the column above it is in
#: the way (guard.column_yield_m's climbs), what lies below it is not.
LEAVING = int(State.LEAVING)
#: A live drone in none of the flying states whose autopilot says it is in the air (a
#: restarted companion whose vehicle kept flying, before it rejoins) is an obstacle too.
FLYING_STATES = frozenset(int(s) for s in AIRBORNE)
#: A companion in these states may not know its vehicle's in-air state yet (just started).
UNSURE_STATES = frozenset(int(s) for s in (State.CONNECTING, State.PREFLIGHT))


#: Drones unheard in the air whose last news came within this long of the newest news of
#: anyone went quiet together: this drone's own link is cut (it is blind), not theirs (a roster
#: entry comes every 0.5 s; under 20 % loss the last may be a few periods old).
QUIET_TOGETHER_S = 3.0
#: An orphan's last known velocity decays with this time constant (PX4's hold or land brakes
#: it): it is pictured at ``p + v·τ·(1 − e^(−Δt/τ))``, Δt since its last news.
ORPHAN_BRAKE_S = 0.5
#: ... and is taken as at most this fast (no report can throw the picture far).
MAX_ORPHAN_SPEED_M_S = 10.0


@dataclass
class Orphan:
    pos_ned_m: Vec3
    lost_s: float  # local monotonic time it was noticed lost
    partition: bool = False
    #: how long after it went quiet its PX4 has it on the ground (None: it may hover on)
    down_after_s: float | None = None
    #: lost while leaving, to this transit layer (0: none yet; None: not leaving): it may climb
    #: on to it, or come down where it is
    leaving_layer: int | None = None
    vel_ned_m_s: Vec3 = (0.0, 0.0, 0.0)  # estimated from its last two reports
    last_news_s: float = 0.0  # local arrival time of its last news

    def position(self, now_s: float) -> Vec3:
        """Where it is pictured now: its last position, carried on by its decaying velocity."""
        k = ORPHAN_BRAKE_S * (1.0 - math.exp(-max(0.0, now_s - self.last_news_s)
                                             / ORPHAN_BRAKE_S))
        p, v = self.pos_ned_m, self.vel_ned_m_s
        return (p[0] + v[0] * k, p[1] + v[1] * k, p[2] + v[2] * k)


@dataclass
class Picture:
    """This tick's obstacles and what to do about them."""

    positions: list[Vec3] = field(default_factory=list)
    #: the ones that may descend where they are (their column below is in the way)
    columns: list[Vec3] = field(default_factory=list)
    #: the ones that may climb straight up from where they are (their column above)
    climbs: list[Vec3] = field(default_factory=list)
    #: the ones unheard that may still fly a formation of their own (silent, or lost in a
    #: partition): they may be leaving.UNHEARD_DRIFT_M from where they are pictured
    unheard: list[Vec3] = field(default_factory=list)
    hold_reason: str | None = None
    #: set once, when an orphan was forgotten that may still be flying: the swarm lands
    land_reason: str | None = None
    #: this drone hears none of the others, and those unheard in the air went quiet together
    #: with the last it heard of anyone: its own link is cut (:data:`QUIET_TOGETHER_S`)
    blind: bool = False
    #: this drone hears at least one other now (its link works)
    hears: bool = True


@dataclass
class ObstacleWatch:
    timeout_s: float
    own_id: int = 0
    #: a live drone in the formation's way with no news for this long is **silent**: its
    #: liveliness has not gone (yet: a partition shows here first, before the lease expires)
    #: but nobody knows where it is, so the formation holds as for an orphan
    #: (``flight.neighbour_timeout_s``: the ring would drop it then; holding instead keeps
    #: two sub-rings from respacing blindly); silent past ``timeout_s``, the swarm lands
    silent_after_s: float = math.inf
    silent_since: dict[int, float] = field(default_factory=dict)
    #: per drone, its two newest reports (position, its own send time), for a velocity
    reports: dict[int, tuple[tuple[Vec3, float], tuple[Vec3, float]]] = field(
        default_factory=dict)
    orphans: dict[int, Orphan] = field(default_factory=dict)
    land_after_timeout: str | None = None
    forgotten: set[int] = field(default_factory=set)  # timed out; ignored until seen again
    #: forgotten orphans that may still hover where they were (their PX4 holds them, a
    #: partition): the swarm lands around them, they stay in its picture until seen again
    hovering: dict[int, Orphan] = field(default_factory=dict)
    #: the curve's top (transit layers start above it: leaving.layer_altitude_m)
    curve_top_m: float = math.nan

    def update(self, link: LinkSnapshot, others: dict[int, Received], now_s: float
               ) -> tuple[Picture, list[str]]:
        self._remember(others, link)
        notes = self._track(link, now_s)
        pic = Picture(land_reason=self.land_after_timeout)
        self.land_after_timeout = None
        self._silent(link, now_s, pic, notes)
        for i, o in sorted(self.orphans.items()):
            at = self._picture(o, now_s, pic)
            if o.leaving_layer is None and o.down_after_s is not None:  # PX4 lands it there
                pic.columns.append(at)
            pic.hold_reason = pic.hold_reason or f"drone {i} lost in the air (an obstacle)"
        for o in self.hovering.values():  # no hold: the swarm is landing around them
            self._picture(o, now_s, pic)
        pic.hears = self._hears_anyone(link, now_s)
        pic.blind = not pic.hears and self._went_quiet_together(link)
        for i, rx in sorted(others.items()):
            if rx.state.flight_state in DESCENDING_STATES:
                pic.columns.append(rx.state.pos_ned_m)
            elif rx.state.flight_state == LEAVING:
                pic.climbs.append(rx.state.pos_ned_m)
            if rx.state.flight_state in OBSTACLE_STATES or (
                    rx.state.flight_state not in FLYING_STATES
                    and rx.state.autopilot_flags & AP_IN_AIR):
                pic.positions.append(rx.state.pos_ned_m)  # also in the guard's picture
                pic.hold_reason = pic.hold_reason or f"drone {i} is out of formation in the air"
        return pic, notes

    def _remember(self, others: dict[int, Received], link: LinkSnapshot) -> None:
        for i, rx in others.items():
            now = (rx.state.pos_ned_m, rx.state.time_s)
            old = self.reports.get(i)
            if old is None:
                self.reports[i] = (now, now)
            elif now[1] > old[1][1]:
                self.reports[i] = (old[1], now)
        for i in [i for i in self.reports if i not in others and i not in link.lost]:
            del self.reports[i]

    def _velocity(self, i: int) -> Vec3:
        """Drone ``i``'s velocity from its two newest reports (zero if unknown)."""
        got = self.reports.get(i)
        if got is None or not got[1][1] - got[0][1] > 0.0:
            return (0.0, 0.0, 0.0)
        (p0, t0), (p1, t1) = got
        v = tuple((b - a) / (t1 - t0) for a, b in zip(p0, p1, strict=True))
        if not all(math.isfinite(x) for x in v):
            return (0.0, 0.0, 0.0)
        n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        k = min(1.0, MAX_ORPHAN_SPEED_M_S / n) if n > 0.0 else 1.0
        return (v[0] * k, v[1] * k, v[2] * k)

    def _silent(self, link: LinkSnapshot, now_s: float, pic: Picture, notes: list[str]) -> None:
        silent = {}
        for i in sorted(link.live - {self.own_id}):
            rx = _newest(link, i)
            if (rx is not None and now_s - rx.rx_mono_s > self.silent_after_s
                    and rx.state.flight_state in ORPHAN_STATES):
                silent[i] = rx
        for i in [i for i in self.silent_since if i not in silent]:
            del self.silent_since[i]
            if i in link.live:  # (not when its lease ran out: then it is lost, an orphan)
                notes.append(f"obstacle: drone {i} heard again")
        for i, rx in silent.items():
            since = self.silent_since.setdefault(i, now_s)
            if since == now_s:
                notes.append(f"obstacle: drone {i} silent for {now_s - rx.rx_mono_s:.1f} s at "
                             f"{_fmt(rx.state.pos_ned_m)}; the formation holds")
            elif now_s - since > self.timeout_s and pic.land_reason is None:
                pic.land_reason = f"drone {i} silent for {self.timeout_s:g} s"
            pic.positions.append(rx.state.pos_ned_m)
            pic.unheard.append(rx.state.pos_ned_m)
            if rx.state.flight_state == LEAVING:  # as for an orphan that was leaving
                self._leaving_path(rx.state.pos_ned_m, rx.state.layer, pic)
            pic.hold_reason = pic.hold_reason or f"drone {i} silent (an obstacle)"

    def _picture(self, o: Orphan, now_s: float, pic: Picture) -> Vec3:
        """Put orphan ``o`` into ``pic`` where it is pictured now (and its leaving path, if it
        was leaving; among the unheard, if lost in a partition); that position."""
        at = o.position(now_s)
        pic.positions.append(at)
        if o.partition:
            pic.unheard.append(at)
        if o.leaving_layer is not None:
            self._leaving_path(at, o.leaving_layer, pic)
        return at

    def _leaving_path(self, at: Vec3, layer: int, pic: Picture) -> None:
        """An unheard leaving drone may climb on to its ``layer`` (it hears what this one does
        not), or come down where it is: the column from its layer's height down to the ground,
        there, is in the way — of the formation (guard.py steps aside from it) and of every
        crossing (leaving.py waits beside it: a crossing flew over such a climb at 0.82 m,
        measured). With no layer known yet: its column below and its climb above."""
        if layer > 0 and math.isfinite(self.curve_top_m):
            pic.columns.append(layer_column(at, layer, self.curve_top_m))
        else:
            pic.columns.append(at)
            pic.climbs.append(at)

    def _went_quiet_together(self, link: LinkSnapshot) -> bool:
        """Whether the last news of a drone unheard in the air (orphan, hovering or silent)
        came within :data:`QUIET_TOGETHER_S` of the newest news of anyone: a cut, not a
        companion that died earlier while the rest, heard, later landed and went away."""
        news = [rx.rx_mono_s for got in (link.roster, link.latest, link.lost)
                for i, rx in got.items() if i != self.own_id]
        if not news:
            return False
        unheard = [o.last_news_s for o in (*self.orphans.values(), *self.hovering.values())]
        unheard += [rx.rx_mono_s for rx in (_newest(link, i) for i in self.silent_since)
                    if rx is not None]
        return any(t >= max(news) - QUIET_TOGETHER_S for t in unheard)

    def _hears_anyone(self, link: LinkSnapshot, now_s: float) -> bool:
        """Whether any other live drone's news arrived within ``silent_after_s``."""
        for i in link.live - {self.own_id}:
            rx = _newest(link, i)
            if rx is not None and now_s - rx.rx_mono_s <= self.silent_after_s:
                return True
        return False

    def _track(self, link: LinkSnapshot, now_s: float) -> list[str]:
        notes: list[str] = []
        self.forgotten &= set(link.lost)  # seen again: a later loss counts anew
        self.hovering = {i: o for i, o in self.hovering.items() if i in self.forgotten}
        fresh = [i for i, rx in link.lost.items() if i not in self.orphans
                 and i not in self.forgotten and rx.state.flight_state in ORPHAN_STATES]
        for i in fresh:
            last = link.lost[i]
            leaving = last.state.flight_state == LEAVING
            self.orphans[i] = Orphan(last.state.pos_ned_m, now_s,
                                     leaving_layer=last.state.layer if leaving else None,
                                     vel_ned_m_s=self._velocity(i), last_news_s=last.rx_mono_s,
                                     down_after_s=down_after_s(last.state))
            notes.append(f"obstacle: drone {i} lost in the air at "
                         f"{_fmt(self.orphans[i].pos_ned_m)}; the formation holds")
        recent = [o for o in self.orphans.values() if now_s - o.lost_s <= PARTITION_WINDOW_S]
        if len(recent) >= 2:
            for o in recent:
                o.partition = True
        for i in list(self.orphans):
            o = self.orphans[i]
            back = (i not in link.lost or i in link.live) and tells_where(_newest(link, i),
                                                                          o.last_news_s)
            landed = (o.down_after_s is not None and not o.partition
                      and now_s - o.last_news_s > o.down_after_s)
            if back:
                del self.orphans[i]
                notes.append(f"obstacle: drone {i} is back")
            elif landed:  # its PX4 has it on the ground by now: fly on as N - 1
                del self.orphans[i]
                self.forgotten.add(i)
                notes.append(f"obstacle: drone {i} must be down by now (its PX4 lands an "
                             "orphan); flying on without it")
            elif now_s - o.lost_s > self.timeout_s and (o.down_after_s is None or o.partition):
                self.orphans.pop(i)
                self.forgotten.add(i)
                self.hovering[i] = o
                notes.append(f"obstacle: drone {i} forgotten after {self.timeout_s:g} s")
                self.land_after_timeout = (
                    "the partition did not heal" if o.partition else
                    f"drone {i} may still hover there (its PX4 holds an orphan)")
        return notes


def tells_where(rx: Received | None, lost_news_s: float) -> bool:
    """Whether news of a drone lost in the air, newer than its last before it was lost
    (``lost_news_s``), says whether its vehicle is in the air: with the in-air flag, or from a
    state its companion enters only once it knows its vehicle (past :data:`UNSURE_STATES`; the
    flying states among them). A restarted companion is live before it knows its vehicle: taking
    it back then, the formation flew on towards the vehicle still hovering where it was lost,
    0.80 m (SITL truth)."""
    if rx is None or rx.rx_mono_s <= lost_news_s:
        return False
    return bool(rx.state.autopilot_flags & AP_IN_AIR) or rx.state.flight_state not in UNSURE_STATES


def _newest(link: LinkSnapshot, i: int) -> Received | None:
    """Drone ``i``'s newest news by arrival: its full-rate state or its roster entry."""
    roster, latest = link.roster.get(i), link.latest.get(i)
    if roster is None or latest is None:
        return latest if roster is None else roster
    return latest if latest.rx_mono_s > roster.rx_mono_s else roster  # (a tie: the roster's)


def _fmt(p: Vec3) -> str:
    return f"({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) m"
