"""The help of every command of ``sis``, ``sis-robot`` and ``sis-sim`` in one style
(``sis_contract.cli_help``): a default said once and only where there is one, no
``(default: None)`` on a required argument, no reStructuredText literal, and each help
starting in lower case unless its first word is a name."""

from __future__ import annotations

import argparse
import importlib
import re

import pytest

from sis_contract.cli_help import HelpFormatter, Parser

PROGRAMS = {
    "sis": "service.cli",
    "sis-robot": "robot_client.cli",
    "sis-sim": "robot_client.sim.cli",
}
# first words of a help that are names, not a capitalised sentence
NAMES = {"Algorithm", "Modbus", "Debian", "PostgreSQL", "SQLAlchemy", "YOLO"}


def commands(parser: argparse.ArgumentParser, path: tuple[str, ...]):
    """Every parser under ``parser``, with the words that call it."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from commands(sub, (*path, name))


def every_command():
    for program, module in PROGRAMS.items():
        yield from commands(importlib.import_module(module).build_parser(), (program,))


ALL = list(every_command())


def helps(parser: argparse.ArgumentParser):
    """(what, rendered help) of each argument and each command listed by ``parser``."""
    formatter = parser._get_formatter()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                yield f"command {choice.dest}", choice.help or ""
        elif action.help not in (None, argparse.SUPPRESS):
            yield "/".join(action.option_strings) or action.dest, formatter._expand_help(action)


def capitalised(text: str) -> bool:
    """Whether a help starts as a sentence does (``Print ...``, ``A gripper ...``), not with
    a name (``PostgreSQL``, ``X-API-Key``, ``DATASET.md``) or in lower case."""
    first = text.split(" ", 1)[0]
    if not first[:1].isupper() or first in NAMES:
        return False
    return not any(c.isupper() for c in first[1:])


def test_every_command_is_a_parser_of_the_one_style():
    found = {" ".join(path) for path, _ in ALL}
    # the walk reaches every program and the nested commands
    assert {
        "sis",
        "sis serve",
        "sis db upgrade",
        "sis train-sfem",
        "sis evaluate-sfem",
        "sis-robot",
        "sis-robot eval",
        "sis-robot demonstrate",
        "sis-sim dataset",
    } <= found
    assert "sis train" not in found and "sis evaluate-detector" not in found  # retired
    for path, parser in ALL:
        assert isinstance(parser, Parser) and parser.formatter_class is HelpFormatter, path


@pytest.mark.parametrize(("path", "parser"), ALL, ids=[" ".join(p) for p, _ in ALL])
def test_the_help_renders_in_the_one_style(path, parser):
    text = parser.format_help()
    assert "(default: None)" not in text
    assert "``" not in text
    for action in parser._actions:
        if action.required:
            assert "(default:" not in parser._get_formatter()._expand_help(action), action.dest
    for what, help_text in helps(parser):
        assert help_text.lower().count("default") <= 1, (what, help_text)
        assert not re.search(r"\(default [^:]|\((?:N|n)one:", help_text), (what, help_text)
        assert not capitalised(help_text), (what, help_text)


def test_a_default_is_said_from_the_value_argparse_holds():
    parser = Parser(prog="x")
    parser.add_argument("--n", type=int, default=3, help="how many")
    parser.add_argument("--out", required=True, help="where")
    parser.add_argument("--flag", action="store_true", help="a flag")
    parser.add_argument("--port", type=int, help="port (default: SIS_PORT's, 8000)")
    text = " ".join(parser.format_help().split())
    assert "how many (default: 3)" in text
    assert "where" in text and "where (default" not in text
    assert "a flag (default" not in text
    assert "port (default: SIS_PORT's, 8000)" in text and "8000) (default" not in text
