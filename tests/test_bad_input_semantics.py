"""Bad input for the semantics part of issue 15: gains files, --prev, identify's data, tuning targets, the envelope.

Each case runs the CLI in-process in an empty folder holding only the files the case writes, and asserts: the
exit code (1 for bad input, 2 for argparse's usage errors), one line on stderr naming the file, key, row or
option, no traceback, and that no file in the folder changed (hashed before and after).
"""

from __future__ import annotations

import csv
import hashlib
from pathlib import Path

import pytest

from lavctl.cli import main

from .conftest import REPO

EXAMPLE = REPO / "tests" / "data" / "roll_steps_example.csv"

GOOD_GAINS = "[pitch]\nkp = 1.0\nkd = 0.5\n[roll]\nkp = 0.2\nkd = 0.3\n[yaw]\nkp = 0.1\nkd = 0.2\n"


def _gains(text):
    def make(folder: Path) -> str:
        (folder / "gains.toml").write_text(text, encoding="utf-8")
        return "gains.toml"

    return make


def _replace(old, new):
    assert GOOD_GAINS.count(old) == 1, old  # a case must edit exactly one place
    return _gains(GOOD_GAINS.replace(old, new))


def _binary_gains(folder: Path) -> str:
    (folder / "gains.toml").write_bytes(b"\xff\xfe[pitch]\x00")
    return "gains.toml"


def _gains_folder(folder: Path) -> str:
    (folder / "gains_dir").mkdir()
    return "gains_dir"


def _missing(folder: Path) -> str:
    return "no_such_gains.toml"


def _empty(folder: Path) -> str:
    return ""


def _example_rows():
    with EXAMPLE.open(newline="") as fh:
        return list(csv.reader(fh))


def _frame(rows, after):
    return next(i for i in range(after, len(rows)) if rows[i][2].strip())


def _write_rows(folder: Path, rows, name="exp.csv") -> str:
    with (folder / name).open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    return name


def _led_swap(folder: Path) -> str:
    rows = _example_rows()
    r = rows[_frame(rows, 60)]
    r[2], r[3], r[4], r[5] = r[4], r[5], r[2], r[3]
    return _write_rows(folder, rows)


def _led_swap_row() -> int:
    return _frame(_example_rows(), 60) + 1  # the file's line number (the header is line 1)


def _absurd_led(folder: Path) -> str:
    rows = _example_rows()
    rows[_frame(rows, 80)][4] = "1e7"
    return _write_rows(folder, rows)


def _absurd_led_row() -> int:
    return _frame(_example_rows(), 80) + 1


ANGLES = "t_s,theta_ref_deg,theta_deg\n0.0,0.0,0.01\n0.0333,0.0,-0.02\n0.05,10.0,\n0.0667,10.0,3.5\n0.1,10.0,8.9\n"


def _angles(old, new):
    def make(folder: Path) -> str:
        assert ANGLES.count(old) == 1, old
        (folder / "exp.csv").write_text(ANGLES.replace(old, new), encoding="utf-8")
        return "exp.csv"

    return make


def _twins(folder: Path) -> list[str]:
    for name in ("a.csv", "b.csv"):
        (folder / name).write_bytes(EXAMPLE.read_bytes())
    return ["a.csv", "b.csv"]


def _sim(make):
    return lambda f: ["simulate", "--pattern", "1", "--duration", "0.5", "--gains", make(f)]


def _ident(make):
    def argv(folder):
        data = make(folder)
        return ["identify", "--axis", "roll", *(data if isinstance(data, list) else [data])]

    return argv


def _prev(angles):
    return lambda f: ["allocate", "--gx", "0.002", "--gy", "0", f"--prev={angles}"]  # "-31,..." is no option


def _tune(*extra):
    return lambda f: ["tune", "roll", *extra]


