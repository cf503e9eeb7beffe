"""The analysis scripts run end to end (as a user would) and say what they should."""

from __future__ import annotations

import importlib.util

import matplotlib

matplotlib.use("Agg")

import pytest

from .conftest import REPO


def load_script(name):
    spec = importlib.util.spec_from_file_location(name, REPO / "analysis" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_rotor_curves_script(tmp_path):
    result = load_script("rotor_curves").run(out_dir=tmp_path, plot=True)
    assert result["trim"].speed_rpm[0] == pytest.approx(3667.3, abs=0.1)
    assert [p.name for p in result["figures"]] == ["rotor_curves.png"]
    assert result["figures"][0].stat().st_size > 10_000


def test_leg_step_script(tmp_path):
    result = load_script("leg_step").run(step_deg=10.0, duration=0.5, out_dir=tmp_path, plot=True)
    for axis in ("yaw", "roll"):
        lo, hi = result[axis]["band_deg"]
        err = result[axis]["final_error_deg"]
        assert lo <= err <= hi
        assert abs(err) > 0.01, "a PD servo without I action keeps an offset"
    assert sorted(p.name for p in result["figures"]) == ["leg_step_roll.png", "leg_step_yaw.png"]


def test_table4_flights_script(tmp_path):
    result = load_script("table4_flights").run(duration=1.0, out_dir=tmp_path, plot=True, patterns=(1, 7))
    assert sorted(result["results"]) == [1, 7]
    assert [p.name for p in result["figures"]] == ["pattern_1_nlp.png", "pattern_7_nlp.png"]
    assert result["results"][1].attitude[-1, 0] > 0.05  # pitching towards its 5 deg


def test_identification_study_script(tmp_path):
    result = load_script("identification_study").run(duration=4.0, axes=("roll",), cases=("rich", "stick"),
                                                      out_dir=tmp_path)
    assert result["results"][("roll", "rich")].success
    assert not any(p.identifiable for p in result["results"][("roll", "stick")].parameters)
    assert [p.name for p in result["figures"]] == ["identification_roll.png"]


def test_benchmark_margins_script():
    # Structure only, never timings: the machine is shared. One axis, no tuning (seconds each).
    result = load_script("benchmark_margins").run(repeat=1, actuator_repeat=1, axes=("pitch",), tune_axes=())
    assert list(result["loops"]) == ["pitch"]
    pitch = result["loops"]["pitch"]
    assert set(pitch["ms"]) == {"python_control", "full", "fast", "coarse", "fast_coarse", "screen",
                                "analyze_axis"}
    assert pitch["stable"] and pitch["gm"]["full"]["where"] == "nyquist"
    # The tuner's coarse grid brackets the same crossing; the refinement is exact, so to brentq's precision.
    assert pitch["gm"]["coarse"]["gain_margin_db"] == pytest.approx(pitch["gm"]["full"]["gain_margin_db"], abs=1e-6)
    # The plant reduced once gives the full loop's figures (tests/test_axis_loops.py: to 1e-8).
    for key in ("fast", "fast_coarse", "screen"):
        assert pitch["gm"][key]["gain_margin_db"] == pytest.approx(pitch["gm"]["full"]["gain_margin_db"], abs=1e-6)
    assert result["actuator_loops"]["stable"] and result["actuator_loops"]["channels"] == 10
    assert result["tune"] == {}  # its timings are the script's to print, not this test's to judge


def test_benchmark_closed_loop_baseline_flies_the_same_loop_with_python_control(vehicle):
    import numpy as np

    from lavctl import TABLE4, ClosedLoop

    script = load_script("benchmark_closed_loop")
    loop = ClosedLoop(vehicle, allocation="rule", tunable_params=(), compile=False)
    reference = np.radians(TABLE4[1])
    _, pitch = script.python_control_baseline(vehicle, loop, reference, 0.05)  # its wall time is the benchmark's
    ours = loop.fly(reference, 0.05).attitude[:, 0]
    assert pitch.shape == ours.shape == (50,)
    # The same sampled loop, its plant carried by LSODA with smooth friction against lavctl's ETD-RK4
    # with stick-slip: after 50 ms both have pitched 0.034-0.036 deg towards the 5 deg step, within 10 %
    # of each other (measured 5 %: the legs break away sooner with smooth friction).
    assert np.degrees(pitch[-1]) > 0.03 and np.degrees(ours[-1]) > 0.03
    assert np.max(np.abs(pitch - ours)) < 0.1 * ours[-1]


def test_roll_design_script(tmp_path, vehicle, designer):
    import csv

    script = load_script("roll_design")
    result = script.run(n_kp=2, n_kd=3, tf_values=(0.1,), budget=1, n_infeasible=1, n_best=0, include_tuner=False,
                        boundary=False, friction_factors=(0.5,),
                                            duration=2.0, tail_s=1.0, out_dir=tmp_path, plot=True)
    assert len(result["grid"]) == 3 * 3  # the rest band's kp floor joins the two grid kp
    for row in result["grid"]:
        # Feasible means stable with both margins kept at every crossover.
        kept = row["stable"] and row["pm_worst_deg"] is not None and row["pm_worst_deg"] >= 45.0 \
            and (row["gm_up_db"] is None or row["gm_up_db"] >= 6.0) \
            and (row["gm_down_db"] is None or row["gm_down_db"] <= -6.0)
        assert row["feasible"] == kept
        assert row["kp"] <= result["kp_max"] * (1 + 1e-9)
    assert [f["feasible"] for f in result["flights"]] == [True, False]  # one of each side, feasible first
    assert all(f["pattern"] == 2 for f in result["flights"])
    best = result["best_feasible"]
    assert best is not None and best["feasible"] and not best["saturated"]
    (fr,) = result["friction"]
    assert fr["a2_N_m"] == pytest.approx(0.5 * fr["a2_nominal_N_m"])
    assert fr["a2_nominal_N_m"] == pytest.approx(0.070)  # models/prototype.toml's [servo.roll] a2
    assert (fr["flight"]["kp"], fr["flight"]["kd"]) == (best["kp"], best["kd"])
    front = result["front"]
    assert front and all(not any(g["residual_pp_deg"] < f["residual_pp_deg"] and g["pm_worst_deg"] > f["pm_worst_deg"]
                                 for g in result["flights"] if not g["saturated"]) for f in front)
    with open(tmp_path / "roll_design_flights.csv", encoding="utf-8") as fh:
        assert len(list(csv.DictReader(fh))) == len(result["flights"]) + 1  # + the friction flight
    assert [p.name for p in result["figures"]] == ["roll_design.png"]
    # The margins' edge: feasible, and 1 % more kd (10 bisections of a 25 % step leave < 0.03 %) is not.
    plant = designer.model.axis_plant("roll")
    (edge,) = script.boundary_designs(plant, [0.05], tf_values=(0.19,))
    assert edge["feasible"] and edge["pm_worst_deg"] == pytest.approx(45.0, abs=0.5)
    assert not script.margins_of(plant, 0.05, edge["kd"] * 1.01, 0.19)["feasible"]


FIGURE_SCRIPTS = ("identification_study", "leg_step", "limit_cycle", "reachable_cog", "roll_design", "rotor_curves",
                  "table4_flights")


@pytest.mark.parametrize("name", FIGURE_SCRIPTS)
def test_each_script_writes_into_its_own_folder_never_the_reports(name):
    module = load_script(name)
    out = getattr(module, "DEFAULT_OUT", None) or module.OUT
    assert out == REPO / "analysis" / "out" / name
    # The folder is ignored by git, so a run leaves the checkout clean.
    assert "analysis/out/" in (REPO / ".gitignore").read_text().splitlines()


def test_no_script_names_the_reports_folder_as_an_output():
    for path in (REPO / "analysis").glob("*.py"):
        text = path.read_text(encoding="utf-8")
        assert '"reports" / "figures"' not in text and "reports/figures/identification" not in text, path.name
