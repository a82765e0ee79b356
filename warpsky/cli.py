"""The ``warpsky`` command line: one sub-command per job.

Each sub-command lives in ``warpsky/commands/<name>.py`` and exposes
``register(subparsers)``, which adds its parser and sets ``run`` (a function of the parsed
arguments returning an exit code). Heavy imports stay inside ``run``: building the parser imports
neither torch nor Warp, so ``--help`` answers at once.

Errors are one line: :func:`main` prints ``warpsky COMMAND: MESSAGE`` on stderr and returns 1
(2 for a bad command line, 130 for Ctrl-C, 143 for SIGTERM) for every exception a command raises; ``--debug``
lets the exception through with its traceback instead. A command's own messages come as
``ValueError`` (a bad argument or combination) or as the error of the layer that found the
problem (``SceneError``, ``RunFolderError``, ``FileNotFoundError``, ...), each naming the file or
argument at fault. An exception of another kind (a bug, most likely) keeps its type in the line.

A SIGTERM (``kill``, a batch scheduler) raises :class:`Terminated` in the command, so that what
it has half written is removed as for Ctrl-C (temporary files and folders, a new run folder, the
viewer's server) before it ends; ``warpsky train`` instead finishes its step and writes the
checkpoint (:mod:`warpsky.train.driver`). Not under torchrun, where SIGTERM keeps its default.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import traceback

import warpsky
from warpsky.signals import signal_handler

#: sub-command modules under warpsky.commands, in the order ``--help`` lists them.
COMMANDS = ["prepare", "synth", "train", "eval", "render", "export", "view"]


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line too (``warpsky train: -o is required;
    see warpsky train --help``), exit status 2 as argparse's."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="warpsky", description="Sky-aware 3D Gaussian Splatting in the wild.")
    parser.add_argument("--version", action="version", version=f"warpsky {warpsky.__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"warpsky.commands.{name}").register(sub)
    for command in sub.choices.values():  # after the command too: warpsky train ... --debug
        command.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                             help="show the traceback of an error instead of one line")
    parser.set_defaults(commands=sub.choices)
    return parser


def parse(argv: list[str] | None) -> argparse.Namespace:
    """The parsed command line; an argument the command does not know is a usage error of that
    command (``warpsky render: unrecognized arguments: --size 0 (see warpsky render --help)``),
    not of ``warpsky`` as a whole."""
    args, unknown = build_parser().parse_known_args(argv)
    if unknown:
        args.commands[args.command].error(f"unrecognized arguments: {' '.join(unknown)}")
    del args.commands
    return args


class Terminated(BaseException):
    """A SIGTERM, raised where the command was (not an Exception: no ``except Exception`` of a
    command takes it for an error of its own)."""


def _terminated(signum, frame):
    raise Terminated


def _sigterm_raises():
    """Where a command runs, SIGTERM raises :class:`Terminated`; not under torchrun (WORLD_SIZE
    > 1), which sends SIGTERM to the other processes when one fails: they end at once."""
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        return contextlib.nullcontext()
    return signal_handler(_terminated, signal.SIGTERM)


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line: a file error as 'FILE: reason', an error of a kind
    that no layer raises on purpose with its type, line breaks folded."""
    if isinstance(exc, SystemExit):
        text = str(exc.code)
    elif isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        text = f"{exc.filename}: {exc.strerror}"
    elif isinstance(exc, (ValueError, OSError, ImportError)) or type(exc).__module__.startswith("warpsky"):
        text = str(exc) or type(exc).__name__
    else:
        text = f"{type(exc).__name__}: {exc} (unexpected; --debug shows the traceback)"
    return " ".join(text.split())


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); returns the exit status (also
    for ``--help``, ``--version`` and usage errors, which argparse ends with SystemExit)."""
    try:
        args = parse(argv)
    except SystemExit as exc:
        return exc.code
    prog = f"warpsky {args.command}"
    try:
        with _sigterm_raises():
            if "device" in args:
                from warpsky.commands.device import choose_device

                args.device, args.device_reason = choose_device(args.device)
            return int(args.run(args) or 0)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        if args.debug:
            raise
        print(f"{prog}: terminated (SIGTERM)", file=sys.stderr)
        return 128 + signal.SIGTERM
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            raise
        if args.debug:
            traceback.print_exc()
        print(f"{prog}: {one_line(exc)}", file=sys.stderr)
        return 1
    except Exception as exc:
        if args.debug:
            raise
        print(f"{prog}: {one_line(exc)}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
