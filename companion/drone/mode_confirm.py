"""The autopilot modes the flight states want (land, hold, return): retried until the autopilot
is seen in them, and the stop sent while a stream that ended in the air still has PX4 in
offboard."""

from __future__ import annotations

import math

from companion.drone.observation import Observation, Setpoint
from companion.drone.setpoints import ZERO
from companion.flight.machine import AIRBORNE, STREAMING, Action, State

#: What each state wants the autopilot to do, and the flight mode that shows it is done.
WANTED_MODE = {State.LANDING: Action.LAND, State.FAILSAFE: Action.LAND,
               State.HOLDING: Action.HOLD, State.RETURNING: Action.RETURN}
MODE_OF = {Action.LAND: "LAND", Action.HOLD: "HOLD", Action.RETURN: "RETURN_TO_LAUNCH"}
#: An unconfirmed mode command is sent again after this long.
MODE_RETRY_S = 2.0
#: Out of the streaming states in the air (hold, land, failsafe, return) while the autopilot is
#: still in offboard — its mode command on the way — a stop goes out, not nothing: PX4 would fly
#: the last setpoint until COM_OF_LOSS_T, and at cruise the last acceleration is about zero, so
#: on at cruise speed (0.55 m and 0.13 m with 30 drones, measured). Only this long after the
#: stream ended, so that PX4's own offboard-loss action still follows if no mode gets through.
STOP_STREAM_S = 3.0
STOP = Setpoint("velocity", ZERO, ZERO, ZERO)


class ModeConfirm:
    """When a mode was last commanded, and whether the autopilot was seen in it."""

    def __init__(self) -> None:
        self.commanded_s = -math.inf  # when LAND/HOLD/RETURN was last commanded
        self.confirmed = False

    def commanded(self, now_s: float) -> None:
        self.commanded_s = now_s

    def check(self, obs: Observation, state: State, notes: list[str]) -> Action | None:
        """A failsafe, land, hold or return is retried until the autopilot is seen in its mode
        (or disarmed: it refuses them then): a command lost with the link is sent again.
        Disarmed is enough: at touchdown the in-air flag can lag the disarm by a second.
        Returns the action to send again, if any."""
        want = WANTED_MODE.get(state)
        st = obs.status
        if want is None or not st.connected or not st.armed:  # disarmed: nothing left to do
            self.confirmed = False
            return None
        if st.flight_mode == MODE_OF[want]:
            if not self.confirmed:
                self.confirmed = True
                notes.append(f"autopilot in {st.flight_mode}, as commanded")
            return None
        self.confirmed = False
        if obs.now_s - self.commanded_s >= MODE_RETRY_S:
            notes.append(f"{want.value} not confirmed (autopilot in {st.flight_mode}): "
                         "sending it again")
            self.commanded_s = obs.now_s
            return want
        return None


def stop_setpoint(obs: Observation, state: State, entered_s: float) -> Setpoint | None:
    """:data:`STOP` while the stream has ended in the air and PX4 is still in offboard."""
    if (state in AIRBORNE and state not in STREAMING
            and obs.status.flight_mode == "OFFBOARD"
            and obs.now_s - entered_s <= STOP_STREAM_S):
        return STOP
    return None