# (id, argv maker, exit code, regex the one stderr line must match)
CASES = [
    # Gains files: strict like model files.
    ("gains-table-typo", _sim(_replace("[roll]", "[rol]")), 1,
     r"gains\.toml: \[rol\]: unknown table \(did you mean 'roll'\?\)"),
    ("gains-key-typo", _sim(_replace("kd = 0.5", "kdd = 0.5")), 1,
     r"gains\.toml: pitch\.kdd: unknown key \(did you mean 'kd'\?\)"),
    ("gains-key-case", _sim(_replace("kd = 0.3", "kd = 0.3\nTf = 0.1")), 1,
     r"gains\.toml: roll\.Tf: unknown key \(did you mean 'tf'\?\)"),
    ("gains-missing-key", _sim(_replace("kd = 0.2\n", "")), 1, r"gains\.toml: yaw\.kd: missing \(N\*m\*s/rad\)"),
    ("gains-missing-table", _sim(_replace("[yaw]\nkp = 0.1\nkd = 0.2\n", "")), 1, r"gains\.toml: \[yaw\]: missing"),
    ("gains-string", _sim(_replace("kp = 1.0", "kp = '1.0'")), 1,
     r"gains\.toml: pitch\.kp: expected a number of N\*m/rad, got str '1\.0'"),
    ("gains-bool", _sim(_replace("kp = 0.2", "kp = true")), 1, r"gains\.toml: roll\.kp: expected a number .* got bool"),
    ("gains-nan", _sim(_replace("kd = 0.3", "kd = nan")), 1, r"gains\.toml: roll\.kd: must be finite, got nan"),
    ("gains-inf", _sim(_replace("kp = 0.1", "kp = inf")), 1, r"gains\.toml: yaw\.kp: must be finite, got inf"),
    ("gains-negative", _sim(_replace("kp = 1.0", "kp = -1.0")), 1,
     r"gains\.toml: pitch\.kp: must not be negative, got -1\.0 N\*m/rad"),
    ("gains-negative-tf", _sim(_replace("kd = 0.2", "kd = 0.2\ntf = -0.01")), 1,
     r"gains\.toml: yaw\.tf: must not be negative, got -0\.01 s"),
    ("gains-not-toml", _sim(_replace("kd = 0.3", "kd = = 0.3")), 1,
     r"gains\.toml: not valid TOML: .*\(at line 6, column 6\)"),
    ("gains-top-level-key", _sim(_gains("kp = 3\n" + GOOD_GAINS)), 1, r"gains\.toml: kp: unknown key"),
    ("gains-axis-not-table", _sim(_gains("yaw = 3\n" + GOOD_GAINS.split("[yaw]")[0])), 1,
     r"gains\.toml: yaw: expected a table \[yaw\] of kp, kd, tf, got int"),
    ("gains-binary", _sim(_binary_gains), 1, r"gains\.toml: not a UTF-8 text file"),
    ("gains-folder", _sim(_gains_folder), 1, r"gains_dir: is a folder, not a gains file"),
    ("gains-missing-file", _sim(_missing), 1, r"no_such_gains\.toml: no such gains file"),
    ("gains-empty-path", _sim(_empty), 2, r"argument --gains: empty path"),
    ("analyze-gains-typo", lambda f: ["analyze", "--gains", _replace("[pitch]", "[ptich]")(f)], 1,
     r"gains\.toml: \[ptich\]: unknown table \(did you mean 'pitch'\?\)"),
    ("report-gains-empty-path", lambda f: ["report", "--gains", "", "--out", "r"], 2, r"argument --gains: empty path"),
    ("tune-gains-negative", lambda f: ["tune", "roll", "--gains", _replace("kd = 0.3", "kd = -0.3")(f)], 1,
     r"gains\.toml: roll\.kd: must not be negative"),
    # --prev beyond the joints' ranges.
    ("prev-yaw-beyond", _prev("0,40,0,0,0,0,0,0"), 1,
     r"--prev: yaw FR = 40 deg is outside the yaw joint's range \[-30, 30\] deg"),
    ("prev-yaw-below", _prev("-31,0,0,0,0,0,0,0"), 1, r"--prev: yaw FL = -31 deg is outside the yaw joint's range"),
    ("prev-roll-beyond", _prev("0,0,0,0,0,0,0,-100"), 1,
     r"--prev: roll RR = -100 deg is outside the roll joint's range \[-90, 90\] deg"),
    ("prev-roll-rl", _prev("0,0,0,0,0,0,95,0"), 1, r"--prev: roll RL = 95 deg is outside the roll joint's range"),
    # identify: data no leg gives, with the row named.
    ("identify-led-swap", _ident(_led_swap), 1,
     rf"exp\.csv: row {_led_swap_row()}: the angle jumps by [+-]1\d\d deg: LED 1 and LED 2 swapped in this frame"),
    ("identify-absurd-led", _ident(_absurd_led), 1,
     rf"exp\.csv: row {_absurd_led_row()}: the two LEDs are 9\.999e\+06 px apart against .* a coordinate is wrong"),
    ("identify-angle-spike", _ident(_angles("0.0667,10.0,3.5", "0.0667,10.0,1e300")), 1,
     r"exp\.csv: row 5: the angle jumps by \+1e\+300 deg in this frame and back in the next \(row 6\)"),
    ("identify-angle-jump", _ident(_angles("0.1,10.0,8.9", "0.1,10.0,-250")), 1,
     r"exp\.csv: row 6: the angle jumps by -253\.5 deg in 33 ms since the frame in row 5"),
    ("identify-reference-beyond-turn", _ident(_angles("0.05,10.0,", "0.05,1e9,")), 1,
     r"exp\.csv: row 4: column 'theta_ref_deg': 1e\+09 deg is more than a full turn"),
    ("identify-twin-files", _ident(_twins), 1,
     r"b\.csv: byte-identical to a\.csv: the same experiment given twice"),
    # The flight envelope: roll as pitch.
    ("simulate-roll-reference-beyond", lambda f: ["simulate", "--ref", "roll=85", "--duration", "0.5"], 1,
     r"roll reference 85 deg is at or beyond the 80 deg limit of the flight envelope"),
    # Tuning targets: argparse refuses them (usage errors, exit 2), naming the option.
    ("tune-pm-zero", _tune("--pm", "0"), 2, r"argument --pm: must be a phase margin in \(0, 180\) deg, got '0'"),
    ("tune-pm-over", _tune("--pm", "200"), 2, r"argument --pm: must be a phase margin in \(0, 180\) deg"),
    ("tune-pm-nan", _tune("--pm", "nan"), 2, r"argument --pm: must be a phase margin in \(0, 180\) deg, got 'nan'"),
    ("tune-gm-negative", _tune("--gm", "-1"), 2, r"argument --gm: must be a finite number >= 0, got '-1'"),
    ("tune-settling-negative", _tune("--settling", "-1"), 2, r"argument --settling: must be a positive finite number"),
    ("tune-wc-inf", _tune("--wc", "inf"), 2, r"argument --wc: must be a positive finite number, got 'inf'"),
]


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(folder.rglob("*"))}


