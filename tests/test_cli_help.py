"""The CLI's help: every option explained, defaults shown once and as typed, an example per command."""

from __future__ import annotations

import argparse
import re
import shlex

import pytest

from lavctl.cli import EXIT_CODES_HELP, build_parser, main

PARSER = build_parser()
SUBPARSERS = next(a for a in PARSER._actions if isinstance(a, argparse._SubParsersAction)).choices


def _help(argv, capsys) -> str:
    with pytest.raises(SystemExit) as info:
        main([*argv, "--help"])
    assert info.value.code == 0
    return capsys.readouterr().out


def _examples(text: str) -> list[str]:
    """The command lines of a help's "example:" section, continuation lines joined."""
    section = text.split("\nexample:\n", 1)[1].split("\n\n", 1)[0]
    return [line.strip() for line in section.replace("\\\n", " ").splitlines() if line.strip()]


@pytest.mark.parametrize("command", sorted(SUBPARSERS))
def test_every_option_has_help_text(command):
    for action in SUBPARSERS[command]._actions:
        assert action.help and action.help != argparse.SUPPRESS and action.help.strip(), (command, action.dest)


@pytest.mark.parametrize("command", sorted(SUBPARSERS))
def test_help_shows_defaults_once_and_as_typed(command, capsys):
    text = _help([command], capsys)
    assert "(default: None)" not in text
    flat = " ".join(text.split())  # argparse wraps lines; a default may straddle two
    for default in re.findall(r"\(default: ([^)]*)\)", flat):
        assert "[" not in default and "(" not in default, (command, default)  # no Python list or tuple syntax
    # One default per option: a hand-written "(default: X)" and argparse's own never both.
    for block in re.split(r"\n  (?=-)", text.split("options:", 1)[1]):
        assert len(re.findall(r"\(default", " ".join(block.split()))) <= 1, (command, block)


@pytest.mark.parametrize("command", sorted(SUBPARSERS))
def test_help_has_a_description_and_an_example_that_parses(command, capsys):
    text = _help([command], capsys)
    assert "\nexample:\n" in text
    assert SUBPARSERS[command].description  # more than the usage line
    examples = _examples(text)
    assert examples and all(line.startswith("lavctl ") for line in examples), examples
    assert any(shlex.split(line)[1] == command for line in examples)
    for line in examples:  # parsed, not run: a usage error would exit 2 here
        args = build_parser().parse_args(shlex.split(line)[1:])
        assert callable(args.func)


def test_top_level_help_lists_the_exit_codes(capsys):
    text = _help([], capsys)
    assert EXIT_CODES_HELP in text  # printed as written, not rewrapped
    for code, meaning in (("0", "success"), ("1", "bad input"), ("2", "usage"), ("130", "SIGINT"),
                          ("143", "SIGTERM")):
        assert re.search(rf"^  {code} .*{meaning}", text, re.M), code


def test_help_never_shows_a_default_twice_for_the_model_option(capsys):
    # The bug the issue reported: "(default: prototype) (default: None)".
    text = " ".join(_help(["simulate"], capsys).split())
    assert text.count("(default: prototype)") == 1


def test_building_the_parser_imports_no_heavy_library():
    """Every command builds the whole parser first: what it imports, every command pays for at its start.

    python-control (1.5 s) and scipy.optimize (0.7 s, through the identification's names in
    ``lavctl identify --help``) load where a command uses them, not here.
    """
    import subprocess
    import sys

    code = ("import sys; from lavctl.cli import build_parser; build_parser(); "
            "print(' '.join(m for m in ('control', 'scipy.optimize', 'matplotlib.pyplot') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == []
