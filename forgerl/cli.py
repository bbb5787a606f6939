"""The ``forgerl`` command: one subcommand per user job.

Every subcommand takes ``--seed`` and ``--json``; with ``--json`` it prints exactly one JSON object with its
figures on stdout, otherwise a human summary. Exit codes: 0 done; 1 a job that started but could not finish
(an FE solve that fails, an output that cannot be written), which still reports its figures, with
``"status": "failed"`` and the reason or ``"write_errors"``; 2 bad input, refused with a one-line message
before any work; 130 / 143 stopped by Ctrl-C / SIGTERM, with one line saying how far it got.
"""

from __future__ import annotations

import argparse
import importlib
import json
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NoReturn

from forgerl.errors import InputError
from forgerl.interrupts import Interrupted, interrupts_raise
from forgerl.limits import MAX_SEED, check_mesh, coarse_mesh_warning, int_option, seed_option
from forgerl.paths import WRITE_ERRORS, describe_error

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


positive_int = int_option(1, None)
"""argparse type: an integer > 0 (``forgerl.limits.int_option`` for one with an upper bound)."""


def add_backend_arguments(p: argparse.ArgumentParser, default: str = "fe") -> None:
    """``--backend NAME``, repeatable ``--backend-arg KEY=VALUE`` and ``--mesh`` (short for ``--backend-arg
    mesh=NRxNZ``), read back by ``backend_from_args``."""
    from forgerl.registry import BACKENDS

    p.add_argument("--backend", default=default, help=f"one of: {', '.join(BACKENDS.names())} (default {default})")
    p.add_argument("--backend-arg", action="append", metavar="KEY=VALUE", dest="backend_args",
                   help="keyword argument of the backend's factory (repeatable), e.g. friction=0.2, stress_factor=1.1")
    p.add_argument("--mesh", metavar="NRxNZ", help="FE mesh (default: 20x32 cylinder, 24x4x4 bone; the bone's "
                        "plane-strain section 96x16)")


def _with_shorthands(kwargs: dict[str, Any], shorthands: Mapping[str, Any], flag: str) -> dict[str, Any]:
    """``kwargs`` with the values of dedicated flags (argument name → value, None: not given) added; a value
    given both ways is an InputError."""
    for key, value in shorthands.items():
        if value is None:
            continue
        if key in kwargs:
            raise InputError(f"{key} is given twice: by its own flag ({value!r}) and by {flag} ({kwargs[key]!r})")
        kwargs[key] = value
    return kwargs


def backend_from_args(
    args: argparse.Namespace, shorthands: Mapping[str, Any] | None = None
) -> tuple[str, dict[str, Any]]:
    """The backend name and keyword arguments of ``add_backend_arguments``, checked against the registry.

    :param shorthands: factory arguments given by a command's own flags (name → value, None: not given).
    """
    from forgerl.registry import BACKENDS, parse_arguments

    given = {"mesh": args.mesh, **(shorthands or {})}
    kwargs = _with_shorthands(parse_arguments(args.backend_args, "--backend-arg"), given, "--backend-arg")
    BACKENDS.check(args.backend, kwargs)
    model = kwargs.get("model")
    check_mesh_flag(getattr(args, "geometry", ""), kwargs.get("mesh"), model if isinstance(model, str) else None)
    return args.backend, kwargs


def check_mesh_flag(geometry: str, mesh: Any, model: str | None = None) -> None:
    """Refuse a mesh out of bounds now, with the limit named, and warn (one line on stderr) about a coarse one,
    so neither waits for the first process to be built (``forgerl.limits``)."""
    if isinstance(mesh, str):
        check_mesh(geometry, mesh, model)
        warning = coarse_mesh_warning(mesh)
        if warning:
            print(warning, file=sys.stderr)


