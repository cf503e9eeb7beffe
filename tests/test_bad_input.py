"""The bad-input suite: each case is refused with its exit code, one line naming the culprit, and no damage.

The cases run in-process through :func:`lavctl.cli.main` (see ``tests/refusal.py``);
every one is refused before any flight or fit, so each takes well under a second
after the model's first load. The other ``test_bad_input_*.py`` files hold the
cases of the output paths, the bounds of work and the semantics of the commands.
"""

from __future__ import annotations

import pytest

from .conftest import PROTOTYPE
from .refusal import Refusal, assert_refused

EXAMPLE_CSV = PROTOTYPE.parent.parent / "tests" / "data" / "roll_steps_example.csv"


def edited_model(*replacements, name="m.toml"):
    """A setup writing the prototype with each ``(old, new)`` replaced once, as ``{tmp}/name``."""

    def setup(tmp):
        text = PROTOTYPE.read_text(encoding="utf-8")
        for old, new in replacements:
            assert text.count(old) == 1, old
            text = text.replace(old, new)
        (tmp / name).write_text(text, encoding="utf-8")

    return setup


def text_file(name, text):
    def setup(tmp):
        (tmp / name).write_text(text, encoding="utf-8")

    return setup


def example_csv(name="e.csv", edit=None):
    """A setup copying the shipped roll experiment, with ``edit(lines) -> lines`` applied."""

    def setup(tmp):
        lines = EXAMPLE_CSV.read_text(encoding="utf-8").splitlines()
        (tmp / name).write_text("\n".join(edit(lines) if edit else lines) + "\n", encoding="utf-8")

    return setup


def _cell(lines, row, col, value):
    cells = lines[row].split(",")
    cells[col] = value
    return [*lines[:row], ",".join(cells), *lines[row + 1:]]


MODEL = ("--model", "{tmp}/m.toml")

