"""The companion's log lines: one format with the drone id and flight state, levels that
filter, and syslog priorities in front of each line when standard output is the journal."""

from __future__ import annotations

import io
import logging

import pytest

from companion.cli import main
from companion.shell import journal


@pytest.fixture(autouse=True)
def restore_logger():
    logger = logging.getLogger(journal.LOGGER)
    before = list(logger.handlers), logger.level, logger.propagate
    yield
    logger.handlers[:], logger.level, logger.propagate = before[0], before[1], before[2]


def test_a_drone_line_carries_its_id_state_and_level(monkeypatch):
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    out = io.StringIO()
    journal.configure("info", out)
    state = ["ready"]
    say = journal.DroneLog(3, lambda: state[0])
    say("joined the ring")
    state[0] = "formation"
    say("position_lost: formation → failsafe", logging.WARNING)
    assert out.getvalue().splitlines() == [
        "drone 3 [ready] info: joined the ring",
        "drone 3 [formation] warning: position_lost: formation → failsafe",
    ]


def test_the_level_filters_and_the_journal_gets_priorities(monkeypatch):
    monkeypatch.setenv("JOURNAL_STREAM", "8:1234")
    out = io.StringIO()
    journal.configure("warning", out)
    say = journal.DroneLog(7)
    say("tick")
    say("link lost", logging.ERROR)
    assert out.getvalue().splitlines() == ["<3>drone 7 [-] error: link lost"]


def test_an_unknown_level_is_refused():
    with pytest.raises(ValueError, match="debug, info, warning, error"):
        journal.configure("loud")


def test_log_level_is_a_flag_of_every_verb(capsys):
    assert main(["sim", "--agents", "2", "--duration", "1", "--no-log", "--log-level",
                 "debug"]) == 0
    assert logging.getLogger(journal.LOGGER).level == logging.DEBUG
    with pytest.raises(SystemExit):
        main(["sim", "--log-level", "loud"])
    assert "invalid choice: 'loud'" in capsys.readouterr().err
