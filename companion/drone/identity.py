"""Who may fly as this drone, and when: two companions announcing one id (the newcomer refuses
to fly, the other flies on), whether the others hear it (their roster entries list whom they
hear: a drone they do not hear is invisible to their holds and guard), and the start gate
(listened to the swarm long enough, heard by every live drone, and enough of it live:
``swarm.min_members``)."""

from __future__ import annotations

from companion.config.schema import SwarmConfig
from companion.drone import ring_view
from companion.drone.announce import ROSTER_PERIOD_S
from companion.drone.observation import Observation
from companion.flight.machine import AIRBORNE, Input, State

#: A duplicate of my id heard within this long (local arrival) counts.
DUPLICATE_FRESH_S = 3.0
#: The newcomer of two drones with one id stays this long (on the ground, announcing itself)
#: before it exits, so that the other one hears it too.
DUPLICATE_LINGER_S = 4 * ROSTER_PERIOD_S
#: A drone takes off only after listening this long: three roster periods, time enough to
#: hear another process that already announces its id.
LISTEN_BEFORE_START_S = 3 * ROSTER_PERIOD_S
#: Live drones whose roster entries have not listed this one for this long are said not to
#: hear it (their first entries may predate its liveliness reaching them).
UNHEARD_NOTE_S = 4 * ROSTER_PERIOD_S


class IdentityWatch:
    """Drone ``drone_id`` of companion process ``instance``: a duplicate of its id, and the
    start gate. Notes go into the ``notes`` each call is given."""

    def __init__(self, cfg: SwarmConfig, drone_id: int, instance: int) -> None:
        self.swarm, self.id, self.instance = cfg.swarm, drone_id, instance
        self.dup_since_s: float | None = None  # when this drone found it is the newcomer
        self._dup_warned = False
        self._waiting_note = False
        self._deaf_since_s: float | None = None
        self._deaf_said: frozenset[int] = frozenset()

    def check(self, obs: Observation, state: State, done: bool, uptime_s: float,
              notes: list[str]) -> Input | None:
        """Another process announcing my id: :data:`Input.DUPLICATE_ID` when this newcomer must
        go now (announced long enough, or arming), else None. Also says when live drones do
        not hear this one (:meth:`hearing`)."""
        self.hearing(obs, notes)
        if (self.dup_since_s is not None and not done
                and obs.now_s - self.dup_since_s >= DUPLICATE_LINGER_S):
            return Input.DUPLICATE_ID  # announced long enough: go
        dup = obs.link.duplicate
        if dup is None or obs.now_s - dup.rx_mono_s > DUPLICATE_FRESH_S:
            return None
        other = dup.state
        other_up = other.flight_state in ring_view.AIRBORNE_CODES
        newcomer = state not in AIRBORNE and (
            other_up or (other.uptime_s, other.instance) > (uptime_s, self.instance))
        if newcomer and state is State.ARMING:
            return Input.DUPLICATE_ID  # land at once
        if newcomer and self.dup_since_s is None:
            self.dup_since_s = obs.now_s  # stay on the ground a moment, so the other hears us
            notes.append(f"identity: another companion already flies as drone {self.id} "
                         f"(instance {other.instance:08x}, {other.uptime_s:.0f} s up, state "
                         f"{_label(other.flight_state)}): refusing to fly with this id")
        elif not self._dup_warned:
            self._dup_warned = True
            notes.append(f"identity: a second companion (instance {other.instance:08x}) "
                         f"announces drone {self.id}; it is the newcomer and must stop")
        return None

    def listening(self, now_s: float, started_s: float | None) -> bool:
        """Still listening for another companion of this id (nothing may touch the vehicle
        yet): ticking (since ``started_s``) for less than :data:`LISTEN_BEFORE_START_S`, or not
        yet, and none heard so far."""
        return self.dup_since_s is None and (
            started_s is None or now_s - started_s < LISTEN_BEFORE_START_S)

    def hearing(self, obs: Observation, notes: list[str]) -> None:
        """Say once when live drones have not heard this one for :data:`UNHEARD_NOTE_S` (it
        hears them, they do not hear it), and once when they all do again."""
        deaf = obs.link.deaf_to(self.id)
        if not deaf:
            self._deaf_since_s = None
            if self._deaf_said:
                notes.append(f"swarm link: drone {self.id} is heard by every live drone again")
                self._deaf_said = frozenset()
            return
        if self._deaf_since_s is None:
            self._deaf_since_s = obs.now_s
        if obs.now_s - self._deaf_since_s >= UNHEARD_NOTE_S and deaf != self._deaf_said:
            self._deaf_said = deaf
            notes.append(f"swarm link: drone {self.id} hears drones {sorted(obs.link.live)} but "
                         f"is not heard by {sorted(deaf)}: {unheard_why(self.id)}")

    def may_start(self, obs: Observation, uptime_s: float, notes: list[str],
                  quiet: bool = False) -> bool:
        """May take off: listened to the swarm long enough to hear a duplicate of its id
        (:data:`LISTEN_BEFORE_START_S`), heard by every live drone (each one's roster entry
        lists it), and enough of it is live (``swarm.min_members``)."""
        if self.dup_since_s is not None:
            if not quiet:
                notes.append("start refused: another companion flies as this drone")
            return False
        if uptime_s < LISTEN_BEFORE_START_S:
            if not quiet:
                notes.append(f"start refused: started {uptime_s:.1f} s ago, "
                             f"listening to the swarm for {LISTEN_BEFORE_START_S:g} s first")
            return False
        deaf = obs.link.deaf_to(self.id)
        if deaf:
            if not (quiet and self._waiting_note):
                notes.append(f"{'waiting' if quiet else 'start refused'}: not heard by drones "
                             f"{sorted(deaf)}: {unheard_why(self.id)}")
                self._waiting_note = quiet
            return False
        sw = self.swarm
        expected = set(sw.drones) if sw.drones else None
        seen = obs.link.live if expected is None else obs.link.live & expected
        if len(seen | {self.id}) >= sw.members_needed():
            self._waiting_note = False
            return True
        if not (quiet and self._waiting_note):
            missing = sorted(expected - seen - {self.id}) if expected else []
            notes.append(f"{'waiting' if quiet else 'start refused'}: sees "
                         f"{len(seen | {self.id})} of {sw.members_needed()} drones needed "
                         f"(swarm.min_members)" + (f", missing {missing}" if missing else ""))
            self._waiting_note = quiet
        return False


def unheard_why(drone_id: int) -> str:
    """What keeps drone ``drone_id``'s messages from drones it hears, in a clause."""
    return (f"their roster entries do not list drone {drone_id} (its liveliness and state do not "
            f"reach them: a certificate that is not drone-{drone_id}'s, or a swarm.drones "
            "without it on their side)")


def _label(code: int) -> str:
    try:
        return State(code).label
    except ValueError:
        return f"?{code}"
