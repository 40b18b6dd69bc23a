"""What the operator's tools send: one command, counted, under the operator's name — and who
acknowledged it.

``companion swarm`` and the demo both go through :func:`send_command`; the command's counter is
this process's :func:`~companion.link.swarm.zenoh_link.next_counter` (a random session and a
sequence in it: no clock) and its operator id that of ``security.operator`` (with ``mtls`` also
the certificate the session presents), so the drones can refuse replays
(:mod:`companion.link.swarm.command_gate`). A drone *acknowledges* a command by counting it as
accepted in its roster entry (``cmd_accepted``), which :func:`send_command` watches for when
asked to (``wait_ack_s``), sending the same command again (the same counter: each drone takes
it once) until every expected drone has.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from companion.config.schema import SwarmConfig
from companion.link.swarm.neighbours import RosterView
from companion.link.swarm.session import zenoh_json5
from companion.link.swarm.wire import (
    REFUSALS,
    AgentState,
    OperatorCommand,
    command_tag,
    operator_id,
)

#: How long the tool listens to the roster before sending (two roster periods).
BASELINE_S = 1.0
#: Not acknowledged by everyone yet: the same command (same counter: taken once) again after.
RESEND_S = 0.7


@dataclass(frozen=True)
class Sent:
    heard: bool  # some drone was subscribed to the command's key
    acked: frozenset[int]  # drones whose accepted-command count went up
    expected: frozenset[int]  # whom we waited for
    #: drones that refused it, and why (their roster entry names this command's tag)
    refused: dict[int, str] = field(default_factory=dict)

    @property
    def missing(self) -> list[int]:
        return sorted(self.expected - self.acked - set(self.refused))


def send_command(cfg: SwarmConfig, command: str, target_id: int | None = None,
                 wait_ack_s: float = 0.0, *, watcher: RosterView | None = None,
                 on_ack: Callable[[frozenset[int]], None] | None = None) -> Sent:
    """Send ``command`` to drone ``target_id`` (or all); with ``wait_ack_s``, wait that long
    for the expected drones (the target, else ``swarm.drones``, else all live) to acknowledge.

    ``watcher``: a roster view that has been listening already (the console's): no new one is
    opened and no baseline wait is needed. ``on_ack`` is called with the drones that have
    acknowledged so far each time that set grows (from this thread).
    """
    from companion.link.swarm import zenoh_link

    cmd = OperatorCommand(command, target_id, zenoh_link.next_counter(), time.time(),
                          operator_id(cfg.security.operator))
    json5 = zenoh_json5(cfg, None)
    if wait_ack_s <= 0.0:
        return Sent(zenoh_link.send_command(json5, cfg.swarm.name, cmd), frozenset(),
                    frozenset())
    if watcher is not None:
        return _send_watched(cfg, cmd, watcher, wait_ack_s, on_ack)
    with zenoh_link.RosterWatcher(json5, cfg.swarm.name) as own:
        time.sleep(BASELINE_S)
        return _send_watched(cfg, cmd, own, wait_ack_s, on_ack)


def _send_watched(cfg: SwarmConfig, cmd: OperatorCommand, watcher: RosterView,
                  wait_ack_s: float, on_ack: Callable[[frozenset[int]], None] | None) -> Sent:
    """Send ``cmd`` (again every RESEND_S) until every expected drone took it or refused it."""
    from companion.link.swarm import zenoh_link

    json5 = zenoh_json5(cfg, None)
    before = {i: s.cmd_accepted for i, s in watcher.roster().items()}
    expected = frozenset({cmd.target_id} if cmd.target_id is not None else
                         cfg.swarm.drones or watcher.live_ids())
    heard = zenoh_link.send_command(json5, cfg.swarm.name, cmd)
    end = time.monotonic() + wait_ack_s
    acked: frozenset[int] = frozenset()
    refused: dict[int, str] = {}
    resend_s = time.monotonic() + RESEND_S
    while time.monotonic() < end:
        roster = watcher.roster()
        now_acked = frozenset(i for i, s in roster.items()
                              if i in before and s.cmd_accepted > before[i])
        if now_acked != acked and on_ack is not None:
            on_ack(now_acked)
        acked = now_acked
        refused = {i: why for i, s in roster.items()
                   if (why := refusal(s, cmd.counter)) is not None}
        if expected <= acked | set(refused):
            break
        if time.monotonic() >= resend_s:  # lost on a lossy link: the same counter again
            heard = zenoh_link.send_command(json5, cfg.swarm.name, cmd) or heard
            resend_s = time.monotonic() + RESEND_S
        time.sleep(0.05)
    return Sent(heard, acked, expected, refused)


def refusal(state: AgentState, counter: int) -> str | None:
    """Why the drone that sent ``state`` refused the command with ``counter`` (None: it did
    not, or not that one)."""
    if state.refused_code == 0 or state.refused_tag != command_tag(counter):
        return None
    return REFUSALS.get(state.refused_code, f"refused (code {state.refused_code})")
