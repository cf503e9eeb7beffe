"""Bad input, BOUNDS part of issue 15: runaway sizes and vehicles that cannot hover, refused in one line.

Every case runs ``lavctl.cli.main`` in-process in a scratch folder holding the
model variants and an experiment file, and asserts: exit 1, one line on stderr
naming the option or key and the bound (or the need), no traceback, and no file
of the folder created, changed or removed. They are all refused before any
work (each returns in well under a second or two; nothing is flown or fitted).
The subprocess tests at the end run the issue's runaway commands under a 2 GB
address-space limit.
"""

from __future__ import annotations

import hashlib
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from lavctl.cli import main

from .conftest import PROTOTYPE, REPO

EXPERIMENT = REPO / "tests" / "data" / "roll_steps_example.csv"

#: Model variants written into the scratch folder: name -> (old, new) in the prototype file.
MODELS = {
    "low_supply.toml": ('supply_voltage = { value = 11.1, unit = "V"', 'supply_voltage = { value = 0.5, unit = "V"'),
    "five_volts.toml": ('supply_voltage = { value = 11.1, unit = "V"', 'supply_voltage = { value = 5.0, unit = "V"'),
    "weak_thrust.toml": ("thrust_coefficient = { value = 3.026e-7", "thrust_coefficient = { value = 3.026e-10"),
    "heavy.toml": ('mass = { value = 526, unit = "g"', 'mass = { value = 526, unit = "kg"'),
}

LOW = "rotor.supply_voltage: 0.5 V cannot hover the vehicle: the front rotor needs 5.033 V"
FIVE = "rotor.supply_voltage: 5 V cannot hover the vehicle: the front rotor needs 5.033 V"
WEAK = "rotor.supply_voltage: 11.1 V cannot hover the vehicle: the front rotor needs 1087 V"
HEAVY = "rotor.supply_voltage: 11.1 V cannot hover the vehicle"
DT_BOUND = "must be in (0, 0.05] s (the servo's control period, not the camera's frame period"
PERIODS = "control periods; at most 1e+06 are allowed"
FLIGHT = "must be in (0, 10000] s (with --dt, at most 1e6 control periods"
DATA = "roll_steps_example.csv"

#: (argv, texts the one line must contain). Models and the experiment are in the current folder.
CASES = [
    # simulate: flight periods
    (["simulate", "--pattern", "1", "--duration", "1e9"], ["--duration 1e+09: " + FLIGHT]),
    (["simulate", "--pattern", "1", "--duration", "2000"], ["--duration 2000 s at --dt 0.001 s", PERIODS]),
    (["simulate", "--pattern", "1", "--dt", "1e-9"], ["--duration 10 s at --dt 1e-09 s", PERIODS]),
    (["simulate", "--pattern", "1", "--duration", "1000.001"], ["--duration 1000 s", PERIODS]),
    (["simulate", "--pattern", "2", "--duration", "1e4", "--dt", "0.005"], ["--dt 0.005 s is 2e+06", PERIODS]),
    (["simulate", "--ref", "pitch=5", "--duration", "1e300"], ["--duration 1e+300: " + FLIGHT]),
    (["simulate", "--pattern", "1", "--duration", "1e9", "--out", "flight.csv"], ["--duration 1e+09: " + FLIGHT]),
    (["simulate", "--pattern", "1", "--dt", "0.06"], ["--dt 0.06: must be in (0, 0.05] s (a 20 Hz loop"]),
    # tune: check flights
    (["tune", "pitch", "--in-flight", "--duration", "2000"],
     ["--duration 2000 s at control period = 0.001 s", PERIODS]),
    (["tune", "roll", "--duration", "1e12"], ["--duration 1e+12: " + FLIGHT]),
    (["tune", "yaw", "--settling", "1e9"], ["--settling 1e+09: must be in (0, 100] s"]),  # issue 24: 1.09 TiB
    (["tune", "yaw", "--duration", "0.001"], ["--duration 0.001 s is shorter than 10 control periods"]),
    (["simulate", "--pattern", "2", "--duration", "0.001"], ["--duration 0.001 s is shorter than 10 control periods",
                                                            "--dt 0.001 s"]),
    (["simulate", "--pattern", "2", "--duration", "0.05", "--dt", "0.01", "--out", "one.csv"],
     ["--duration 0.05 s is shorter than 10 control periods (--dt 0.01 s)"]),
    # synth-leg-data: frames and the servo run behind them
    (["synth-leg-data", "out", "--axis", "yaw", "--fps", "1e9"], ["--fps 1e+09: must be in [1, 10000] Hz"]),
    (["synth-leg-data", "out", "--axis", "yaw", "--fps", "1e4", "--duration", "200"],
     ["--duration 200 s at --fps 10000 Hz is 2e+06 camera frames; at most 1e+06"]),
    (["synth-leg-data", "out", "--axis", "roll", "--duration", "1e5"], ["--duration 100000: must be in (0, 10000] s"]),
    (["synth-leg-data", "out", "--axis", "yaw", "--duration", "1e4", "--fps", "1"],
     ["--duration 10000 s at the 1 ms control period is 1e+07 control periods of the servo model"]),
    (["synth-leg-data", "out", "--axis", "yaw", "--duration", "2", "--fps", "1e300"], ["--fps 1e+300: must be in"]),
    # identify: the period's substeps, and the data's periods
    (["identify", DATA, "--axis", "roll", "--dt", "0.06"], ["--dt 0.06: ", DT_BOUND]),
    (["identify", DATA, "--axis", "roll", "--dt", "0.1"], ["--dt 0.1: ", DT_BOUND]),
    (["identify", DATA, "--axis", "roll", "--dt", "100"], ["--dt 100: ", DT_BOUND]),
    (["identify", DATA, "--axis", "roll", "--dt", "0.0501"], ["--dt 0.0501: ", DT_BOUND]),
    (["identify", DATA, "--axis", "yaw", "--dt", "1e300"], ["--dt 1e+300: ", DT_BOUND]),
    (["identify", DATA, "--axis", "roll", "--dt", "1e-9"],
     [f"({DATA}) at --dt 1e-09 s are", "control periods; at most 1.2e+06 are allowed", "fewer or shorter"]),
    (["identify", DATA, "--axis", "roll", "--dt", "1e-6", "--write-model", "fit.toml"],
     [f"({DATA}) at --dt 1e-06 s are", "at most 1.2e+06 are allowed"]),
    # a vehicle whose supply cannot hold it: every command that trims refuses
    (["trim", "--model", "low_supply.toml"], [LOW, "3667 rpm"]),
    (["trim", "--model", "five_volts.toml"], [FIVE]),
    (["trim", "--model", "weak_thrust.toml", "--json"], [WEAK]),
    (["trim", "--model", "heavy.toml"], [HEAVY, "for 526.3 kg"]),
    (["simulate", "--model", "low_supply.toml", "--pattern", "1"], [LOW]),
    (["simulate", "--model", "weak_thrust.toml", "--pattern", "1", "--out", "flight.csv"], [WEAK]),
    (["simulate", "--model", "five_volts.toml", "--ref", "pitch=5"], [FIVE]),
    (["analyze", "--model", "low_supply.toml"], [LOW]),
    (["analyze", "--model", "weak_thrust.toml"], [WEAK]),
    (["tune", "pitch", "--model", "low_supply.toml"], [LOW]),
    (["tune", "yaw", "--model", "weak_thrust.toml"], [WEAK]),
    (["report", "--model", "low_supply.toml", "--out", "rep"], [LOW]),
]


