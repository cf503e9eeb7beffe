"""Every numeric option's range (lavctl.bounds.OPTION_RANGES), tested at both ends, generated from the table.

An option joins these tests by being declared in the table, and the first test fails for a
numeric option that is not: a new option cannot be left unbounded by forgetting it. Each end
is tried just outside (refused in one line naming the option and its range, nothing written)
and at or just inside (accepted by the range check, which runs before any work; nothing is
flown here).
"""

from __future__ import annotations

import argparse
import math

import pytest

from lavctl.bounds import OPTION_RANGES, Range, bounds_table, shown
from lavctl.cli import build_parser
from lavctl.cli._args import check_ranges

from .conftest import REPO
from .refusal import Refusal, assert_refused

#: The least a command needs to parse (its required arguments); the option under test comes after.
BASE = {
    "simulate": ["simulate", "--pattern", "1"],
    "allocate": ["allocate", "--gx", "0", "--gy", "0"],
    "tune": ["tune", "roll"],
    "sweep": ["sweep", "spec.toml"],
    "analyze": ["analyze"],
    "identify": ["identify", "data.csv", "--axis", "roll"],
    "synth-leg-data": ["synth-leg-data", "out", "--axis", "roll"],
}


def _subparsers():
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def _numeric(action) -> bool:
    """An option taking one number: its argparse type turns "1" into an int or a float (choices aside)."""
    if action.choices is not None or action.type is None or not action.option_strings:
        return False
    try:
        return isinstance(action.type("1"), (int, float))
    except (argparse.ArgumentTypeError, ValueError, TypeError):
        return False


def test_every_numeric_option_of_every_command_has_a_range():
    missing = [f"{name} {a.option_strings[0]}" for name, sub in _subparsers().items() for a in sub._actions
               if _numeric(a) and a.option_strings[0] not in OPTION_RANGES.get(name, {})]
    assert not missing, f"numeric options with no range in lavctl.bounds.OPTION_RANGES: {missing}"
    assert set(OPTION_RANGES) <= set(_subparsers())  # the table names real commands (options: build_parser)


def test_every_default_lies_in_its_range():
    for name, sub in _subparsers().items():
        for action in sub._actions:
            r = OPTION_RANGES.get(name, {}).get(action.option_strings[0] if action.option_strings else "")
            if r is not None and action.default is not None:
                value = action.type(action.default) if isinstance(action.default, str) else action.default
                assert r.problem(value) is None, f"{name} {action.option_strings[0]} default {action.default!r}"


def _outside(r: Range) -> list[tuple[str, float]]:
    """Values just beyond each end."""
    step = 1.0 if r.integer else None
    low = r.low if r.low_open else r.low - (step or max(abs(r.low), 1.0) * 1e-6)
    high = r.upper if r.high_open else r.upper + (step or max(abs(r.upper), 1.0) * 1e-6)
    return [("low", low), ("high", high)]


def _inside(r: Range) -> list[tuple[str, float]]:
    """Values at each end, or just inside an open one."""
    low = r.low + max(abs(r.low), 1.0) * 1e-6 if r.low_open else r.low
    high = r.upper * (1 - 1e-6) if r.high_open else r.upper
    return [("low", low), ("high", high)]


def _text(value: float, r: Range) -> str:
    return str(int(value)) if r.integer else repr(float(value))


def _cases(which):
    for command, options in OPTION_RANGES.items():
        for option, r in options.items():
            for end, value in which(r):
                yield pytest.param(command, option, r, value, id=f"{command} {option} {end}")


def _argparse_refuses(command: str, option: str, text: str) -> bool:
    sub = _subparsers()[command]
    action = next(a for a in sub._actions if option in a.option_strings)
    try:
        action.type(text)
    except argparse.ArgumentTypeError:
        return True
    return False


@pytest.mark.parametrize("command, option, r, value", list(_cases(_outside)))
def test_a_value_beyond_either_end_is_refused_in_one_line(tmp_path, command, option, r, value):
    text = _text(value, r)
    # The argparse type refuses what is no number of the right sign (exit 2, naming the option);
    # the range refuses the rest after parsing and before any work (exit 1, naming it and the range).
    usage = _argparse_refuses(command, option, text)
    names = (option,) if usage else (f"{option} {shown(int(value) if r.integer else value)}: must be {r.text()}",)
    case = Refusal(f"{command} {option}", (*BASE[command], f"{option}={text}"), names, code=2 if usage else 1)
    assert_refused(case, tmp_path)


@pytest.mark.parametrize("command, option, r, value", list(_cases(_inside)))
def test_a_value_at_either_end_passes_the_range_check(command, option, r, value):
    parser = build_parser()
    args = parser.parse_args([*BASE[command], f"{option}={_text(value, r)}"])
    check_ranges(args)  # raises for a value outside


def _zero_accepted():
    for command, options in OPTION_RANGES.items():
        for option, r in options.items():
            if not r.integer and r.problem(0.0) is None:
                yield pytest.param(command, option, r, id=f"{command} {option}")


@pytest.mark.parametrize("command, option, r", list(_zero_accepted()))
def test_a_negative_zero_is_zero_or_refused_by_its_sign(command, option, r):
    """-0.0 where 0 is accepted is taken as 0 (nothing downstream prints "-0" or divides to -inf);
    where the range is open at 0, it is refused like 0 (test above: argparse or the range)."""
    parser = build_parser()
    args = parser.parse_args([*BASE[command], f"{option}=-0.0"])
    check_ranges(args)
    dest = args.range_dests[option]
    value = getattr(args, dest)
    assert value == 0.0 and math.copysign(1.0, value) == 1.0
    assert math.copysign(1.0, r.check(-0.0, option)) == 1.0


def test_the_ranges_refuse_what_is_no_float_before_comparing():
    r = OPTION_RANGES["tune"]["--settling"]
    # A valid TOML or JSON integer that no float holds, a subnormal, NaN: named, never compared.
    assert r.problem(10**400) == "an integer of 401 digits is too large for a float (at most about 1.8e308)"
    assert "subnormal" in r.problem(5e-324)
    assert r.problem(math.nan) == "must be finite, got nan"
    assert r.problem(True).startswith("expected a number, got bool")
    assert r.problem(100) is None and r.problem(100.0000001) == "must be in (0, 100] s, got 100"


def test_docs_cli_md_holds_the_table_of_bounds():
    text = (REPO / "docs" / "cli.md").read_text(encoding="utf-8")
    assert bounds_table() in text, "docs/cli.md's table of bounds differs from lavctl.bounds.bounds_table()"