CASES = [
    # -- usage (argparse, exit 2) --
    Refusal("abbreviated option", ("simulate", "--pattern", "1", "--dur", "5"), ("--dur",), code=2),
    Refusal("pattern out of Table 4", ("simulate", "--pattern", "9"), ("--pattern", "9"), code=2),
    Refusal("ref not a number", ("simulate", "--ref", "pitch=abc"), ("--ref", "abc"), code=2),
    Refusal("ref unknown axis", ("simulate", "--ref", "spin=5"), ("--ref", "spin"), code=2),
    Refusal("ref empty", ("simulate", "--ref", ""), ("--ref",), code=2),
    Refusal("ref repeated axis", ("simulate", "--ref", "pitch=5,pitch=3"), ("--ref", "pitch"), code=2),
    Refusal("duration nan", ("simulate", "--ref", "pitch=5", "--duration", "nan"), ("--duration", "nan"), code=2),
    Refusal("dt negative", ("simulate", "--ref", "pitch=5", "--dt", "-1"), ("--dt", "-1"), code=2),
    Refusal("verify count zero", ("simulate", "--pattern", "1", "--verify-allocation", "0"),
            ("--verify-allocation",), code=2),
    Refusal("verify count fractional", ("simulate", "--pattern", "1", "--verify-allocation", "2.5"),
            ("--verify-allocation", "2.5"), code=2),
    Refusal("allocation misspelt", ("simulate", "--pattern", "1", "--allocation", "rules"),
            ("--allocation", "rules"), code=2),
    Refusal("prev wrong count", ("allocate", "--gx", "0", "--gy", "0", "--prev", "1,2,3"), ("--prev", "8"), code=2),
    Refusal("gx nan", ("allocate", "--gx", "nan", "--gy", "0"), ("--gx", "nan"), code=2),
    Refusal("identify axis pitch", ("identify", "--axis", "pitch", "x.csv"), ("--axis", "pitch"), code=2),
    Refusal("initial not a number", ("identify", "x.csv", "--axis", "yaw", "--initial", "Kt=abc"),
            ("--initial", "abc"), code=2),
    Refusal("unknown profile", ("synth-leg-data", "out", "--axis", "yaw", "--profiles", "foo"),
            ("--profiles", "foo"), code=2),
    Refusal("drop not a fraction", ("synth-leg-data", "out", "--axis", "yaw", "--drop", "1.5"),
            ("--drop", "1.5"), code=2),
    Refusal("tune unknown axis", ("tune", "spin"), ("spin",), code=2),
    Refusal("tune negative gm", ("tune", "pitch", "--gm", "-3"), ("--gm", "-3"), code=2),
    Refusal("tune pm nan", ("tune", "pitch", "--pm", "nan"), ("--pm", "nan"), code=2),
    Refusal("gyro noise negative", ("analyze", "--gyro-noise", "-1"), ("--gyro-noise",), code=2),
    Refusal("no command", (), ("COMMAND",), code=2),
    Refusal("model path empty", ("params", "--model", ""), ("--model", "empty path"), code=2),
    Refusal("gains path empty", ("analyze", "--gains", ""), ("--gains", "empty path"), code=2),
    Refusal("profile twice", ("synth-leg-data", "out", "--axis", "roll", "--profiles", "steps,steps"),
            ("--profiles", "'steps' is listed twice"), code=2),
    Refusal("synth too short", ("synth-leg-data", "out", "--axis", "roll", "--duration", "1"),
            ("--duration 1 s", "more than 1 s")),
    # -- arguments the commands check (exit 1) --
    Refusal("duration below dt", ("simulate", "--ref", "pitch=5", "--duration", "1e-4"), ("--duration", "--dt")),
    Refusal("too many verify solves", ("simulate", "--pattern", "2", "--verify-allocation", "1000000"),
            ("--verify-allocation 1000000", "from 1 to 20000")),
    Refusal("gx beyond 1 m", ("allocate", "--gx", "2", "--gy", "0"), ("--gx", "1 m")),
    Refusal("gy beyond 1 m", ("allocate", "--gx", "0", "--gy", "-1e300"), ("--gy", "1 m")),
    Refusal("free unknown name", ("identify", "{tmp}/e.csv", "--axis", "roll", "--free", "Kt,Zz"),
            ("--free", "'Zz'"), setup=example_csv()),
    Refusal("free near miss", ("identify", "{tmp}/e.csv", "--axis", "roll", "--free", "Kx"),
            ("--free", "did you mean 'Kt'"), setup=example_csv()),
    Refusal("free twice", ("identify", "{tmp}/e.csv", "--axis", "roll", "--free", "Kt,kt"),
            ("--free", "twice"), setup=example_csv()),
    Refusal("initial unknown name", ("identify", "{tmp}/e.csv", "--axis", "roll", "--initial", "Qq=1"),
            ("--initial", "'Qq'"), setup=example_csv()),
    Refusal("initial twice", ("identify", "{tmp}/e.csv", "--axis", "roll", "--initial", "Kt=0.2,Kt=0.3"),
            ("--initial", "twice"), setup=example_csv()),
    Refusal("initial infinite", ("identify", "{tmp}/e.csv", "--axis", "roll", "--initial", "Kt=inf"),
            ("--initial", "Kt: must be finite, got inf"), code=2, setup=example_csv()),
    Refusal("initial subnormal", ("identify", "{tmp}/e.csv", "--axis", "roll", "--initial", "Ksd=1e-320"),
            ("--initial", "Ksd: 1e-320 is subnormal"), code=2, setup=example_csv()),
    Refusal("same data twice", ("identify", "{tmp}/e.csv", "{tmp}/./e.csv", "--axis", "roll"),
            ("e.csv", "twice"), setup=example_csv()),
    Refusal("write-model exists", ("identify", "{tmp}/e.csv", "--axis", "roll", "--write-model", "{tmp}/m.toml"),
            ("m.toml", "--force"), setup=lambda t: (example_csv()(t), edited_model()(t))),
    Refusal("plot unknown format", ("identify", "{tmp}/e.csv", "--axis", "roll", "--plot", "{tmp}/p.xyz"),
            ("--plot", "p.xyz", "xyz"), setup=example_csv()),
    # -- missing and unreadable files --
    Refusal("model missing", ("params", "--model", "nofile.toml"), ("nofile.toml",)),
    Refusal("model is a folder", ("params", "--model", "."), (".", "is a folder, not a model file")),
    Refusal("data missing", ("identify", "nofile.csv", "--axis", "yaw"), ("nofile.csv",)),
    Refusal("gains missing (analyze)", ("analyze", "--gains", "nofile.toml"), ("nofile.toml",)),
    Refusal("gains missing (simulate)", ("simulate", "--pattern", "1", "--gains", "nofile.toml"), ("nofile.toml",)),
    Refusal("gains missing (report)", ("report", "--gains", "nofile.toml", "--out", "{tmp}/r"), ("nofile.toml",)),
    # -- model files (the loader names the file and the key) --
    Refusal("negative mass", ("params", *MODEL),
            ("m.toml", "leg.link_b.mass", "-45"), setup=edited_model(("value = 45, unit", "value = -45, unit"))),
    Refusal("unknown key near miss", ("trim", *MODEL), ("m.toml", "masss"),
            setup=edited_model(("[body]\nmass", "[body]\nmasss = 3\nmass"))),
    Refusal("unit wrong kind", ("params", *MODEL), ("m.toml", "body.mass", "kg*m^2"),
            setup=edited_model(('value = 526, unit = "g"', 'value = 526, unit = "kg*m^2"'))),
    Refusal("value not a number", ("params", *MODEL), ("m.toml", "body.mass"),
            setup=edited_model(("value = 526,", 'value = "heavy",'))),
    Refusal("value nan", ("params", *MODEL), ("m.toml", "body.mass"),
            setup=edited_model(("value = 526,", "value = nan,"))),
    Refusal("invalid toml", ("params", *MODEL), ("m.toml", "line"),
            setup=edited_model(("[body]\n", "[body\n"))),
    Refusal("missing key", ("simulate", "--pattern", "1", *MODEL), ("m.toml", "body.mass"),
            setup=edited_model(('mass = { value = 526, unit = "g", source = "Table 1 (830 g in all) less four legs '
                                'of 76 g each" }\n', ""))),
    Refusal("bad model for allocate", ("allocate", "--gx", "0", "--gy", "0", *MODEL), ("m.toml", "leg.link_b.mass"),
            setup=edited_model(("value = 45, unit", "value = -45, unit"))),
    Refusal("bad model for identify", ("identify", "{tmp}/e.csv", "--axis", "roll", *MODEL),
            ("m.toml", "leg.link_b.mass"),
            setup=lambda t: (example_csv()(t), edited_model(("value = 45, unit", "value = -45, unit"))(t))),
    # -- experiment files (the reader names the file, the row and the column) --
    Refusal("csv missing column", ("identify", "{tmp}/e.csv", "--axis", "roll"), ("e.csv", "led2_y_px"),
            setup=example_csv(edit=lambda ls: [",".join(ln.split(",")[:-1]) for ln in ls])),
    Refusal("csv cell not a number", ("identify", "{tmp}/e.csv", "--axis", "roll"), ("e.csv", "row", "led1_x_px"),
            setup=example_csv(edit=lambda ls: _cell(ls, 10, 2, "abc"))),
    Refusal("csv time backwards", ("identify", "{tmp}/e.csv", "--axis", "roll"), ("e.csv", "t_s"),
            setup=example_csv(edit=lambda ls: [*ls[:10], ls[11], ls[10], *ls[12:]])),
    Refusal("csv empty", ("identify", "{tmp}/e.csv", "--axis", "roll"), ("e.csv",), setup=text_file("e.csv", "")),
    Refusal("csv header only", ("identify", "{tmp}/e.csv", "--axis", "roll"), ("e.csv",),
            setup=example_csv(edit=lambda ls: ls[:1])),
]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_refused(case, tmp_path):
    assert_refused(case, tmp_path)


def test_case_ids_are_unique():
    ids = [c.id for c in CASES]
    assert len(ids) == len(set(ids))
