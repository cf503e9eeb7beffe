"""What the commands share on the command line: argparse types and the shared options.

- the help formatter (:class:`HelpFormatter`) and :func:`add_subcommand`, the subparser every
  command's ``add_parser`` starts from (a description, and an "example:" epilog);
- argparse types: :func:`path_arg`, the finite numbers (:func:`positive_float`, ...),
  :func:`positive_int`, :func:`parse_names`; and the negative-number pattern
  (:data:`NEGATIVE_NUMBER`) every parser is given;
- the shared options: ``--model``, ``--json``, ``--gains`` (Table 3 by default) and the LED
  camera's ``--led-zero``/``--led-sense``;
- :func:`check_writable`: an output file refused before any work;
- :func:`range_dests` and :func:`check_ranges`: every numeric option within its range
  (:data:`lavctl.bounds.OPTION_RANGES`), checked after parsing and before any work.

A type or option only one command takes lives in that command's module.
"""

from __future__ import annotations

import argparse
import math
import re
import textwrap

from ..bounds import OPTION_RANGES, shown
from ..errors import LavctlError
from ..vehicle import DEFAULT_MODEL

_NUMBER = r"(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?"
# A negative number, or a comma list of numbers starting with one (--prev -5,0,...).
NEGATIVE_NUMBER = re.compile(rf"^-{_NUMBER}(,\s*[-+]?{_NUMBER})*$")


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Defaults shown once, except the empty ones ("default: None" tells a reader nothing).

    Descriptions and epilogs are printed as written (RawDescription), so that the examples
    and the exit-code table keep their lines; option help is still wrapped to the terminal.
    """

    def _get_help_string(self, action):
        if action.default is None or action.default is False:
            return action.help
        return super()._get_help_string(action)


def add_subcommand(sub, name: str, summary: str, description: str, examples: str) -> argparse.ArgumentParser:
    """A subparser whose --help opens with ``description`` and ends with an "example:" section."""
    return sub.add_parser(
        name,
        help=summary,
        description=textwrap.dedent(description).strip("\n"),
        epilog="example:\n" + textwrap.indent(textwrap.dedent(examples).strip("\n"), "  ")
        + "\n\nreference: docs/cli.md",
        formatter_class=HelpFormatter,
    )


def path_arg(text: str) -> str:
    """A file path as typed; an empty one is a usage error (it would mean the current folder)."""
    if not text:
        raise argparse.ArgumentTypeError("empty path")
    return text


def _number_type(test, what: str):
    """An argparse type: a finite float passing ``test``, else a message saying it must be ``what``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not (math.isfinite(value) and test(value)):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value

    return parse


positive_float = _number_type(lambda v: v > 0, "a positive finite number")


def _whole_number(minimum: int, words: str):
    """An argparse type: a whole number of at least ``minimum``, written as one ("3", not "3.0")."""
    def parse(text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"must be {words}, got {text!r}")
        return value

    return parse


#: A whole number of at least 1.
positive_int = _whole_number(1, "a positive integer")
#: A random seed, a whole number of at least 0 (its upper end: :data:`lavctl.bounds.OPTION_RANGES`).
seed_arg = _whole_number(0, "a whole number, 0 or more")


nonnegative_float = _number_type(lambda v: v >= 0, "a finite number >= 0")
finite_float = _number_type(lambda v: True, "finite")
fraction_arg = _number_type(lambda v: 0 <= v < 1, "a fraction in [0, 1)")
phase_margin = _number_type(lambda v: 0 < v < 180, "a phase margin in (0, 180) deg")


def parse_names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected a comma-separated list of names")
    return names


def model_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model",
        type=path_arg,
        metavar="PATH",
        default=None,
        help=f"vehicle description file, or the name of a built-in model (default: {DEFAULT_MODEL})",
    )


def led_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--led-zero", type=finite_float, default=0.0, metavar="DEG",
                        help="image direction LED 1 -> LED 2 at zero leg angle, deg counter-clockwise from +x")
    parser.add_argument("--led-sense", type=int, choices=(1, -1), default=1,
                        help="+1 if the leg angle grows counter-clockwise in the image")


def json_argument(parser: argparse.ArgumentParser, help: str = "machine-readable output") -> None:
    """``--json``: the command prints one JSON document instead of text."""
    parser.add_argument("--json", action="store_true", help=help)


def gains_argument(parser: argparse.ArgumentParser) -> None:
    """``--gains FILE``, the model file's Table 3 by default (``tune`` has its own wording)."""
    parser.add_argument("--gains", type=path_arg, metavar="FILE", default=None,
                        help="TOML gains file: [pitch], [roll], [yaw] tables of kp, kd and optionally tf "
                             "(default: the model file's Table 3)")


def check_writable(path, inputs=(), option: str = "--out"):
    """Refuse, before any work, an output file path (see :func:`lavctl.fileio.check_output_file`)."""
    from ..fileio import check_output_file

    return check_output_file(path, inputs=inputs, option=option)


def range_dests(command: str, parser: argparse.ArgumentParser) -> dict[str, str]:
    """``{option: dest}`` for the command's ranged options (:data:`lavctl.bounds.OPTION_RANGES`).

    Raises ``KeyError`` for a ranged option the parser lacks: the table names only real options.
    """
    dests = {o: a.dest for a in parser._actions for o in a.option_strings}
    return {option: dests[option] for option in OPTION_RANGES.get(command, {})}


def check_ranges(args: argparse.Namespace) -> None:
    """Refuse a numeric option outside its range, in one line naming it, the range and why; -0.0 becomes 0."""
    ranges = OPTION_RANGES.get(getattr(args, "command", None), {})
    for option, dest in getattr(args, "range_dests", {}).items():
        value = getattr(args, dest)
        if value is None:
            continue
        problem = ranges[option].problem(value, got=False)
        if problem:
            raise LavctlError(f"{option} {shown(value)}: {problem} ({ranges[option].why})")
        if isinstance(value, float):
            setattr(args, dest, value + 0.0)  # -0.0 is 0: no option's meaning has a signed zero
