"""The rehearsal tooling's stand-in for the operator on an overload hold
(``SwarmRun.resume_overloaded``), on a fake roster and a recorded ``start``."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.drone.air_hold import HoldWhy
from companion.flight.machine import State
from companion.ground import rehearsal
from companion.ground.rehearsal import MAX_OVERLOAD_RESUMES, SwarmRun
from companion.link.swarm.store import Received
from companion.link.swarm.wire import AgentState


def agent(i: int, hold_why: HoldWhy) -> AgentState:
    state = State.HOLDING if hold_why else State.FORMATION
    return AgentState(agent_id=i, seq=1, time_s=0.0, phase_rad=0.0, phase_rate_rad_s=0.0,
                      flight_state=int(state), n_live=3, hold_why=int(hold_why))


class Roster:
    def __init__(self, states: dict[int, AgentState]) -> None:
        self.states = states

    def roster(self) -> dict[int, AgentState]:
        return self.states

    def roster_received(self) -> dict[int, Received]:
        return {i: Received(s, 0.0) for i, s in self.states.items()}

    def live_ids(self) -> frozenset[int]:
        return frozenset(self.states)


class Recorded(SwarmRun):
    """A SwarmRun whose commands are recorded, not sent."""

    sent: list[tuple[str, int | None]]

    def command(self, name: str, target_id: int | None = None) -> bool:
        self.sent.append((name, target_id))
        return True


@pytest.fixture
def run(tmp_path: Path) -> Recorded:
    cfg = tmp_path / "swarm.toml"
    cfg.write_text('[swarm]\nname = "resume"\n')
    r = Recorded(cfg, 3, tmp_path / "run", resume_overloaded=True)
    r.sent = []
    r.watcher = Roster({1: agent(1, HoldWhy.NONE),  # type: ignore[assignment]
                        2: agent(2, HoldWhy.OVERLOAD), 3: agent(3, HoldWhy.OPERATOR)})
    return r


def test_only_a_drone_held_for_overload_is_sent_start_and_not_again_at_once(run, monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(rehearsal.time, "monotonic", lambda: clock[0])
    assert run.resume_overloaded() == [2]
    assert run.resume_overloaded() == []  # its roster still says the hold: not yet again
    assert run.sent == [("start", 2)]  # the operator's hold (3) is the operator's business
    clock[0] += rehearsal.RESUME_AGAIN_S + 0.1
    assert run.resume_overloaded() == [2]
    line = run.progress_line()
    assert "holding" in line and "2 overload holds resumed" in line, line


def test_a_drone_that_keeps_overloading_is_left_held(run, monkeypatch):
    clock = [0.0]
    monkeypatch.setattr(rehearsal.time, "monotonic", lambda: clock[0])
    for _ in range(MAX_OVERLOAD_RESUMES + 3):
        run.resume_overloaded()
        clock[0] += rehearsal.RESUME_AGAIN_S + 1.0
    assert run.sent == [("start", 2)] * MAX_OVERLOAD_RESUMES
    assert run.overload_resumes == {2: MAX_OVERLOAD_RESUMES}


def test_waiting_resumes_only_when_asked(run, monkeypatch):
    run.resume_overloaded_holds = False
    assert not run.wait_until(lambda: False, 0.3)
    assert run.sent == []
    run.resume_overloaded_holds = True
    assert not run.wait_until(lambda: False, 0.3)
    assert run.sent == [("start", 2)]
