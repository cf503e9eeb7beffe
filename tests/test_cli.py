"""The command line: output, JSON, and one-line errors with a non-zero exit."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from lavctl.cli import main

from .conftest import PROTOTYPE, REPO


def test_params_prints_every_parameter(capsys, params):
    assert main(["params", "--model", str(PROTOTYPE)]) == 0
    out = capsys.readouterr().out
    for rec in params.records:
        assert rec.name in out
    assert "total mass M = 830.0 g" in out


def test_params_json_is_complete(capsys, params):
    assert main(["params", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["name"] == "prototype"
    assert [p["name"] for p in data["parameters"]] == [r.name for r in params.records]
    ksp = next(p for p in data["parameters"] if p["name"] == "servo.roll.ksp")
    assert ksp["unit"] == "V/deg" and ksp["si_unit"] == "V/rad" and ksp["source"].startswith("Table 2")
    assert data["derived"]["total_mass_kg"] == pytest.approx(0.830, abs=1e-12)


def test_trim_json(capsys):
    assert main(["trim", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["speed_rpm"] == pytest.approx([3667.3, 3667.3], abs=0.1)
    assert data["rotors"] == ["front", "rear"]


@pytest.mark.parametrize("command", ["params", "trim"])
def test_bad_model_is_one_line_and_exit_1(capsys, model_copy, command):
    path = model_copy(('mass = { value = 45, unit = "g"', 'mass = { value = -45, unit = "g"'))
    assert main([command, "--model", str(path)]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert lines == [f"lavctl: error: {path}: leg.link_b.mass.value: must be positive, got -45"]


def test_installed_entry_point_has_no_traceback(tmp_path, model_copy):
    path = model_copy(('[body]\nmass', '[body]\nmasss = 3\nmass'))
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        [sys.executable, "-m", "lavctl", "params", "--model", str(path)],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120,
    )
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip() == f"lavctl: error: {path}: body.masss: unknown key (did you mean 'mass'?)"


def test_installed_console_script_finds_its_builtin_model(tmp_path):
    """The README's main job: the installed `lavctl`, run away from the source tree.

    Exercises the packaged model files (lavctl._models), which tests importing the
    source tree never touch. Skipped where lavctl is not installed as a command.
    """
    import shutil

    exe = shutil.which("lavctl") or (str(Path(sys.executable).with_name("lavctl")) if Path(sys.executable).with_name("lavctl").exists() else None)
    if exe is None:
        pytest.skip("lavctl is not installed as a console script here")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([exe, "params", "--json"], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["name"] == "prototype" and len(data["parameters"]) >= 80
    # Every subpackage must be installed too: fly a short step with the installed copy.
    proc = subprocess.run([exe, "simulate", "--pattern", "1", "--duration", "0.05", "--json"],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["allocation"] == "nlp"  # the default


def test_unknown_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        main(["fly"])
    assert info.value.code == 2


def test_simulate_json_reports_metrics_and_allocation(capsys):
    assert main(["simulate", "--pattern", "1", "--duration", "2", "--json", "--allocation", "rule"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["reference_deg"] == {"pitch": 5.0, "roll": 0.0, "yaw": 0.0}
    assert data["allocation"] == "rule"
    # A 5 deg pitch step asks the rules for more fore-aft CoG than they reach (8.7 mm)
    # only in the first overshoot, if at all; the summary says how much.
    summary = data["allocation_summary"]
    assert summary["allocation"] == "rule" and summary["failures"] == 0
    assert 0.0 <= summary["unreachable_fraction"] < 0.05
    pitch = data["metrics"]["pitch"]
    assert set(pitch) == {"reference_deg", "rise_time_s", "overshoot_pct", "settling_time_s",
                          "steady_state_error_deg", "residual_oscillation_deg", "max_tail_error_deg",
                          "max_other_axes_deg"}
    assert 0.3 < pitch["rise_time_s"] < 2.0


def test_simulate_writes_csv_and_a_table(capsys, tmp_path):
    out = tmp_path / "flight.csv"
    assert main(["simulate", "--ref", "pitch=2,yaw=5", "--duration", "0.2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "final attitude" in text and f"wrote {out}" in text
    assert len(out.read_text().splitlines()) == 201  # header + 200 samples at 1 kHz


@pytest.mark.parametrize(
    "argv,message",
    [
        (["simulate", "--pattern", "1", "--out", "/nonexistent-dir/x.csv"], "folder /nonexistent-dir does not exist"),
        (["simulate", "--ref", "pitch=85", "--duration", "1"], "Z-Y-X attitude"),
    ],
)
def test_simulate_bad_input_is_one_line_and_exit_1(capsys, argv, message):
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_simulate_refuses_an_existing_directory_as_output_and_leaves_it(capsys, tmp_path):
    assert main(["simulate", "--pattern", "1", "--duration", "0.1", "--out", str(tmp_path)]) == 1
    assert "is a directory" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("ref", ["pitch=x", "tilt=3", "pitch=inf"])
def test_simulate_malformed_reference_is_a_usage_error(ref):
    with pytest.raises(SystemExit) as info:
        main(["simulate", "--ref", ref])
    assert info.value.code == 2


def test_allocate_prints_angles_and_reachability(capsys):
    assert main(["allocate", "--gx", "0.01", "--gy", "0.003", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["reachable"] is True and data["residual_m"] < 1e-9
    assert main(["allocate", "--gx", "0.05", "--gy", "0", "--solver", "sqp", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["reachable"] is False and abs(data["cog_m"][0] - 0.017325) < 1e-5  # the NLP's fore-aft reach


def test_tune_refuses_an_impossible_target_with_its_bound(capsys):
    assert main(["tune", "--axis", "yaw", "--settling", "1"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("lavctl: error: yaw: a 10 deg step cannot settle in 1 s") and "at least 3.0" in err
    assert "Traceback" not in err


EXAMPLE = REPO / "tests" / "data" / "roll_steps_example.csv"


def test_synth_then_identify_writes_a_model_and_a_plot(capsys, tmp_path):
    """The demo path: synthetic files, a joint fit, a new model file; the inputs stay as they were."""
    assert main(["synth-leg-data", str(tmp_path / "data"), "--axis", "roll", "--duration", "6", "--seed", "3"]) == 0
    files = sorted((tmp_path / "data").glob("*.csv"))
    assert [f.name for f in files] == ["roll_sines.csv", "roll_steps.csv"]
    before = {f: f.read_bytes() for f in files}
    capsys.readouterr()
    out_model, plot = tmp_path / "fitted.toml", tmp_path / "fit.png"
    argv = ["identify", *map(str, files), "--axis", "roll", "--initial", "Kt=0.25,Ksp=0.7",
            "--write-model", str(out_model), "--plot", str(plot)]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "Ksp" in captured.out and "stiffness" in captured.out and f"wrote {out_model}" in captured.out
    assert captured.err == ""  # identifiable: no warnings
    import lavctl

    fitted = lavctl.load_params(out_model)
    assert fitted.servo.roll.ksp == pytest.approx(lavctl.load_params(PROTOTYPE).servo.roll.ksp, rel=0.05)
    assert plot.stat().st_size > 10_000
    assert {f: f.read_bytes() for f in files} == before


def test_identify_json_and_warnings_for_unidentifiable_data(capsys, tmp_path):
    assert main(["synth-leg-data", str(tmp_path), "--axis", "roll", "--profiles", "stick", "--duration", "3",
                 "--seed", "1", "--measure", "angle"]) == 0
    capsys.readouterr()
    assert main(["identify", str(tmp_path / "roll_stick.csv"), "--axis", "roll", "--json"]) == 0
    captured = capsys.readouterr()
    data = json.loads(captured.out, parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))  # strict
    assert data["identifiable"] is False and all(not p["identifiable"] for p in data["parameters"])
    assert "lavctl: warning: not identifiable from these data" in captured.err
    assert any("never leaves stick" in s for s in data["suggestions"])


def test_identify_refuses_to_write_an_unidentifiable_model(capsys, tmp_path):
    assert main(["synth-leg-data", str(tmp_path), "--axis", "roll", "--profiles", "stick", "--duration", "3", "--seed", "1"]) == 0
    capsys.readouterr()
    out = tmp_path / "m.toml"
    assert main(["identify", str(tmp_path / "roll_stick.csv"), "--axis", "roll", "--write-model", str(out)]) == 1
    captured = capsys.readouterr()
    assert "to determine the rest:" in captured.out  # the refused fit is still shown
    err = captured.err.strip().splitlines()
    assert err[-1].startswith("lavctl: error: ") and "not written" in err[-1] and not out.exists()
    assert all(line.startswith("lavctl: warning: ") for line in err[:-1])


def test_identify_never_overwrites_the_input_model(capsys, tmp_path):
    model = tmp_path / "model.toml"
    model.write_bytes(PROTOTYPE.read_bytes())
    before = model.read_bytes()
    assert main(["identify", str(EXAMPLE), "--axis", "roll", "--model", str(model), "--write-model", str(model)]) == 1
    assert "refusing to overwrite an input file" in capsys.readouterr().err
    assert model.read_bytes() == before


@pytest.mark.parametrize(
    "content, argv_extra, message",
    [
        ("t_s,theta_ref_deg,theta_deg\n0,0,0\n0.1,x,1\n", [], "row 3: column 'theta_ref_deg': not a number: 'x'"),
        ("t_s,theta_ref_deg\n0,0\n", [], "row 1: no measurement"),
        ("t_s,theta_ref_deg,theta_deg\n0,0,0\n0.1,0,nan\n", [], "row 3: column 'theta_deg': NaN"),
        ("t_s,theta_ref_deg,theta_deg\n0,0,0\n0.1,0,1\n0.05,0,1\n", [], "row 4: column 't_s': time not increasing"),
        ("t_s,theta_ref_deg,theta_deg\n0,0,0\n0.1,0,1\n", [], "fewer frames than unknowns: 2 frames"),
        ("t_s,theta_ref_deg,theta_deg\n0,0,0\n0.1,0,1\n", ["--free", "Kt,Rm"], "unknown servo parameter 'Rm'"),
        ("t_s,theta_ref_deg,theta_deg\n0,0,0\n0.1,0,1\n", ["--initial", "Ksd=-1"], "must be positive"),
        ("t_s,theta_ref_deg,theta_deg\n0,0,0\n0.1,0,1\n", ["--initial", "Kt=0.2,kt=0.3"], "Kt: given twice"),
        ("t_s,theta_ref_deg,theta_deg\n0,0,0\n0.1,0,1\n", ["--plot", "fit.xyz"], "unknown image format 'xyz'"),
        ("t_s,theta_ref_deg,theta_deg\n0,0,0\n0.1,0,1\n", ["--rel-se-limit", "2"], "rel_se_limit must lie between"),
        ("t_s,theta_ref_deg,theta_deg\n0,0,0\n2000000,0,1\n", [], "column 't_s': the rows span 2e+06 s"),
        ("t_s,theta_ref_deg,theta_deg\n0,0,0\n1e308,0,1\n", [], "column 't_s': the rows span"),
        ("t_s,theta_ref_deg,led1_x_px,led1_y_px,led2_x_px,led2_y_px\n0,0,1,2,3,4\n0.1,0,5,5,5.2,5\n", [],
         "row 3: column 'led2_x_px': the two LEDs are 0.2 px apart"),
    ],
)
def test_identify_bad_input_is_one_line_and_exit_1(capsys, tmp_path, content, argv_extra, message):
    path = tmp_path / "bad.csv"
    path.write_text(content, encoding="utf-8")
    before = path.read_bytes()
    if "--plot" in argv_extra:
        argv_extra = [str(tmp_path / a) if a.startswith("fit.") else a for a in argv_extra]
    assert main(["identify", str(path), "--axis", "roll", *argv_extra]) == 1
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert captured.out == "" and len(lines) == 1, captured.err
    assert lines[0].startswith("lavctl: error: ") and message in lines[0]
    if "row" in message:
        assert str(path) in lines[0]
    assert path.read_bytes() == before


def test_identify_unknown_axis_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        main(["identify", str(EXAMPLE), "--axis", "pitch"])
    assert info.value.code == 2
    assert "invalid choice: 'pitch'" in capsys.readouterr().err


def test_identify_refuses_the_same_file_twice(capsys):
    assert main(["identify", str(EXAMPLE), str(EXAMPLE), "--axis", "roll"]) == 1
    assert "given twice" in capsys.readouterr().err


def test_synth_leg_data_never_overwrites_without_force(capsys, tmp_path):
    argv = ["synth-leg-data", str(tmp_path), "--axis", "yaw", "--profiles", "steps", "--duration", "2", "--seed", "1"]
    assert main(argv) == 0
    path = tmp_path / "yaw_steps.csv"
    path.write_text("my measurement\n", encoding="utf-8")
    capsys.readouterr()
    assert main(argv) == 1
    assert "exists (may be measured data)" in capsys.readouterr().err
    assert path.read_text(encoding="utf-8") == "my measurement\n"
    assert main([*argv, "--force"]) == 0 and path.read_text(encoding="utf-8").startswith("t_s,")


def test_identify_fits_a_clock_offset(capsys, tmp_path):
    assert main(["synth-leg-data", str(tmp_path), "--axis", "roll", "--duration", "6", "--seed", "5",
                 "--clock-offset", "0.01"]) == 0
    capsys.readouterr()
    files = [str(tmp_path / "roll_steps.csv"), str(tmp_path / "roll_sines.csv")]
    assert main(["identify", *files, "--axis", "roll", "--fit-delay", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    for exp in data["experiments"]:
        assert exp["delay_s"] == pytest.approx(0.01, abs=3 * exp["delay_se_s"])


ACTUATOR_KEYS = {"rms_current_A", "peak_current_A", "heat_W", "voltage_limit_fraction", "reversals",
                 "reversals_per_s", "travel_deg", "peak_angle_deg", "limit_deg", "limit_fraction"}


def test_simulate_reports_actuator_effort_in_json_and_text(capsys):
    argv = ["simulate", "--pattern", "2", "--duration", "2", "--model", str(PROTOTYPE)]
    assert main([*argv, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    act = data["actuators"]
    assert list(act["servos"]) == ["FL_yaw", "FR_yaw", "RL_yaw", "RR_yaw", "FL_roll", "FR_roll", "RL_roll", "RR_roll"]
    assert ACTUATOR_KEYS <= set(act["servos"]["FL_roll"])
    assert set(act["rotors"]) == {"front", "rear"} and "speed_range_rpm" in act["rotors"]["front"]
    # Table 3's roll loop is already at the voltage limit in the second second of pattern 2.
    assert act["saturation"]["saturated"] and act["servos"]["FL_roll"]["voltage_limit_fraction"] > 0.3
    assert data["gains"]["source"].startswith("Table 3") and data["gains"]["roll"] == {"kp": 2.0, "kd": 1.3}
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "gains: Table 3" in text and "heat [W]" in text and "at V limit" in text
    assert sum(line.startswith(("FL_", "FR_", "RL_", "RR_")) for line in text.splitlines()) == 8
    assert "saturated: " in text


def test_simulate_flies_a_gains_file_and_names_it(capsys, tmp_path):
    # Roll gains of zero: no roll torque, so a roll step leaves the roll servos alone.
    gains = tmp_path / "gains.toml"
    gains.write_text("[pitch]\nkp = 1.0\nkd = 0.5\n[roll]\nkp = 0.0\nkd = 0.0\n[yaw]\nkp = 0.1\nkd = 0.55\n")
    assert main(["simulate", "--pattern", "2", "--duration", "0.5", "--model", str(PROTOTYPE),
                 "--gains", str(gains), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["gains"]["source"] == f"file {gains}" and data["gains"]["roll"] == {"kp": 0.0, "kd": 0.0}
    assert abs(data["final_attitude_deg"]["roll"]) < 1e-6
    for leg in ("FL", "FR", "RL", "RR"):
        assert data["actuators"]["servos"][f"{leg}_roll"]["travel_deg"] < 1e-6
    assert not data["actuators"]["saturation"]["saturated"]


@pytest.mark.parametrize(
    "content,message",
    [
        ("[pitch]\nkp = 1.0\nkd = 0.5\n[roll]\nkp = 2.0\n[yaw]\nkp = 0.1\nkd = 0.55\n", "roll.kd: missing"),
        ("[pitch]\nkp = -1.0\nkd = 0.5\n[roll]\nkp = 2.0\nkd = 1\n[yaw]\nkp = 0.1\nkd = 0.55\n", "pitch.kp: must be"),
        ("[pitch\n", "not a TOML file"),
    ],
)
def test_simulate_bad_gains_file_is_one_line_naming_the_file_and_key(capsys, tmp_path, content, message):
    gains = tmp_path / "bad.toml"
    gains.write_text(content)
    assert main(["simulate", "--pattern", "1", "--model", str(PROTOTYPE), "--gains", str(gains)]) == 1
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and str(gains) in err[0] and message in err[0]
    assert captured.out == ""  # refused before flying


def test_simulate_missing_gains_file(capsys, tmp_path):
    assert main(["simulate", "--pattern", "1", "--model", str(PROTOTYPE), "--gains", str(tmp_path / "none.toml")]) == 1
    assert "no such gains file" in capsys.readouterr().err
