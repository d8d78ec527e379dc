"""The ``rvio2`` command line (CONVENTIONS §6). Thin: parse, call the library, report.

Every failure on bad input (a file: rvio2_gtsam.errors.DataError; an option: UsageError, the effect and
sensor registries' UnknownEffect/EffectError/UnknownSensor, argparse's own) is one line on stderr,
``rvio2 CMD: error: FILE[:LINE]: PROBLEM``, and exit code 2; the output folder is checked before any
work and nothing partial is left in it (rvio2_gtsam.outputs). A bug (any other exception, ValueError
included) is one line too, ``rvio2 CMD: internal error: TYPE: … (at FILE:LINE)``, exit code 3
(``RVIO2_TRACEBACK=1`` re-raises it with the traceback). Ctrl-C at any moment is one line and exit
code 130; SIGTERM one line and 143.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback
from pathlib import Path

from ..errors import DataError, UsageError
from .help import HelpFormatter


class Parser(argparse.ArgumentParser):
    """argparse with a one-line error: ``rvio2 run: error: argument --window: must be … (rvio2 run --help)``."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} ({self.prog} --help)\n")


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every ``finally`` (the output folder's clean-up) runs."""


def _on_sigterm(signum, frame):
    raise Terminated()


def _signal_in_chain(err: BaseException) -> BaseException | None:
    """The KeyboardInterrupt or Terminated behind ``err``, if any: a signal that arrives while a compiled
    (numba) kernel runs surfaces as a SystemError whose cause or context is the signal's exception."""
    seen = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        if isinstance(err, (KeyboardInterrupt, Terminated)):
            return err
        err = err.__cause__ or err.__context__
    return None


def _bad_input_types() -> tuple[type, ...]:
    from factors.effects import EffectError

    from ..sensors import UnknownSensor

    return DataError, UsageError, EffectError, UnknownSensor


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
                     hide="hide_cmd", track="track_cmd", config="config_cmd")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``rvio2`` parser. ``command``: the command of this run; only its module is imported and
    only its options are declared (the other commands by name), so that a run imports what it uses.
    None: every command, in full (``rvio2 --help``)."""
    parser = Parser(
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
    name = _command_of(argv) or "rvio2"
    prog = "rvio2" if name == "rvio2" else f"rvio2 {name}"
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        old_term = signal.signal(signal.SIGTERM, _on_sigterm)
    else:  # only the main thread can take signals (an API user calling main from a thread)
        old_term = None
    import warnings

    from ..errors import DataWarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, DataWarning):
            print(f"{prog}: warning: {message}", file=sys.stderr)
        else:
            default_show(message, category, filename, lineno, file, line)

    default_show = warnings.showwarning
    warnings.showwarning = show
    try:
        from factors.effects import PLUGIN_ERRORS

        if PLUGIN_ERRORS:  # an effect plugin named in RVIO2_EFFECT_PLUGINS that cannot be loaded
            raise UsageError(PLUGIN_ERRORS[0])
        parser = build_parser(None if name == "rvio2" else name)
        args = parser.parse_args(argv)
        if getattr(args, "out_is_folder", False) and args.out is not None:  # before any work
            from ..outputs import check_output_dir

            check_output_dir(args.out, force=args.force)
        if getattr(args, "config", None) is not None:  # the tunables of this run (rvio2_gtsam/options.py)
            from ..options import apply, from_yaml

            apply(from_yaml(args.config))
        code = int(COMMANDS[args.command].run(args) or 0)
        if getattr(args, "out_is_folder", False) and args.out is not None:
            from ..outputs import replaced_words

            note = replaced_words(args.out)
            if note:
                print(f"{prog}: note: {note}", file=sys.stderr)
        return code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted (nothing partial is left in the output folder)", file=sys.stderr)
        return 130
    except Terminated:
        print(f"{prog}: terminated (nothing partial is left in the output folder)", file=sys.stderr)
        return 143
    except SystemExit:  # argparse: --help (0) and its one-line usage errors (2)
        raise
    except (FileNotFoundError, NotADirectoryError, PermissionError, IsADirectoryError) as err:
        print(f"{prog}: error: {err.filename or ''}{': ' if err.filename else ''}{err.strerror or err}", file=sys.stderr)
        return 2
    except Exception as err:
        signal_err = _signal_in_chain(err)  # Ctrl-C or SIGTERM inside a compiled kernel arrives as its cause
        if signal_err is not None:
            word, code = ("interrupted", 130) if isinstance(signal_err, KeyboardInterrupt) else ("terminated", 143)
            print(f"{prog}: {word} (nothing partial is left in the output folder)", file=sys.stderr)
            return code
        if isinstance(err, _bad_input_types()):
            print(f"{prog}: error: {err}", file=sys.stderr)
            return 2
        if os.environ.get("RVIO2_TRACEBACK"):  # a bug, not bad input: one line, and the traceback on request
            raise
        where = traceback.extract_tb(err.__traceback__)[-1]
        print(f"{prog}: internal error: {type(err).__name__}: {err} "
              f"(at {Path(where.filename).name}:{where.lineno}; RVIO2_TRACEBACK=1 shows the traceback; please report it)",
              file=sys.stderr)
        return 3
    finally:
        warnings.showwarning = default_show
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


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
