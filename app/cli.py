"""`midget` command line: thin entry points over library functions.

Each subcommand lives in app/commands/<name>.py and provides
``register(subparsers)``, which adds its parser and sets ``func(args) -> int``.
User errors (`MidgetError`, bad arguments) print one line and exit with 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

from midget import __version__
from midget.errors import MidgetError

# Subcommand modules, in the order --help lists them.
COMMANDS = ("demo", "live", "render", "record", "recover", "generate", "convert", "data", "train", "eval", "features", "bench")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="midget",
        description="MIDGET live: real-time music-to-dance. Live preview from a "
        "microphone or a file, headless rendering, training, evaluation and export.",
    )
    parser.add_argument("--version", action="version", version=f"midget-live {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"app.commands.{name}").register(sub)
    return parser


def _warn(message, category, filename, lineno, file=None, line=None):
    print(f"midget: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    warnings.showwarning = _warn
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except MidgetError as exc:
        print(f"midget: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("midget: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
