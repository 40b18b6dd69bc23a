"""systemd notifications: read from the environment, READY once, WATCHDOG at half the
interval, and the real shell (:class:`~companion.shell.app.DroneApp`) sending them on simulated
time."""

from __future__ import annotations

import os
from itertools import pairwise

from companion.config.load import parse_config
from companion.flight.machine import State
from companion.shell.sdnotify import DEFAULT_WATCHDOG_PERIOD_S, SdNotify
from companion.testing.fake_swarm import FakeSwarm


class Recorder(SdNotify):
    """An enabled notifier that keeps its messages instead of sending them."""

    def __init__(self, watchdog_period_s: float = 2.0, now=lambda: 0.0) -> None:
        super().__init__("@recorder", watchdog_period_s)
        self.messages: list[tuple[float, str]] = []
        self.now = now

    def notify(self, message: str) -> None:
        self.messages.append((self.now(), message))


def test_without_notify_socket_it_is_off_and_silent():
    n = SdNotify.from_env({})
    assert not n.enabled
    n.ready()
    n.watchdog(0.0)
    assert n.sent == 0


def test_the_watchdog_period_is_half_of_watchdog_usec_for_this_process_only():
    env = {"NOTIFY_SOCKET": "/run/systemd/notify", "WATCHDOG_USEC": "10000000"}
    assert SdNotify.from_env(env).watchdog_period_s == 5.0
    mine = SdNotify.from_env({**env, "WATCHDOG_PID": str(os.getpid())})
    assert mine.watchdog_period_s == 5.0 and mine.address == "/run/systemd/notify"
    other = SdNotify.from_env({**env, "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.watchdog_period_s == DEFAULT_WATCHDOG_PERIOD_S
    garbled = SdNotify.from_env({**env, "WATCHDOG_USEC": "ten"})
    assert garbled.watchdog_period_s == DEFAULT_WATCHDOG_PERIOD_S


def test_ready_is_sent_once_and_the_watchdog_at_its_period():
    n = Recorder(watchdog_period_s=2.0)
    for t_s in (0.0, 0.5, 1.9, 2.0, 3.0, 4.1):
        n.watchdog(t_s)
    n.ready()
    n.ready()
    assert [m for _, m in n.messages] == ["WATCHDOG=1"] * 3 + ["READY=1"]


def test_a_socket_that_is_not_there_never_raises(tmp_path):
    n = SdNotify(str(tmp_path / "gone"))
    n.ready()
    n.watchdog(0.0)
    SdNotify("@swarm-companion-test-no-such-abstract-socket").stopping()
    assert n.sent == 0


def test_the_shell_is_ready_on_the_ground_pings_from_its_loop_and_says_stopping():
    s = FakeSwarm(parse_config({"curve": {"type": "circle", "radius_m": 2.0}}), 1,
                  autostart=False)
    app = s.drones[1].app
    rec = Recorder(watchdog_period_s=2.0, now=s.clock.monotonic)
    app.notifier = rec

    async def scenario(s: FakeSwarm) -> None:
        assert await s.until(lambda: s.all_in(State.READY), 30.0)
        await s.wait(10.0)
        assert not s.drones[1].autopilot.armed  # ready is not flying: no start was sent
        s.command("stop")
        assert await s.until(s.all_exited, 30.0)

    s.play(scenario)
    assert s.exit_codes() == [0]
    kinds = [m for _, m in rec.messages]
    assert kinds.count("READY=1") == 1 and kinds[-1] == "STOPPING=1"
    pings = [t for t, m in rec.messages if m == "WATCHDOG=1"]
    assert len(pings) >= 5 and all(2.0 <= b - a < 2.1 for a, b in pairwise(pings))