def add_controller_arguments(p: argparse.ArgumentParser, required: bool = True) -> None:
    """``--controller NAME`` and repeatable ``--controller-arg KEY=VALUE``, read by ``controller_from_args``."""
    from forgerl.registry import CONTROLLERS

    p.add_argument("--controller", required=required,
                   help=f"one of: {', '.join(CONTROLLERS.names())} (privileged-pid reads σ: a best-case reference, "
                        "not a press)")
    p.add_argument("--controller-arg", action="append", metavar="KEY=VALUE", dest="controller_args",
                   help="keyword argument of the controller's factory (repeatable), e.g. kp=0.5, rate_per_s=0.002")


def controller_from_args(
    args: argparse.Namespace, shorthands: Mapping[str, Any] | None = None
) -> tuple[str | None, dict[str, Any]]:
    """The controller name and keyword arguments of ``add_controller_arguments``, checked against the registry.

    :param shorthands: factory arguments given by a command's own flags (name → value, None: not given).
    """
    from forgerl.registry import CONTROLLERS, parse_arguments

    parsed = parse_arguments(args.controller_args, "--controller-arg")
    kwargs = _with_shorthands(parsed, shorthands or {}, "--controller-arg")
    if args.controller is None:
        if kwargs:
            raise InputError(f"--controller-arg {', '.join(kwargs)} needs a --controller")
        return None, kwargs
    CONTROLLERS.check(args.controller, kwargs)
    return args.controller, kwargs


# Each stage lists its subcommands in a module-level COMMANDS; the CLI only collects them.
COMMAND_MODULES = (
    "forgerl.material.commands",
    "forgerl.fe.commands",
    "forgerl.dataset.commands",
    "forgerl.surrogate.commands",
    "forgerl.rl.commands",
    "forgerl.mpc.commands",
    "forgerl.pipeline",
    "forgerl.benchmarks",
)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # argparse takes only "-3" or "-.5" for a negative value and anything else starting with "-" for an
        # option, so "--mesh -3x5" or "--velocity -1e9" ended in "expected one argument"; as no option here
        # starts with "-<digit>", every such token is a value, which the option's own check then judges.
        self._negative_number_matcher = re.compile(r"^-\.?\d")

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _commands() -> list[Command]:
    found: list[Command] = []
    for module in COMMAND_MODULES:
        found.extend(importlib.import_module(module).COMMANDS)
    return found


def build_parser(commands: Sequence[Command]) -> argparse.ArgumentParser:
    parser = _Parser(prog="forgerl", description=__doc__.splitlines()[0].replace("``", ""))
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for command in commands:
        p = sub.add_parser(command.name, help=command.help, description=command.help)
        p.add_argument("--seed", type=seed_option, default=0,
                       help=f"seed of every random draw, 0 … {MAX_SEED} (default 0)")
        p.add_argument("--json", action="store_true", help="print one JSON object with the figures")
        command.configure(p)
        p.set_defaults(_command=command)
    return parser


def _default_summary(figures: Figures) -> str:
    return "\n".join(f"{key}: {value}" for key, value in figures.items())


def run_subcommand(argv: Sequence[str]) -> Figures:
    """Parse and run one subcommand in this process and return its figures (``forgerl run-all``'s stages); its
    errors propagate to the caller's handling."""
    args = build_parser(_commands()).parse_args(list(argv))
    return args._command.run(args)


def main(argv: Sequence[str] | None = None) -> int:
    commands = _commands()
    args = build_parser(commands).parse_args(argv)
    command: Command = args._command
    try:
        with interrupts_raise():
            figures = command.run(args)
    except InputError as error:
        print(f"forgerl {command.name}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as interrupt:
        stopped = Interrupted.after(interrupt, getattr(interrupt, "message", "interrupted"))
        print(f"forgerl {command.name}: {stopped.message}", file=sys.stderr)
        return stopped.exit_code
    except OSError as error:  # the file system failed under a running job (disk full, folder removed)
        print(f"forgerl {command.name}: error: {describe_error(error)}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(figures, allow_nan=False))
    else:
        print((command.summary or _default_summary)(figures))
    for problem in figures.get(WRITE_ERRORS, []):
        print(f"forgerl {command.name}: error: {problem}", file=sys.stderr)
    return 1 if figures.get("status") == "failed" or figures.get(WRITE_ERRORS) else 0


if __name__ == "__main__":
    sys.exit(main())
