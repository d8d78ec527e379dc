"""``--help`` reads as plain words: no reStructuredText markup, no reference to files outside the
repository, every option explained, defaults shown, and the effects with their value counts and units."""
from __future__ import annotations

import pytest

from factors.effects import EFFECTS
from rvio2_gtsam.cli.main import COMMANDS, build_parser

SUBCOMMANDS = [c for c in COMMANDS if c not in ("import", "export")] + ["import eqvio", "import bag", "export bag"]


def _help(capsys, argv) -> str:
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args([*argv, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_help_is_plain(capsys, command):
    text = _help(capsys, command.split())
    assert "``" not in text and "CONVENTIONS" not in text and "../shared" not in text
    options = [line for line in text.splitlines() if line.startswith("  --") and line.strip() != "--help"]
    for line in options:
        name = line.split()[0]
        # an option's help follows on the same line or the next: an option listed alone with nothing after it
        # would be unexplained
        assert name == "-h," or len(line.split()) > 1 or text.split(line, 1)[1].splitlines()[1].startswith(" " * 10), line


def test_defaults_and_effects_are_shown(capsys):
    text = _help(capsys, ["run"])
    assert "(default: smoother)" in text or "default: smoother" in text
    assert "(default: auto)" in text
    for name, e in EFFECTS.items():
        assert f"{name}: {e.dim} value" in text
    assert "time_offset: 1 value (t_d) [s]" in text


def test_a_bug_is_one_line_with_exit_code_3_and_the_traceback_on_request(monkeypatch):
    """No traceback reaches a user: an unexpected exception inside a command is one line naming the
    exception and where it was raised, exit code 3; RVIO2_TRACEBACK=1 re-raises it."""
    import pytest
    from conftest import rvio2

    from rvio2_gtsam.cli import check_cmd

    def broken(args):
        raise RuntimeError("a planted bug")

    monkeypatch.setattr(check_cmd, "run", broken)
    monkeypatch.delenv("RVIO2_TRACEBACK", raising=False)
    r = rvio2("check", "anything")
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 3 and len(lines) == 1, r.stderr
    assert "rvio2 check: internal error: RuntimeError: a planted bug" in lines[0] and "test_cli_help.py:" in lines[0]
    monkeypatch.setenv("RVIO2_TRACEBACK", "1")
    with pytest.raises(RuntimeError, match="a planted bug"):
        rvio2("check", "anything")


@pytest.mark.parametrize("argv", [["diagnose", "data", "--out", "d", "--with", "time_offset", "--workers", "2"],
                                  ["run", "data", "--estimator", "filter", "--out", "r"],
                                  ["simulate", "--out", "s", "--duration", "9"]])
def test_the_parser_of_one_command_reads_what_the_full_parser_reads(argv):
    """main() declares only the named command's options (cli/main.build_parser(command)): the same namespace."""
    from rvio2_gtsam.cli.main import _command_of

    assert _command_of(argv) == argv[0]
    assert vars(build_parser(argv[0]).parse_args(argv)) == vars(build_parser().parse_args(argv))


def test_bad_input_to_diagnose_is_one_line_and_no_warning(tmp_path):
    """``rvio2 diagnose`` with an unknown effect: its worker pool has started and is terminated; the
    program (cli.main:entry, as the console script runs it) prints the one error line and exits 2, with
    no warning of multiprocessing's resource tracker after it."""
    import subprocess
    import sys

    code = "import sys; sys.argv[0] = 'rvio2'; from rvio2_gtsam.cli.main import entry; entry()"
    proc = subprocess.run([sys.executable, "-c", code, "diagnose", str(tmp_path), "--with", "bogus", "--out",
                           str(tmp_path / "out")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip().splitlines()[0]], proc.stderr
    assert proc.stderr.startswith("rvio2 diagnose: error: unknown effect 'bogus'"), proc.stderr
    assert not (tmp_path / "out").exists()


def test_every_option_of_every_command_says_what_it_is_without_section_numbers_or_module_paths():
    """Plain help: each argument has a help text; no "§", no module path (rvio2_gtsam/…, rvio2_gtsam.…)
    in any command's --help; run and diagnose name effects (--with NAME), they take no values."""
    import argparse
    import re

    from rvio2_gtsam.cli.main import build_parser

    missing, texts = [], []

    def walk(parser, prefix):
        texts.append(parser.format_help())
        for a in parser._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sp in a.choices.items():
                    walk(sp, prefix + [name])
            elif a.dest != "help" and not (a.help or "").strip():
                missing.append(f"{' '.join(prefix)} {a.option_strings or a.dest}")

    walk(build_parser(None), ["rvio2"])
    assert not missing, missing
    for text in texts:
        assert "§" not in text and not re.search(r"rvio2_gtsam[/.]", text), text[:300]
    run = build_parser("run")._subparsers._group_actions[0].choices["run"].format_help()
    assert "--with NAME" in run and "NAME=VALUE" not in run
