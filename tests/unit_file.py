"""Reading a systemd unit back as systemd would, for the tests of ``companion service``."""

from __future__ import annotations

import shlex


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """``{section: {key: [values…]}}`` of a unit file (comments and blank lines skipped)."""
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] = {}
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        key, sep, value = line.partition("=")
        assert sep, f"not a KEY=VALUE line: {line!r}"
        current.setdefault(key, []).append(value)
    return sections


def unescape(word: str) -> str:
    """systemd's ``%%`` and ``$$`` (a literal ``%``/``$``) in one word of ``ExecStart=``."""
    return word.replace("%%", "%").replace("$$", "$")


def exec_argv(value: str) -> list[str]:
    """``ExecStart=``'s command line as the argv systemd runs (quotes, ``\\`` escapes)."""
    return [unescape(w) for w in shlex.split(value)]


def environment(values: list[str]) -> dict[str, str]:
    """The ``Environment=`` assignments (each line holds one or more, quoted or not)."""
    return dict(w.split("=", 1) for v in values for w in shlex.split(v))
