"""Usage errors (the parser's part of issue 15): exit 2, argparse's one message naming the option, nothing written.

Each case runs ``lavctl.cli.main`` in a fresh folder holding one experiment file, and
checks: exit status 2, a usage line and one ``lavctl <command>: error:`` line that names
the option or argument, no traceback, and the folder byte for byte as it was.
"""

from __future__ import annotations

import hashlib

import pytest

from lavctl.cli import main

CSV = "t_s,theta_ref_deg,theta_deg\n0,0,0\n0.1,1,0.5\n"

CASES = [
    # (argv, text the error line must contain)
    ([], "COMMAND"),
    (["fly"], "invalid choice: 'fly'"),
    (["params", "--jsn"], "--jsn"),
    (["trim", "--model"], "--model"),
    (["simulate"], "--pattern --ref"),
    (["simulate", "--pattern", "9"], "--pattern"),
    (["simulate", "--pattern", "one"], "--pattern"),
    (["simulate", "--pattern", "1", "--ref", "pitch=1"], "--ref"),
    (["simulate", "--pattern", "1", "--duration", "abc"], "--duration"),
    (["simulate", "--pattern", "1", "--duration", "-1"], "--duration"),
    (["simulate", "--pattern", "1", "--dt", "nan"], "--dt"),
    (["simulate", "--pattern", "1", "--dur", "5"], "--dur"),  # no abbreviations
    (["simulate", "--pattern", "1", "--allocation", "lp"], "--allocation"),
    (["simulate", "--ref", "roll"], "--ref"),
    (["simulate", "--ref", "pitch=1,pitch=2"], "--ref"),
    (["simulate", "--pattern", "1", "--verify-allocation", "0"], "--verify-allocation"),
    (["simulate", "--pattern", "1", "--verify-allocation", "2.5"], "--verify-allocation"),
    (["allocate", "--gx", "0.01"], "--gy"),
    (["allocate", "--gx", "nan", "--gy", "0"], "--gx"),
    (["allocate", "--gx", "0", "--gy", "0", "--prev", "1,2,3"], "--prev"),
    (["allocate", "--gx", "0", "--gy", "0", "--prev", "a,b,c,d,e,f,g,h"], "--prev"),
    (["allocate", "--gx", "0", "--gy", "0", "--solver", "slsqp"], "--solver"),
    (["tune", "rol"], "AXIS"),
    (["tune", "roll", "--gm", "-1"], "--gm"),
    (["tune", "roll", "--pm", "0"], "--pm"),
    (["tune", "roll", "--wc", "inf"], "--wc"),
    (["tune", "roll", "--duration", "0"], "--duration"),
    (["analyze", "--gyro-noise", "x"], "--gyro-noise"),
    (["report", "--out"], "--out"),
    (["identify", "--axis", "roll"], "DATA.csv"),
    (["identify", "exp.csv"], "--axis"),
    (["identify", "exp.csv", "--axis", "pitch"], "--axis"),
    (["identify", "exp.csv", "--axis", "roll", "--led-sense", "2"], "--led-sense"),
    (["identify", "exp.csv", "--axis", "roll", "--rel-se-limit", "-0.1"], "--rel-se-limit"),
    (["identify", "exp.csv", "--axis", "roll", "--led-zero", "inf"], "--led-zero"),
    (["synth-leg-data", "out"], "--axis"),
    (["synth-leg-data", "out", "--axis", "roll", "--drop", "1"], "--drop"),
    (["synth-leg-data", "out", "--axis", "roll", "--profiles", "bogus"], "--profiles"),
    (["synth-leg-data", "out", "--axis", "roll", "--fps", "0"], "--fps"),
    (["synth-leg-data", "out", "--axis", "roll", "--seed", "1.5"], "--seed"),
    (["synth-leg-data", "out", "--axis", "roll", "--pixel-noise", "-1"], "--pixel-noise"),
    (["synth-leg-data", "out", "--axis", "roll", "--calibration", "spring"], "--calibration"),
]


def _snapshot(folder) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(folder.rglob("*"))}


@pytest.mark.parametrize("argv, names", CASES, ids=[" ".join(a) or "(none)" for a, _ in CASES])
def test_usage_error_is_exit_2_naming_the_option(argv, names, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "exp.csv").write_text(CSV, encoding="utf-8")
    before = _snapshot(tmp_path)
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "Traceback" not in captured.err
    errors = [line for line in captured.err.splitlines() if ": error: " in line]
    assert len(errors) == 1 and errors[0].startswith("lavctl"), captured.err
    assert names in errors[0], errors[0]
    assert captured.err.startswith("usage: lavctl")  # where to look next
    assert _snapshot(tmp_path) == before  # nothing written, not even the output folder