@pytest.mark.parametrize("make_argv, code, message", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_refused_in_one_line_naming_it_and_changes_nothing(tmp_path, monkeypatch, capsys, make_argv,
                                                                      code, message):
    import re

    monkeypatch.chdir(tmp_path)
    argv = make_argv(tmp_path)
    before = _snapshot(tmp_path)
    if code == 2:
        with pytest.raises(SystemExit) as info:
            main(argv)
        status = info.value.code
    else:
        status = main(argv)
    err = capsys.readouterr().err
    assert status == code, err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1, err
    assert re.search(message, lines[0]), lines[0]
    if code == 1:
        assert lines[0].startswith("lavctl: error: ")
    assert _snapshot(tmp_path) == before  # nothing written, nothing changed


def test_a_gains_file_with_a_byte_order_mark_is_accepted(tmp_path, monkeypatch, capsys):
    # As Windows editors save UTF-8: the model loader accepts it, and so does the gains loader.
    monkeypatch.chdir(tmp_path)
    (tmp_path / "gains.toml").write_bytes(b"\xef\xbb\xbf" + GOOD_GAINS.encode())
    assert main(["simulate", "--pattern", "1", "--duration", "0.05", "--gains", "gains.toml", "--json"]) == 0
    assert '"source": "file gains.toml"' in capsys.readouterr().out


def test_there_are_at_least_25_cases():
    assert len(CASES) >= 25 and len({c[0] for c in CASES}) == len(CASES)
