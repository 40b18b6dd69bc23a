"""The project's exceptions, named by whose fault they are.

    SwarmError                 base of everything this project raises on purpose
    ├── ConfigError            the user's configuration is wrong (one line, names the key)
    ├── FlightLogError         a flight-log file given to read is missing or malformed
    ├── LinkError              an outside system (autopilot, Zenoh) cannot be reached or was lost
    └── ProtocolError          a peer sent something malformed (rejected and counted, never fatal)

Pure code (``companion.law``) raises ``ValueError`` for bad arguments; the config layer turns
those into ``ConfigError`` with the key that caused them.
"""

from __future__ import annotations


class SwarmError(Exception):
    """Base class of the errors this project raises on purpose."""


class ConfigError(SwarmError):
    """A configuration value is missing, of the wrong type or unsafe.

    ``str(err)`` is one line per problem, each starting with the dotted key, e.g.
    ``control.k_v: k_v² = 4 must exceed 4·k_x = 8 (overdamped stability, paper eq. 19)``.
    """

    def __init__(self, problems: list[tuple[str, str]] | str, message: str | None = None):
        if isinstance(problems, str):
            problems = [(problems, message or "invalid value")]
        self.problems = problems
        super().__init__("\n".join(f"{key}: {msg}" for key, msg in problems))


class FlightLogError(SwarmError):
    """A flight log to read is missing, not in the ``flight-log/1`` format, or empty.

    ``str(err)`` is one line: the path, then what is wrong with it.
    """

    def __init__(self, path: str, message: str):
        self.path = path
        super().__init__(f"{path}: {message}")


class LinkError(SwarmError):
    """The autopilot or the neighbour network cannot be reached, or went away."""


class ProtocolError(SwarmError):
    """A peer sent a message that does not decode; it is rejected and counted."""
