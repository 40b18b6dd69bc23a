"""A stall of the companion process is not a lost position (companion/drone/overload.py): the
tick after a long gap lets the receive side catch up, and a drone in the formation holds in PX4
Hold instead of landing in failsafe."""

from __future__ import annotations

import asyncio

from companion.config.load import parse_config
from companion.drone.overload import stall
from companion.flight.checks import position_stale
from companion.flight.machine import State
from companion.link.autopilot.protocol import PositionSample
from companion.testing.fake_autopilot import FakeAutopilot
from companion.testing.fake_swarm import FakeSwarm

PERIOD_S = 0.02
STALL_S = 0.7
CATCH_UP_S = 0.04  # the receive side's thread takes the samples queued meanwhile


class FrozenProcess:
    """Drone 2's clock, frozen once for ``STALL_S`` as by SIGSTOP: its control loop does not
    tick and its autopilot link takes no sample (PX4 streams on, into the socket's queue);
    after it, the samples flow again ``CATCH_UP_S`` later."""

    def __init__(self, base, autopilot: FakeAutopilot) -> None:
        self.base, self.ap, self.freeze = base, autopilot, False

    def monotonic(self) -> float:
        return self.base.monotonic()

    def unix(self) -> float:
        return self.base.unix()

    async def _catch_up(self) -> None:
        await self.base.sleep(CATCH_UP_S)
        self.ap.samples_on_step = True

    async def sleep(self, seconds: float, wake: asyncio.Future[None] | None = None) -> None:
        if self.freeze and 0.0 < seconds <= 1.5 * PERIOD_S:  # the control loop's wait
            self.freeze, self.ap.samples_on_step = False, False
            await self.base.sleep(seconds + STALL_S)
            self.catching_up = asyncio.ensure_future(self._catch_up())
            return
        await self.base.sleep(seconds, wake)


def test_a_stall_in_formation_holds_in_px4_hold_instead_of_landing():
    cfg = parse_config({"curve": {"type": "circle", "radius_m": 2.0},
                        "limits": {"join_speed_m_s": 2.0}})
    s = FakeSwarm(cfg, 3)
    frozen = FrozenProcess(s.clock, s.drones[2].autopilot)
    s.drones[2].app.clock = frozen

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        frozen.freeze = True
        assert await s.until(lambda: s.drones[2].state is not State.FORMATION, 5.0)
        await s.wait(2.0)
        assert s.drones[2].state is State.HOLDING, s.drones[2].lines[-4:]
        assert s.drones[2].autopilot.mode == "HOLD"
        s.command("start", target=2)
        assert await s.until(lambda: s.all_in(State.FORMATION), 60.0)
        s.command("land")
        assert await s.until(s.all_exited, 60.0)

    s.play(scenario)
    assert s.exit_codes() == [0, 0, 0]
    said = "\n".join(s.drones[2].lines)
    assert "control loop stalled 0.7" in said and "holding (PX4 Hold)" in said, said
    assert "position_lost" not in said and "failsafe" not in said


def test_a_position_really_lost_in_a_stall_still_fails_safe_one_timeout_after_it():
    sample = PositionSample((0.0, 0.0, -5.0), (0.0, 0.0, 0.0), 10.0)
    resumed_s = 10.0 + STALL_S
    assert position_stale(sample, resumed_s, 0.5)  # judged by its age alone: lost
    assert not position_stale(sample, resumed_s, 0.5, since_s=resumed_s)
    assert not position_stale(sample, resumed_s + 0.5, 0.5, since_s=resumed_s)
    assert position_stale(sample, resumed_s + 0.51, 0.5, since_s=resumed_s)
    assert position_stale(None, resumed_s, 0.5, since_s=resumed_s)


def test_only_a_gap_longer_than_the_position_timeout_is_a_stall():
    assert stall(0.5, 0.5) is None and stall(3 * PERIOD_S, 0.5) is None
    assert stall(0.71, 0.5) == ("control loop stalled 0.71 s (longer than "
                                "flight.position_timeout_s = 0.5 s)")
