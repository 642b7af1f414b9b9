"""``rigcal gui``: open the desktop application."""

from __future__ import annotations

import argparse

#: shown at the end of ``rigcal gui --help``
EXAMPLES = (
    "rigcal gui",
    "rigcal gui demo-session",
    "rigcal gui --no-reopen",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", nargs="?", help="session folder to open (default: the last one)")
    parser.add_argument("--settings", help="settings file (default: $XDG_CONFIG_HOME/rigcal/settings.yaml)")
    parser.add_argument("--no-reopen", action="store_true", help="do not reopen the last session")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rigcal.app.gui.main import run_gui

    return run_gui(settings_file=Path(args.settings) if args.settings else None, session=args.session,
                   reopen=not args.no_reopen)
