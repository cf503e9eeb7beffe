"""The command line: output, JSON, and one-line errors with a non-zero exit."""

from __future__ import annotations

import json
import math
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

    exe = shutil.which("lavctl") or (str(Path(sys.executable).with_name("lavctl"))
                                     if Path(sys.executable).with_name("lavctl").exists() else None)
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
                          "max_other_axes_deg", "why_undefined"}
    assert 0.3 < pitch["rise_time_s"] < 2.0
    # Each metric left undefined says why (a 2 s flight of pitch settles, so none here has to).
    assert set(pitch["why_undefined"]) == {k for k, v in pitch.items() if v is None}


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
    assert main(["allocate", "--gx", "0.05", "--gy", "0", "--solver", "fast", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["reachable"] is False and abs(data["cog_m"][0] - 0.017325) < 1e-5  # the NLP's fore-aft reach


def test_tune_refuses_an_impossible_target_with_its_bound(capsys):
    assert main(["tune", "--axis", "yaw", "--settling", "1"]) == 1  # the older --axis spelling still works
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
    # Table 2's five and J (a1 fixed: its SE on 6 s is 40 %); J from the roll joint's gravity moment.
    argv = ["identify", *map(str, files), "--axis", "roll", "--initial", "Kt=0.25,Ksp=0.7,J=0.0005",
            "--free", "Kt,a3,Ksp,Ksd,a2,J", "--write-model", str(out_model), "--plot", str(plot)]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert "Ksp" in captured.out and "stiffness" in captured.out and f"wrote {out_model}" in captured.out
    assert "J_leg = " in captured.out and "through the roll joint's gravity moment G" in captured.out
    assert "Ke = Kt (tied" in captured.out
    # Identifiable: the one warning says what J rests on (the model's masses). A cold compile cache adds
    # the compile's announcement before it (which module compiles the fit's model first depends on the
    # order the workers take the modules in).
    err = [line for line in captured.err.splitlines() if not line.startswith("lavctl: compiling ")]
    assert len(err) == 1 and err[0].startswith("lavctl: warning: J is determined through the roll joint's gravity")
    import lavctl

    fitted = lavctl.load_params(out_model)
    assert fitted.servo.roll.ksp == pytest.approx(lavctl.load_params(PROTOTYPE).servo.roll.ksp, rel=0.05)
    assert plot.stat().st_size > 10_000
    assert {f: f.read_bytes() for f in files} == before


def test_identify_prints_the_model_files_units_and_untie_ke_keeps_ke(capsys, tmp_path):
    assert main(["synth-leg-data", str(tmp_path), "--axis", "roll", "--duration", "4", "--seed", "5"]) == 0
    files = [str(f) for f in sorted(tmp_path.glob("*.csv"))]
    capsys.readouterr()
    out = tmp_path / "untied.toml"
    assert main(["identify", *files, "--axis", "roll", "--free", "Kt,a3,Ksp,Ksd,a2,J", "--untie-ke", "--json",
                 "--write-model", str(out), "--force"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["tie_ke"] is False
    ksp = next(p for p in data["parameters"] if p["symbol"] == "Ksp")
    assert ksp["unit"] == "V/deg" and ksp["value"] == pytest.approx(0.912, rel=0.05)  # Table 2's number
    assert ksp["value_si"] == pytest.approx(ksp["value"] * 180 / math.pi, rel=1e-12)
    import lavctl

    assert lavctl.load_params(out).servo.roll.ke == lavctl.load_params(PROTOTYPE).servo.roll.ke


def test_identify_does_not_replace_an_existing_model_without_force(capsys, tmp_path):
    """The check runs before the fit; the file is untouched; --force replaces it."""
    out = tmp_path / "fitted.toml"
    out.write_text("# a model someone wrote\n", encoding="utf-8")
    argv = ["identify", str(EXAMPLE), "--axis", "roll", "--write-model", str(out)]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert err == f"lavctl: error: {out}: exists; choose a new path, or pass --force to replace it"
    assert out.read_text(encoding="utf-8") == "# a model someone wrote\n"
    assert main([*argv, "--force", "--free", "Ksp,a2"]) == 0
    import lavctl

    assert lavctl.load_params(out).name  # a model file now


def test_identify_and_synth_help_show_lists_as_typed(capsys):
    for command in ("identify", "synth-leg-data"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = capsys.readouterr().out
        assert "['" not in text and "(default: None)" not in text, command
    with pytest.raises(SystemExit):
        main(["identify", "--help"])
    assert "(default: Kt,a3,Ksp,Ksd,a2,J)" in " ".join(capsys.readouterr().out.split())


def test_identify_refuses_a_gravity_moment_on_the_yaw_axis(capsys, tmp_path):
    """A hanging-mass file fitted as yaw: one line naming the file and the column, exit 1, nothing written."""
    assert main(["synth-leg-data", str(tmp_path), "--axis", "roll", "--profiles", "steps", "--duration", "2",
                 "--seed", "1", "--calibration", "hanging-mass"]) == 0
    hung = tmp_path / "roll_steps_hanging-mass.csv"
    capsys.readouterr()
    assert main(["identify", str(hung), "--axis", "yaw", "--write-model", str(tmp_path / "x.toml")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"lavctl: error: {hung}: column 'added_gravity_moment_N_m': ") and "\n" not in err
    assert not (tmp_path / "x.toml").exists()


# The identification commands and their Python counterpart, as documented, run in
# tests/test_docs.py (docs/identification.md), which checks the fit's Ksd and the files.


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
    assert main(["synth-leg-data", str(tmp_path), "--axis", "roll", "--profiles", "stick", "--duration", "3",
                 "--seed", "1"]) == 0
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
        ("t_s,theta_ref_deg,theta_deg\n0,0,0\n0.1,0,1\n", ["--rel-se-limit", "2"], "--rel-se-limit 2: must be in"),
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


def test_synth_leg_data_writes_a_calibration_twin_of_the_first_profile(capsys, tmp_path):
    from lavctl import read_leg_experiment
    from lavctl.identification import ADDED_GRAVITY_MOMENT, ADDED_INERTIA
    from lavctl.identification.synthetic import DEFAULT_CALIBRATION_MASS_KG, DEFAULT_CALIBRATION_RADIUS_M

    argv = ["synth-leg-data", str(tmp_path), "--axis", "yaw", "--profiles", "steps,stick", "--duration", "2",
            "--seed", "1", "--calibration", "added-inertia"]
    assert main(argv) == 0
    names = sorted(f.name for f in tmp_path.glob("*.csv"))
    assert names == ["yaw_steps.csv", "yaw_steps_added-inertia.csv", "yaw_stick.csv"]
    plain_header = (tmp_path / "yaw_steps.csv").read_text(encoding="utf-8").splitlines()[0]
    assert ADDED_INERTIA not in plain_header and ADDED_GRAVITY_MOMENT not in plain_header
    twin = read_leg_experiment(tmp_path / "yaw_steps_added-inertia.csv")
    expected = 2 * DEFAULT_CALIBRATION_MASS_KG * DEFAULT_CALIBRATION_RADIUS_M**2
    # Written with repr and read back: the same float as 2 m r^2 up to the product's rounding.
    assert twin.added_inertia == pytest.approx(expected, rel=1e-15) and twin.added_gravity_moment == 0.0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 3 and "yaw_steps_added-inertia.csv" in out[-1]
    assert f"added inertia {expected:.4g} kg*m^2" in out[-1] and "added gravity moment 0 N*m" in out[-1]


def test_synth_leg_data_hanging_mass_with_its_mass_and_radius(capsys, tmp_path, params):
    from lavctl import read_leg_experiment

    argv = ["synth-leg-data", str(tmp_path), "--axis", "roll", "--profiles", "small-steps", "--duration", "2",
            "--seed", "1", "--measure", "angle", "--calibration", "hanging-mass", "--calibration-mass", "0.1",
            "--calibration-radius", "0.05"]
    assert main(argv) == 0
    twin = read_leg_experiment(tmp_path / "roll_small-steps_hanging-mass.csv")
    g = params.environment.gravity
    # The model file's gravity, not a rounded 9.81: equal to m r^2 and m g r up to the products' rounding.
    assert twin.added_inertia == pytest.approx(0.1 * 0.05**2, rel=1e-15)
    assert twin.added_gravity_moment == pytest.approx(0.1 * g * 0.05, rel=1e-15)
    assert "hanging mass (0.1 kg at 0.05 m)" in capsys.readouterr().out


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--axis", "yaw", "--calibration", "hanging-mass"],
         "hanging-mass on --axis yaw: a hanging mass needs the roll joint"),
        (["--axis", "roll", "--calibration-mass", "0.1"],
         "--calibration-mass and --calibration-radius need --calibration"),
    ],
)
def test_synth_leg_data_bad_calibration_is_one_line_and_exit_1(capsys, tmp_path, extra, message):
    out = tmp_path / "data"
    assert main(["synth-leg-data", str(out), "--duration", "2", *extra]) == 1
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert captured.out == "" and len(lines) == 1 and lines[0].startswith("lavctl: error: ") and message in lines[0]
    assert not out.exists()  # refused before anything was synthesized or written


@pytest.mark.parametrize("option, value", [("--calibration-mass", "0"), ("--calibration-radius", "-0.08")])
def test_synth_leg_data_calibration_size_must_be_positive(capsys, tmp_path, option, value):
    with pytest.raises(SystemExit) as info:
        main(["synth-leg-data", str(tmp_path / "data"), "--axis", "roll", "--calibration", "added-inertia",
              option, value])
    assert info.value.code == 2 and "positive" in capsys.readouterr().err
    assert not (tmp_path / "data").exists()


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
    assert data["gains"]["source"].startswith("Table 3") and data["gains"]["roll"] == {"kp": 2.0, "kd": 1.3, "tf": 0.0}
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "gains: Table 3" in text and "heat [W]" in text and "at V limit" in text
    assert "roll kp 2 N*m/rad kd 1.3 N*m*s/rad tf none" in text  # the rate filter is named, even when none
    assert sum(line.startswith(("FL_", "FR_", "RL_", "RR_")) for line in text.splitlines()) == 8
    assert "saturated: " in text


def test_simulate_flies_a_gains_file_and_names_it(capsys, tmp_path):
    # Roll gains of zero: no roll torque, so a roll step leaves the roll servos alone.
    gains = tmp_path / "gains.toml"
    gains.write_text("[pitch]\nkp = 1.0\nkd = 0.5\n[roll]\nkp = 0.0\nkd = 0.0\n[yaw]\nkp = 0.1\nkd = 0.55\n")
    assert main(["simulate", "--pattern", "2", "--duration", "0.5", "--model", str(PROTOTYPE),
                 "--gains", str(gains), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["gains"]["source"] == f"file {gains}" and data["gains"]["roll"] == {"kp": 0.0, "kd": 0.0, "tf": 0.0}
    assert abs(data["final_attitude_deg"]["roll"]) < 1e-6
    for leg in ("FL", "FR", "RL", "RR"):
        assert data["actuators"]["servos"][f"{leg}_roll"]["travel_deg"] < 1e-6
    assert not data["actuators"]["saturation"]["saturated"]


@pytest.mark.parametrize(
    "content,message",
    [
        ("[pitch]\nkp = 1.0\nkd = 0.5\n[roll]\nkp = 2.0\n[yaw]\nkp = 0.1\nkd = 0.55\n", "roll.kd: missing"),
        ("[pitch]\nkp = -1.0\nkd = 0.5\n[roll]\nkp = 2.0\nkd = 1\n[yaw]\nkp = 0.1\nkd = 0.55\n",
         "pitch.kp: must not be negative"),
        ("[pitch\n", "not valid TOML"),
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


# ------------------------------------------------------------------ analyze and tune

STABLE_GAINS = ("[pitch]\nkp = 1.0\nkd = 0.5\n[roll]\nkp = 0.157\nkd = 0.1347\ntf = 0.1279\n"
                "[yaw]\nkp = 0.1\nkd = 0.55\n")  # Table 3 with a roll design whose sampled loop is stable

WORDS_A_READER_SHOULD_NOT_SEE = ("nan", "inf", "None")


def _run(argv) -> tuple[int, str]:
    """main() with stdout captured, for module-scoped fixtures (capsys is per test)."""
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(argv)
    return code, buf.getvalue()


def _assert_plain(text: str) -> None:
    import re

    for word in WORDS_A_READER_SHOULD_NOT_SEE:
        # Whole words only ("inf" is not "information"); Python's None exactly, since
        # the plain word "none" is how the output says a figure does not exist.
        flags = 0 if word == "None" else re.IGNORECASE
        hits = re.findall(rf"(?<![A-Za-z]){word}(?![A-Za-z])", text, flags=flags)
        assert not hits, f"{word!r} in the output:\n{text}"


@pytest.fixture(scope="module")
def analyze_table3():
    code, out = _run(["analyze", "--model", str(PROTOTYPE), "--json"])
    assert code == 0
    return json.loads(out, parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))


@pytest.fixture(scope="module")
def stable_gains_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("gains") / "stable.toml"
    path.write_text(STABLE_GAINS, encoding="utf-8")
    return path


def test_analyze_json_roll_of_table3_is_unstable_with_the_root_scans_range(analyze_table3, designer, params):
    from lavctl.linear import loop, stabilizing_gain_range

    roll = analyze_table3["axes"]["roll"]
    assert roll["stable"] is False
    # An unstable loop has no margins at all, only the range that would stabilise it.
    for key in ("phase_margin_deg", "gain_margin_db", "downward_gain_margin_db", "delay_margin_s", "disk_margin"):
        assert roll[key] is None, key
    g = params.gains.roll
    scan = stabilizing_gain_range(loop(designer.model.axis_plant("roll"), g))
    upper = roll["stabilizing_gain_range"]["intervals"][-1][1]
    # The same root scan on the same loop: equal to rounding (the bisection is deterministic).
    assert upper == pytest.approx(scan.upper_limit(scan.intervals[-1][0]), rel=1e-9)
    assert upper < 1  # Table 3's gain must come down to stabilise roll
    # Independent: the frequency domain puts the Nyquist-frequency crossing at the same
    # factor (brentq against a 1e-7 bisection: agreement to 1e-5 leaves room for both).
    nyquist = [c for c in roll["margins"]["phase_crossings"] if c["where"] == "nyquist"]
    assert nyquist and nyquist[0]["factor"] == pytest.approx(upper, rel=1e-5)
    # The actuator-level loop is the same closed loop: unstable too, and so no noise figure.
    assert analyze_table3["actuator_loops"]["stable"] is False
    assert analyze_table3["actuator_loops"]["channels"] == [] and analyze_table3["command_noise"] is None
    assert analyze_table3["pose"]["roll_joints_deg"] == pytest.approx([-30.0] * 4, abs=1e-9)


def test_analyze_json_pitch_margins_equal_loop_margins_and_the_root_scan(analyze_table3, designer, params):
    from lavctl import loop_margins
    from lavctl.linear import loop

    pitch = analyze_table3["axes"]["pitch"]
    g = params.gains.pitch
    m = loop_margins(loop(designer.model.axis_plant("pitch"), g))
    assert pitch["stable"] and m.stable
    assert pitch["gain_margin_db"] == pytest.approx(m.gain_margin_db, rel=1e-9)  # same computation
    assert pitch["phase_margin_deg"] == pytest.approx(m.phase_margin_deg, rel=1e-9)
    # The check: the gain margin is where the root scan first loses stability (1 %).
    upper = pitch["stabilizing_gain_range"]["intervals"][-1][1]
    assert 10 ** (pitch["gain_margin_db"] / 20) == pytest.approx(upper, rel=0.01)
    assert pitch["margins"]["gain_margin_where"] == "nyquist"
    # Delay margin in samples is the seconds over the 1 ms period.
    assert pitch["delay_margin_samples"] == pytest.approx(pitch["delay_margin_s"] / 1e-3, rel=1e-9)


def test_analyze_json_roll_zero_is_the_reaction_zero(analyze_table3, vehicle):
    from lavctl.linear import linear_pose, reaction_zero

    limit = analyze_table3["axes"]["roll"]["bandwidth_limit"]
    # sqrt(T c / k) from the physical terms, independent of the zero computation; the
    # issue asks 1 %, the derivation is exact at a symmetric pose (see test_pose_sweep).
    assert limit["imaginary_axis_zeros_rad_s"][0] == pytest.approx(reaction_zero(vehicle, linear_pose(30.0), "roll"),
                                                                   rel=1e-6)
    assert limit["crossover_bound_rad_s"] == limit["imaginary_axis_zeros_rad_s"][0]
    assert analyze_table3["axes"]["yaw"]["bandwidth_limit"]["crossover_bound_rad_s"] is None


def test_analyze_text_says_what_undefined_figures_mean(capsys):
    assert main(["analyze", "--model", str(PROTOTYPE)]) == 0
    text = capsys.readouterr().out
    _assert_plain(text)
    assert "analysis pose: roll joints lowered 30 deg" in text.splitlines()[0]
    roll = text[text.index("\nroll:"):text.index("\nyaw:")]
    assert "unstable" in roll and "PM" not in roll and "stable for gain scales below 0.178" in roll
    assert "crossover must stay below the reaction zero at 4.421 rad/s" in roll
    assert "integrator(s) of the other axes left out" in roll and "0+0j" not in roll
    assert "unstable: no margins" in text and "command noise" in text and "unbounded" in text


def test_analyze_text_of_a_stable_design_has_actuator_margins_and_noise(capsys, stable_gains_file, designer):
    from lavctl import actuator_loops, command_noise, load_gains

    assert main(["analyze", "--model", str(PROTOTYPE), "--gains", str(stable_gains_file), "--gyro-noise", "0.01"]) == 0
    text = capsys.readouterr().out
    _assert_plain(text)
    assert "gains: gains file" in text and "multiloop disk margin at the plant input" in text
    from lavctl.linear import ACTUATORS

    rows = [line.split()[0] for line in text.splitlines() if line.split()[:1] and line.split()[0] in ACTUATORS
            and line.startswith("  ")]
    assert len(rows) == 10 and len(set(rows)) == 10  # one margin row per actuator
    assert "gyro noise 0.01 deg/s/sqrt(Hz)" in text
    # The angle noise is 0 by default, so the command noise scales with the gyro's
    # density: twice the default density, twice the default's RMS (printed to 3 figures).
    gains = load_gains(stable_gains_file)
    loops = actuator_loops(designer.model, gains, disk=False)
    default = command_noise(loops)
    line = next(line for line in text.splitlines() if line.startswith("  servos, all sources:"))
    printed = float(line.split(":")[1].split(",")[0].split()[1])
    assert printed == pytest.approx(2 * math.degrees(default.servo_rms_rad[0]), rel=5e-3)


@pytest.mark.parametrize("value,command", [("-0.01", "analyze"), ("nan", "analyze"), ("inf", "tune")])
def test_a_bad_derivative_filter_in_a_gains_file_is_refused_naming_the_key(capsys, tmp_path, value, command):
    path = tmp_path / "bad.toml"
    path.write_text(STABLE_GAINS.replace("tf = 0.1279", f"tf = {value}"), encoding="utf-8")
    argv = [command, "--model", str(PROTOTYPE), "--gains", str(path)] + (["roll"] if command == "tune" else [])
    assert main(argv) == 1
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert captured.out == "" and len(err) == 1
    assert str(path) in err[0] and "roll.tf" in err[0]
    assert ("must not be negative" if value == "-0.01" else f"must be finite, got {value}") in err[0]


def test_tune_names_the_axis_or_says_it_is_missing(capsys):
    assert main(["tune"]) == 1
    assert "name the axis" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["tune", "tilt"])
    assert info.value.code == 2


def test_tune_an_impossible_gain_margin_names_the_bound(capsys):
    # Within --gm's range (lavctl.bounds.OPTION_RANGES) but beyond what the roll loop can keep.
    assert main(["tune", "roll", "--gm", "60", "--model", str(PROTOTYPE)]) == 1
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert captured.out == "" and len(err) == 1 and "Traceback" not in captured.err
    assert err[0].startswith("lavctl: error: roll: no stable PD keeps") and "(the servos' rest band)" in err[0]
    # docs/cli.md quotes this refusal: it is this line, word for word.
    assert f"$ lavctl tune roll --gm 60\n{err[0]}\n" in (REPO / "docs" / "cli.md").read_text(encoding="utf-8")
    # Beyond the range, refused before any tuning.
    assert main(["tune", "roll", "--gm", "200"]) == 1
    assert capsys.readouterr().err.startswith("lavctl: error: --gm 200: must be in [0, 60] dB")


@pytest.mark.slow  # tunes yaw (a 60 s linear step per evaluation) and flies two gain sets: 20-30 s here
def test_tune_yaw_writes_gains_that_load_back_and_reports_each_set(capsys, tmp_path, designer, params, monkeypatch):
    from lavctl import analyze_axis, load_gains

    import lavctl.cli.tune as tune_cli

    stages = []

    class Recorder:
        def __init__(self, label, enabled):
            stages.append(("enabled", enabled))

        def __call__(self, fraction, stage=None):
            stages.append((round(fraction, 3), stage))

    monkeypatch.setattr(tune_cli, "ProgressBar", Recorder)
    out = tmp_path / "tuned.toml"
    assert main(["tune", "yaw", "--model", str(PROTOTYPE), "--duration", "8", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    text = captured.out
    _assert_plain(text)
    assert "flown at the analysis pose: roll joints lowered 30 deg" in text and f"wrote {out}" in text
    # Its stages go to a bar on a terminal's stderr only (not this test's): a log's stderr stays clean.
    assert stages == [("enabled", False), (0.0, "designing yaw on the linear model at the analysis pose"),
                      (0.8, "check flights of each gain set"), (1.0, "done")] and captured.err == ""
    assert "criterion: flights of 8 s on pattern 7 " in text and "judged over the last 2.66667 s" in text
    for label in ("Table 3: kp 0.1 ", "tuned: kp "):
        assert label in text
    assert text.count("  linear: stable, GM") == 2 and text.count("worst servo") == 2
    assert text.count("saturated") >= 2  # a verdict per flight
    tuned = load_gains(out)
    assert tuned.pitch == params.gains.pitch and tuned.roll == params.gains.roll  # only yaw tuned
    y = tuned.yaw
    line = next(line for line in text.splitlines() if line.startswith("tuned: kp "))
    assert f"kp {y.kp:.4g} N*m/rad, kd {y.kd:.4g} N*m*s/rad" in line
    assert (y.kp, y.kd) != (params.gains.yaw.kp, params.gains.yaw.kd)  # a design, not the start echoed
    # The file's gains meet the targets asked (6 dB both ways, a filter designed) on the model.
    a = analyze_axis(designer.model.axis_plant("yaw"), "yaw", y)
    assert a.stable and a.gain_margin_db >= 6.0 - 0.1 and y.tf > 0


@pytest.mark.parametrize("command", ["tune", "analyze"])
def test_help_shows_defaults_but_no_empty_ones(capsys, command):
    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    _assert_plain(text)
    assert "(default: " in text  # the real defaults are still shown


def test_simulate_prints_the_allocation_classes_and_the_ipopt_check(capsys):
    assert main(["simulate", "--pattern", "2", "--duration", "0.3", "--verify-allocation", "3"]) == 0
    out = capsys.readouterr().out
    for start in ("reference CoG outside the reachable set: ", "allocation not converged (", "allocation failures: ",
                  "IPOPT check of 3 samples", "  reference outside: "):
        assert sum(line.startswith(start) for line in out.splitlines()) == 1, start


def test_simulate_json_has_the_classification_and_the_verification(capsys):
    assert main(["simulate", "--pattern", "2", "--duration", "0.3", "--verify-allocation", "4", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    s, v = data["allocation_summary"], data["allocation_verification"]
    assert s["classification"] == "exact reachable set"
    assert s["unreachable_fraction"] == s["outside_fraction"]
    assert 0 <= s["not_converged_fraction"] <= 1 and s["max_outside_mm"] >= 0
    assert v["samples"] == 4 and v["ipopt_failures"] == 0
    # IPOPT and the exact region decide "out of reach" alike on the same samples.
    assert v["ipopt_outside_fraction"] == v["flight_outside_fraction"]
    assert v["max_cog_difference_mm"] >= 0


@pytest.mark.parametrize("count", ["0", "-3", "2.5", "x"])
def test_verify_allocation_refuses_a_count_that_is_not_a_positive_integer(capsys, count):
    with pytest.raises(SystemExit) as info:
        main(["simulate", "--pattern", "1", "--duration", "0.1", f"--verify-allocation={count}"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == (
        f"lavctl simulate: error: argument --verify-allocation: must be a positive integer, got {count!r}")


def test_verify_allocation_refuses_the_rules(capsys):
    assert main(["simulate", "--pattern", "1", "--duration", "0.1", "--verify-allocation", "2",
                 "--allocation", "rule"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lavctl: error: --verify-allocation checks the NLP allocation")


@pytest.mark.parametrize(
    "argv, message",
    [
        (["simulate", "--pattern", "1", "--duration", "0.0005"],
         "--duration 0.0005 s is shorter than 10 control periods (--dt 0.001 s)"),
        (["simulate", "--ref", ""], "argument --ref: empty: give at least one of pitch=DEG,roll=DEG,yaw=DEG"),
        (["simulate", "--ref", "yaw=5,yaw=6"], "argument --ref: yaw: given twice"),
    ],
)
def test_simulate_refuses_before_flying(capsys, argv, message):
    """One line naming the option, exit 1 (our check) or 2 (argparse's usage error), no traceback."""
    try:
        status = main(argv)
    except SystemExit as exc:
        status = exc.code
    err = capsys.readouterr().err
    assert status in (1, 2) and message in err and "Traceback" not in err


def test_options_are_not_abbreviated_and_negative_e_notation_is_a_number(capsys):
    with pytest.raises(SystemExit) as info:
        main(["simulate", "--pattern", "1", "--dur", "1"])  # --duration, abbreviated
    assert info.value.code == 2 and "unrecognized arguments: --dur" in capsys.readouterr().err
    # -1e-3 is a number of degrees, not an option.
    assert main(["allocate", "--gx", "-1e-3", "--gy", "0", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)
    # A comma list that starts with a negative number is a value too (--prev -5,...).
    assert main(["allocate", "--gx", "0", "--gy", "0", "--solver", "fast", "--json",
                 "--prev", "-5,0,0,0,-1e1,0,0,0"]) == 0
    assert json.loads(capsys.readouterr().out)


def test_allocate_a_failed_solve_is_an_error_not_an_answer(capsys, monkeypatch):
    """A solve that reports failure: one line, exit 1, and no pose printed (the solver made to fail)."""
    import dataclasses

    from lavctl import NlpAllocation

    solve = NlpAllocation.solve

    def failing(self, *args, **kwargs):
        return dataclasses.replace(solve(self, *args, **kwargs), success=False, status="Invalid_Number_Detected")

    monkeypatch.setattr(NlpAllocation, "solve", failing)
    assert main(["allocate", "--gx", "0.005", "--gy", "0"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.strip().startswith("lavctl: error: the ")
    assert "solve failed for the reference CoG (0.005, 0) m: Invalid_Number_Detected" in captured.err


def test_allocate_refuses_an_absurd_reference_before_solving(capsys):
    assert main(["allocate", "--gx", "1e300", "--gy", "0"]) == 1
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.strip() == (
        "lavctl: error: --gx 1e+300: must be in [-1, 1] m (no CoG of a legged flyer lies beyond 1 m of the "
        "body's centre: metres, not millimetres?)")


def test_the_progress_bar_names_its_stage_on_a_terminal_and_prints_a_line_per_stage_otherwise(monkeypatch, capsys):
    import sys

    from lavctl.cli._runtime import ProgressBar

    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    bar = ProgressBar("report", True)
    for f, stage in ((0.0, "tuning"), (0.1, "tuning"), (0.5, "flying Table 4 patterns (1/8)"), (1.0, "done")):
        bar(f, stage)
    bar(0.7)  # a fraction alone (simulate's flights) prints nothing off a terminal
    assert capsys.readouterr().err == "report: tuning\nreport: flying Table 4 patterns (1/8)\n"
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    bar = ProgressBar("report", True)
    bar(0.5, "flying Table 4 patterns (3/8)")
    err = capsys.readouterr().err
    assert err.startswith("\rreport [###############...............]  50.0% flying Table 4 patterns (3/8)")


def test_identify_warns_when_dt_is_the_camera_frame_period():
    import warnings

    from lavctl import LavctlWarning, read_leg_experiment
    from lavctl.cli.identify import _warn_frame_period_dt

    exp = read_leg_experiment(REPO / "tests" / "data" / "roll_steps_example.csv")  # 30 fps
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _warn_frame_period_dt([exp], 1 / 30)
        _warn_frame_period_dt([exp], 1e-3)  # the servo's period: no warning
        _warn_frame_period_dt([exp], 0.02)  # a 50 Hz servo: no warning either
    assert [str(w.message) for w in caught if w.category is LavctlWarning] == [
        "--dt 0.0333333 s is the camera's frame period in roll_steps_example.csv; --dt is the servo's control "
        "period (the paper's 1 kHz: 0.001)"]


@pytest.mark.parametrize("exc, line", [
    (ValueError(""), "lavctl: error: ValueError (no message)"),  # a third-party parser's empty message
    (ValueError("first\n  second"), "lavctl: error: first second"),
])
def test_an_error_is_always_one_line_with_something_in_it(capsys, monkeypatch, exc, line):
    from lavctl.cli import params as params_command

    def fail(args):
        raise exc

    monkeypatch.setattr(params_command, "run", fail)
    assert main(["params"]) == 1
    assert capsys.readouterr().err == line + "\n"


def test_a_librarys_warning_is_one_line_with_its_origin(capsys, monkeypatch):
    import warnings

    from lavctl.cli import params as params_command

    def warn(args):
        warnings.warn("overflow encountered in exp", RuntimeWarning, stacklevel=1)
        return 0

    monkeypatch.setattr(params_command, "run", warn)
    assert main(["params"]) == 0
    err = capsys.readouterr().err.splitlines()
    # Not Python's two-line form with the source line under it, which reads as a crash.
    assert len(err) == 1 and err[0].startswith("lavctl: warning: overflow encountered in exp [RuntimeWarning, ")
    assert err[0].endswith("]") and "test_cli.py:" in err[0]
