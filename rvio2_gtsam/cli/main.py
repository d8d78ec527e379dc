"""The ``rvio2`` command line (CONVENTIONS §6). Thin: parse, call the library, report.

Every failure on bad input is one line on stderr, ``rvio2 CMD: error: FILE[:LINE]: PROBLEM``,
and a non-zero exit code (2); nothing partial is left in the output folder. A bug (any other
exception) is one line too, ``rvio2 CMD: internal error: …``, exit code 3 (``RVIO2_TRACEBACK=1``
re-raises it with the traceback); Ctrl-C exits 130.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback
from pathlib import Path

from ..errors import DataError
from .help import HelpFormatter


class _Commands(dict):
    """Command name -> its module (rvio2_gtsam/cli/NAME_cmd.py), imported on first use. Importing this
    module stays light (about 0.2 s instead of 1.7 s): the diagnosis's worker processes ("spawn") import
    the program's main module again, and none of them needs the commands."""

    def __getitem__(self, name):
        module = super().__getitem__(name)
        if isinstance(module, str):
            module = importlib.import_module(f"{__package__}.{module}")
            self[name] = module
        return module


COMMANDS = _Commands(simulate="simulate_cmd", check="check_cmd", run="run_cmd", crosscheck="crosscheck_cmd",
                     diagnose="diagnose_cmd", demo="demo_cmd", **{"import": "import_cmd"}, export="export_cmd",
                     hide="hide_cmd", track="track_cmd")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``rvio2`` parser. ``command``: the command of this run; only its module is imported and
    only its options are declared (the other commands by name), so that a run imports what it uses.
    None: every command, in full (``rvio2 --help``)."""
    parser = argparse.ArgumentParser(
        prog="rvio2", formatter_class=HelpFormatter,
        description="rvio2-gtsam: square-root robocentric visual-inertial odometry (R-VIO2) on GTSAM, with a\n"
                    "simulator and a diagnosis that names the physical effect a model is missing.",
        epilog="Start with: rvio2 demo. Every command: rvio2 COMMAND --help. Data format: docs/data_format.md;\n"
               "frames and time: docs/conventions.md; effects: docs/effects.md; output files: docs/outputs.md.\nBad input: one line FILE[:LINE]: problem, exit code 2.")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in list(COMMANDS):
        if command is None or name == command:
            COMMANDS[name].add_parser(sub)
        else:  # not this run's command: its name only
            sub.add_parser(name, add_help=False)
    return parser


def _command_of(argv: list[str]) -> str | None:
    """The command named on the command line (its first word that is not an option), if it is one."""
    word = next((a for a in argv if not a.startswith("-")), None)
    return word if word in COMMANDS else None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command_of(argv))
    args = parser.parse_args(argv)
    try:
        return int(COMMANDS[args.command].run(args) or 0)
    except DataError as err:
        print(f"rvio2 {args.command}: error: {err}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as err:  # bad arguments (effect names, values, paths)
        print(f"rvio2 {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"rvio2 {args.command}: interrupted (nothing partial is left in the output folder)", file=sys.stderr)
        return 130
    except Exception as err:  # a bug, not bad input: one line, and the traceback on request
        if os.environ.get("RVIO2_TRACEBACK"):
            raise
        where = traceback.extract_tb(err.__traceback__)[-1]
        print(f"rvio2 {args.command}: internal error: {type(err).__name__}: {err} "
              f"(at {Path(where.filename).name}:{where.lineno}; RVIO2_TRACEBACK=1 shows the traceback; please report it)",
              file=sys.stderr)
        return 3


def entry() -> None:
    """The ``rvio2`` program: :func:`main`; after a success it exits without the interpreter's orderly
    teardown of numba, gtsam and matplotlib (about 0.5 s after every command): every output is
    written and closed by then. After an error it exits normally: a diagnosis stopped by bad input
    has just terminated its worker pool, whose semaphores only the normal exit releases (else
    multiprocessing's resource tracker warns of "leaked semaphore objects")."""
    code = main()
    if code != 0:
        sys.exit(code)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    entry()
