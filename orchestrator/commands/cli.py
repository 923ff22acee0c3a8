"""The ``smcspo`` command line.

Each subcommand lives in its own module under :mod:`orchestrator.commands`
and adds itself with ``register(subparsers)``; the handler it sets with
``parser.set_defaults(handler=...)`` takes the parsed ``argparse.Namespace``
and returns an exit code. Errors the project raises on purpose
(:class:`common.errors.SmcspoError`) are printed as one clear message
with exit code 2, never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from smcspo.common.errors import SmcspoError
from smcspo.orchestrator import __version__

#: Subcommand modules, in the order ``smcspo --help`` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "smcspo.orchestrator.commands.run",
    "smcspo.orchestrator.commands.scenarios",
    "smcspo.orchestrator.commands.controller",
    "smcspo.orchestrator.commands.plant",
    "smcspo.orchestrator.commands.orchestrate",
    "smcspo.orchestrator.commands.secure",
    "smcspo.orchestrator.commands.bench",
    "smcspo.orchestrator.commands.tune",
    "smcspo.orchestrator.commands.paper",
    "smcspo.orchestrator.commands.robustness",
    "smcspo.orchestrator.commands.replay",
    "smcspo.orchestrator.commands.report",
    "smcspo.orchestrator.commands.rerun",
    "smcspo.orchestrator.commands.compare",
    "smcspo.orchestrator.commands.recover",
    "smcspo.orchestrator.commands.identify",
    "smcspo.orchestrator.commands.fmu",
    "smcspo.orchestrator.commands.ssp",
    "smcspo.orchestrator.commands.sweep",
    "smcspo.orchestrator.commands.export",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="smcspo",
        description=(
            "Co-simulation of SMCSPO (sliding mode control with a sliding "
            "perturbation observer) whose gain lambda_d is tuned online by "
            "extremum seeking; controller and plant exchange state and torque "
            "over Eclipse Zenoh in lock-step."
        ),
    )
    parser.add_argument("--version", action="version", version=f"smcspo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    _plain_help(parser)
    return parser


def _plain_help(parser: argparse.ArgumentParser) -> None:
    """:func:`plain_text` on every description and help of ``parser`` and its subcommands."""
    parser.description = plain_text(parser.description)
    parser.epilog = plain_text(parser.epilog)
    for action in parser._actions:
        action.help = plain_text(action.help)
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                choice.help = plain_text(choice.help)
            for sub in action.choices.values():
                _plain_help(sub)


def plain_text(text: str | None) -> str | None:
    """``text`` (a module docstring reused as ``--help``) without reStructuredText markup:
    ````smcspo run```` -> ``smcspo run``, ``:class:`~a.b.C``` -> ``C``, ``:mod:`a.b``` -> ``a.b``."""
    import re

    if not text:
        return text
    text = re.sub(r":\w+:`(~?)([^`]+)`", lambda m: m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2), text)
    return re.sub(r"``([^`]+)``", r"\1", text)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 0
    try:
        code = int(handler(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not as a message at interpreter exit
        return code
    except BrokenPipeError:
        # the reader went away (`smcspo report --json | head`): stop quietly, like `yes | head`
        _stdout_to_devnull()
        return 141
    except SmcspoError as exc:
        print(f"smcspo {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"smcspo {args.command}: interrupted", file=sys.stderr)
        return 130


def _stdout_to_devnull() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush does not fail again."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