def _snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def scratch(tmp_path, monkeypatch):
    text = PROTOTYPE.read_text(encoding="utf-8")
    for name, (old, new) in MODELS.items():
        assert text.count(old) == 1, old
        (tmp_path / name).write_text(text.replace(old, new), encoding="utf-8")
    shutil.copyfile(EXPERIMENT, tmp_path / DATA)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_there_are_enough_cases():
    assert len(CASES) >= 25


@pytest.mark.parametrize("argv, texts", CASES, ids=[" ".join(a) for a, _ in CASES])
def test_refused_in_one_line_before_any_work(scratch, capsys, argv, texts):
    before = _snapshot(scratch)
    status = main(argv)
    captured = capsys.readouterr()
    errors = [line for line in captured.err.splitlines() if not line.startswith("lavctl: warning: ")]
    assert status == 1
    assert "Traceback" not in captured.err
    assert len(errors) == 1 and errors[0].startswith("lavctl: error: "), captured.err
    for text in texts:
        assert text in errors[0]
    assert _snapshot(scratch) == before


def test_implausible_values_warn_in_one_line_and_the_prototype_does_not(scratch, capsys):
    assert main(["params", "--model", "weak_thrust.toml"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [
        "lavctl: warning: weak_thrust.toml: rotor.thrust_coefficient = 3.026e-10 N/rpm^2 (2.76e-08 N*s^2/rad^2) is far "
        "outside the typical 1e-07..0.001 N*s^2/rad^2 (propellers of 5-30 inch); check its value and unit"
    ]
    assert main(["params"]) == 0
    assert capsys.readouterr().err == ""


# --------------------------------------------------------------------------- the runaways, in a subprocess

LIMIT_BYTES = 2 * 1024**3


def _limit_memory():
    resource.setrlimit(resource.RLIMIT_AS, (LIMIT_BYTES, LIMIT_BYTES))


def _run(args, cwd, timeout):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "lavctl", *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout, preexec_fn=_limit_memory)


@pytest.mark.parametrize("args, text", [
    (["identify", DATA, "--axis", "roll", "--dt", "0.1"], DT_BOUND),
    (["identify", DATA, "--axis", "roll", "--dt", "100"], DT_BOUND),
    (["simulate", "--pattern", "1", "--duration", "1e9"], FLIGHT),
    (["synth-leg-data", "out", "--axis", "yaw", "--fps", "1e9"], "--fps 1e+09: must be in [1, 10000] Hz"),
])
def test_runaway_requests_are_refused_within_30_s_and_2_gb(scratch, args, text):
    before = _snapshot(scratch)
    # The bound: 30 s and 2 GB; the refusal itself comes before any model is built.
    proc = _run(args, scratch, timeout=30)
    assert proc.returncode == 1, proc.stderr
    assert text in proc.stderr and "Traceback" not in proc.stderr and "MemoryError" not in proc.stderr
    assert _snapshot(scratch) == before


def test_identify_with_a_microhenry_servo_coil_finishes_within_2_gb(tmp_path):
    """The issue's 14.9 GB case: the coil in uH now costs what the prototype's does (8 substeps per period)."""
    text = PROTOTYPE.read_text(encoding="utf-8").replace('unit = "mH"', 'unit = "uH"')
    (tmp_path / "uh.toml").write_text(text, encoding="utf-8")
    shutil.copyfile(EXPERIMENT, tmp_path / DATA)
    before = _snapshot(tmp_path)
    # 300 s, not the 30: a cold compile cache compiles the fit's model once (16 s alone
    # on an idle core, several times that on a loaded machine); warm, the fit takes 5 s.
    proc = _run(["identify", DATA, "--axis", "roll", "--model", "uh.toml"], tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "servo.roll.inductance = 1 uH" in proc.stderr  # the warning, one line
    assert "Traceback" not in proc.stderr
    assert _snapshot(tmp_path) == before
