"""The one help style of the three command lines, ``sis``, ``sis-robot`` and ``sis-sim``.

Every parser is a ``Parser`` (``add_subparsers`` passes the class on to each command's
parser), whose help formatter says an option's default once: as ``(default: X)`` after
its help, from the value argparse holds, unless the help already says what the default
is (a setting's, or what no value means), and never for a required option, a flag or an
option without a value. Module docstrings serve as descriptions; their reStructuredText
literals (````sis````) are shown as plain words.
"""

from __future__ import annotations

import argparse
import importlib
import re
from collections.abc import Iterable

_LITERAL = re.compile(r"``([^`]+)``")


def plain(text: str) -> str:
    """reStructuredText literals as plain words: ````sis serve```` -> ``sis serve``."""
    return _LITERAL.sub(r"\1", text)


class HelpFormatter(argparse.HelpFormatter):
    def _get_help_string(self, action: argparse.Action) -> str:
        text = plain(action.help or "")
        if "default" in text.lower() or not _shows_default(action):
            return text
        return f"{text} (default: %(default)s)" if text else "default: %(default)s"

    def _format_text(self, text: str) -> str:
        return super()._format_text(plain(text))

    def _format_action(self, action: argparse.Action) -> str:
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                choice.help = plain(choice.help or "")
        return super()._format_action(action)


def _shows_default(action: argparse.Action) -> bool:
    """Whether the default is worth saying: an optional value with a value of its own."""
    if action.required or action.nargs == 0 or action.default in (None, argparse.SUPPRESS):
        return False
    if not action.option_strings and action.nargs not in ("?", "*"):
        return False  # a positional argument that must be given
    return action.default not in ("", [], ())


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` with ``HelpFormatter``, for a program and each command."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)


def command_parser(prog: str, description: str, modules: Iterable[str]) -> argparse.ArgumentParser:
    """A ``Parser`` whose commands each of ``modules`` adds with its ``register(subparsers)``.

    A module that is not installed is left out (a side installed without that part); an
    import that fails inside an installed module is raised.
    """
    parser = Parser(prog=prog, description=description)
    sub = parser.add_subparsers(dest="command", required=True)
    for name in modules:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(sub)
    return parser
