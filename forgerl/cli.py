"""The ``forgerl`` command: one subcommand per user job.

Every subcommand takes ``--seed`` and ``--json``; with ``--json`` it prints exactly one JSON object with its
figures on stdout, otherwise a human summary. Bad input ends with a one-line message and exit code 2. A job
that starts but cannot finish (an FE solve that fails) still reports its figures, with ``"status": "failed"``
and the reason, and exits with code 1.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NoReturn

from forgerl.errors import InputError

Figures = dict[str, Any]


@dataclass(frozen=True)
class Command:
    """One subcommand.

    :param name: the subcommand's name on the command line.
    :param help: one line for ``forgerl --help``.
    :param configure: adds the subcommand's own arguments to its parser.
    :param run: does the job and returns its figures (JSON-serialisable); ``"status": "failed"`` among them
        makes the command exit with code 1.
    :param summary: renders the figures for people; defaults to one ``key: value`` line per figure.
    """

    name: str
    help: str
    configure: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], Figures]
    summary: Callable[[Figures], str] | None = None


def positive_int(text: str) -> int:
    """argparse type: an integer > 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{value} is not allowed; it must be > 0")
    return value


# Each stage lists its subcommands in a module-level COMMANDS; the CLI only collects them.
COMMAND_MODULES = ("forgerl.fe.commands", "forgerl.dataset.commands", "forgerl.rl.commands", "forgerl.benchmarks")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _commands() -> list[Command]:
    found: list[Command] = []
    for module in COMMAND_MODULES:
        found.extend(importlib.import_module(module).COMMANDS)
    return found


def build_parser(commands: Sequence[Command]) -> argparse.ArgumentParser:
    parser = _Parser(prog="forgerl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for command in commands:
        p = sub.add_parser(command.name, help=command.help, description=command.help)
        p.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
        p.add_argument("--json", action="store_true", help="print one JSON object with the figures")
        command.configure(p)
        p.set_defaults(_command=command)
    return parser


def _default_summary(figures: Figures) -> str:
    return "\n".join(f"{key}: {value}" for key, value in figures.items())


def main(argv: Sequence[str] | None = None) -> int:
    commands = _commands()
    args = build_parser(commands).parse_args(argv)
    command: Command = args._command
    try:
        figures = command.run(args)
    except InputError as error:
        print(f"forgerl {command.name}: error: {error}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(figures, allow_nan=False))
    else:
        print((command.summary or _default_summary)(figures))
    return 1 if figures.get("status") == "failed" else 0


if __name__ == "__main__":
    sys.exit(main())
