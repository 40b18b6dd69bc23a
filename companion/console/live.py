"""The live console's side of the swarm: one read-only tool session (the ``status`` watcher,
with every drone's full-rate state too), frames from it, and operator commands through
:func:`~companion.ground.operator_link.send_command` — signed, counted and acknowledged as
``companion swarm`` sends them.

Read-only unless started with an operator (``--operator NAME``): then the session presents
NAME's certificate (profile ``mtls``: ``keys_dir/NAME.pem`` and ``.key``, NAME one of
``security.operators``) and its commands carry NAME's operator id.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.config.schema import SwarmConfig
from companion.console.feed import ACTIONS, FrameBuilder
from companion.errors import ConfigError
from companion.ground.operator_link import send_command
from companion.link.swarm.session import zenoh_json5

#: How long a command waits for the drones' acknowledgements, s (``companion swarm``'s wait).
ACK_WAIT_S = 3.0


def as_operator(cfg: SwarmConfig, name: str) -> SwarmConfig:
    """``cfg`` with the tools' identity ``security.operator`` set to ``name``; with ``mtls``,
    ``name`` must be one the drones take commands from and its key must be there."""
    sec = cfg.security
    if sec.profile == "mtls":
        if name not in sec.operators:
            raise ConfigError("--operator", f"{name!r} is not one of security.operators "
                              f"{list(sec.operators)}: the drones would refuse its commands")
        keys = Path(sec.keys_dir)
        missing = [f for f in (f"{name}.pem", f"{name}.key") if not (keys / f).is_file()]
        if missing:
            raise ConfigError("--operator", f"no operator key: {keys} lacks {', '.join(missing)}")
    return cfg.model_copy(update={"security": sec.model_copy(update={"operator": name})})


class LiveSource:
    """The swarm as the console sees it; ``operator`` ``None``: read-only (no command is sent).

    Close it (or use ``with``): it holds a Zenoh session.
    """

    def __init__(self, cfg: SwarmConfig, operator: str | None = None) -> None:
        from companion.link.swarm.zenoh_link import RosterWatcher

        self.cfg = cfg if operator is None else as_operator(cfg, operator)
        self.operator = operator
        self.watcher = RosterWatcher(zenoh_json5(self.cfg, None), cfg.swarm.name,
                                     full_rate=True)
        self.builder = FrameBuilder(cfg.swarm.drones, cfg.control.state_every_ticks)

    def __enter__(self) -> LiveSource:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def frame(self) -> dict[str, Any]:
        w = self.watcher
        return self.builder.frame(time.monotonic(), w.live_ids(), w.roster_received(),
                                  w.latest_received(), w.counters().state_from,
                                  wall_s=time.time())

    def history(self) -> list[dict[str, Any]]:
        return list(self.builder.events)

    def send(self, action: str, target: int | None, drones: list[int],
             on_ack: Callable[[frozenset[int]], None]) -> dict[str, Any]:
        """Send ``action`` to ``target`` (``None``: the swarm; ``drones``: those that would
        take it) and wait for the acknowledgements; blocking (run it in a thread)."""
        if self.operator is None:
            raise PermissionError("read-only console: started without --operator")
        command = ACTIONS[action]
        sent = send_command(self.cfg, command, target, wait_ack_s=ACK_WAIT_S,
                            watcher=self.watcher, on_ack=on_ack)
        return {"heard": sent.heard, "acked": sorted(sent.acked),
                "expected": sorted(sent.expected), "command": command}

    def close(self) -> None:
        self.watcher.close()
