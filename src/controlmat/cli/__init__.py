"""The ``controlmat`` command: thin subcommands over the package's functions, one module a
group (materials, capture, training, data), the parser built from them. Nothing here imports
torch: each command imports what it needs when it runs.

Exit codes: 0 success, 2 bad input (a message on stderr says which file and what to do),
1 an internal error (a bug: the traceback is shown with ``--debug``).
"""

from __future__ import annotations

import argparse
import sys
import warnings

from controlmat.choices import COLOUR_MODES as COLOUR_CHOICES
from controlmat.cli.common import EXIT_INPUT, EXIT_INTERNAL, EXIT_OK
from controlmat.errors import InputError
from controlmat.progress import install_warnings

__all__ = ["COLOUR_CHOICES", "EXIT_INPUT", "EXIT_INTERNAL", "EXIT_OK", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    from controlmat import __version__, demo
    from controlmat.cli import capture, data, materials, training


    parser = argparse.ArgumentParser(
        prog="controlmat",
        description="ControlMat: tileable PBR materials from one photograph.",
    )
    parser.add_argument("--version", action="version", version=f"controlmat {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for group in (materials, capture, training, data, demo):
        group.register(sub)
    return parser


class Terminated(BaseException):
    """SIGTERM, raised where the program is, so that it unwinds as Ctrl-C does: every output
    is written to a temporary name and renamed when complete, so nothing half-written stays."""


def _terminated(signum, frame) -> None:
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    import signal

    parser = build_parser()
    args = parser.parse_args(argv)
    previous = None
    if signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):  # not where a caller has its own
        import threading

        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGTERM, _terminated)
    try:
        return _run(args)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _run(args: argparse.Namespace) -> int:
    debug = args.debug
    try:
        with warnings.catch_warnings():
            install_warnings()
            return args.func(args)
    except InputError as e:
        if debug:
            raise
        print(f"controlmat: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("controlmat: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("controlmat: terminated", file=sys.stderr)
        return 143
    except Exception as e:  # a bug: say so, and how to get the details
        if debug:
            raise
        print(f"controlmat: internal error: {type(e).__name__}: {e}\n"
              "  run again with --debug for the traceback, and please report it",
              file=sys.stderr)
        return EXIT_INTERNAL

