"""The ``crossmon`` command line: discovers the sub-commands in :mod:`app.commands`."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from app import __version__, commands


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with one sub-parser per module of :mod:`app.commands`."""
    parser = argparse.ArgumentParser(
        prog="crossmon", description="Condition monitoring for railway crossing panels."
    )
    parser.add_argument("--version", action="version", version=f"crossmon {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        cmd = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.configure(cmd)
        cmd.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
