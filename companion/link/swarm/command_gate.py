"""The operator-command gate: replays rejected, repeats merged, nothing important drowned.

Each command carries its operator's id and a counter that grows with every command that
operator sends (:mod:`companion.link.swarm.wire`). The gate takes a command only if its counter is
above the last one taken from that operator: a repeat of the same command (the tools send each
one three times) is a *duplicate*, anything lower a *replay*. What was taken waits for the next
control tick in one slot per command kind — the newest of each kind — so a flood of ``start``
cannot push a ``land`` or a ``stop`` out; the tick gets them back in counter order.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

from companion.link.swarm.wire import OperatorCommand

#: Operators remembered (least recently heard forgotten first, so memory stays bounded).
MAX_OPERATORS = 64


@dataclass
class CommandGate:
    last_counter: OrderedDict[int, int] = field(default_factory=OrderedDict)
    pending: dict[str, OperatorCommand] = field(default_factory=dict)

    def offer(self, c: OperatorCommand) -> str:
        """``accepted``, ``duplicate`` or ``replayed``."""
        last = self.last_counter.get(c.operator_id)
        if last is not None and c.counter <= last:
            return "duplicate" if c.counter == last else "replayed"
        self.last_counter[c.operator_id] = c.counter
        self.last_counter.move_to_end(c.operator_id)
        while len(self.last_counter) > MAX_OPERATORS:
            self.last_counter.popitem(last=False)
        self.pending[c.command] = c
        return "accepted"

    def drain(self) -> tuple[OperatorCommand, ...]:
        """The waiting commands, oldest counter first; the slots are emptied."""
        out = tuple(sorted(self.pending.values(), key=lambda c: c.counter))
        self.pending.clear()
        return out
