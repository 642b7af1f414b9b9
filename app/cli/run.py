"""The ``rigcal`` command line: parse first, import heavy modules only for the command run.

Exit status: 0 the job succeeded; 1 it ran but failed (or the machine did: disk full, read-only
folder); 2 bad input. A failure is one line on stderr, never a traceback (:mod:`.failures`).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
from collections.abc import Sequence
from typing import Any, NoReturn


class _VersionAction(argparse.Action):
    """``--version``: the installed distribution's version, read only when asked for (reading
    package metadata costs more than the rest of the start-up)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                         help="show the version and exit", **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        from rigcal.app import __version__

        print(f"rigcal {__version__}")
        parser.exit()


class ArgumentsError(Exception):
    """The command line's arguments are wrong: argparse's message and the usage of the command."""

    def __init__(self, message: str, prog: str, usage: str) -> None:
        super().__init__(message)
        self.prog = prog
        self.usage = usage


class _Parser(argparse.ArgumentParser):
    """argparse's parser whose errors are raised (as :class:`ArgumentsError`), not printed and
    exited on, so that :func:`main` can report them as every other failure (``--json`` too)."""

    def error(self, message: str) -> NoReturn:
        raise ArgumentsError(message, self.prog, self.format_usage())


def build_parser(commands: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The ``rigcal`` parser. Every subcommand is listed with its help; only those named in
    ``commands`` (default: all) get their arguments, so that running one command imports that
    command's module alone."""
    from rigcal.app.cli.commands import COMMANDS

    parser = _Parser(
        prog="rigcal", description="Calibrate camera rigs on the bench."
    )
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        if commands is None or name in commands:
            p.add_argument("--json", action="store_true", help="print the result summary as one JSON object")
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            _add_examples(p, getattr(mod, "EXAMPLES", ()))
    return parser


def _add_examples(p: argparse.ArgumentParser, examples: Sequence[str]) -> None:
    """End a subcommand's help with its module's ``EXAMPLES``, one command line each, after any
    notes of its own; the help keeps their line breaks."""
    if examples:
        p.formatter_class = argparse.RawDescriptionHelpFormatter
        notes = f"{p.epilog}\n\n" if p.epilog else ""
        p.epilog = notes + "examples:\n" + "".join(f"  {e}\n" for e in examples)


def _command_named(argv: Sequence[str]) -> list[str]:
    """The subcommand ``argv`` runs (its first word that is not an option), as a list of at most one."""
    from rigcal.app.cli.commands import COMMANDS

    first = next((a for a in argv if not a.startswith("-")), None)
    return [first] if first in COMMANDS else []


def emit(args: argparse.Namespace, summary: dict[str, Any], human: str) -> None:
    """Print the command's result: one JSON object with ``--json``, else the human text."""
    if getattr(args, "json", False):
        print(json.dumps(summary, default=_json_default, sort_keys=True))
    else:
        print(human)


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; every failure ends as one line on stderr and an exit status (see
    :mod:`rigcal.app.cli.failures`), and as ``{"ok": false, ...}`` on stdout under ``--json``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return _main(argv)
    except BrokenPipeError:
        # the reader went away (``rigcal capture --dry-run | head``): stop quietly; what is still
        # buffered for stdout goes nowhere, not into a traceback at exit
        _silence_stdout()
        return 1


def _silence_stdout() -> None:
    """Point stdout at the null device (its file descriptor too, when it has one)."""
    null = open(os.devnull, "w")  # noqa: SIM115 - stays open as stdout until the process ends
    try:
        os.dup2(null.fileno(), sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass  # not a real file (a test's buffer): replacing the object is enough
    sys.stdout = null


def _main(argv: list[str]) -> int:
    parser = build_parser(_command_named(argv))
    try:
        args = parser.parse_args(argv)
    except ArgumentsError as e:
        if "--json" in argv:
            print(json.dumps({"ok": False, "error": str(e), "error_type": "ArgumentsError", "exit_status": 2}))
        sys.stderr.write(e.usage)
        print(f"{e.prog}: error: {e}", file=sys.stderr)
        return 2
    if not args.command:
        parser.print_help()
        return 2
    from rigcal.app.cli.failures import describe, let_through

    try:
        mod = importlib.import_module(args._module)
        return int(mod.run(args) or 0)
    except BrokenPipeError:
        raise  # handled once, in main
    except KeyboardInterrupt:
        print(f"rigcal {args.command}: interrupted; what was stored is kept", file=sys.stderr)
        return 1
    except Exception as e:
        failure = describe(e, keep_report=not let_through())
        if failure.bug and let_through():
            raise
        if getattr(args, "json", False):
            print(json.dumps({"ok": False, "error": failure.message, "error_type": failure.error_type,
                              "exit_status": failure.exit_status}))
        print(f"rigcal {args.command}: error: {failure.message}", file=sys.stderr)
        if failure.bug and failure.report is None:
            import traceback

            traceback.print_exception(type(e), e, e.__traceback__, file=sys.stderr)
        return failure.exit_status


if __name__ == "__main__":
    sys.exit(main())
