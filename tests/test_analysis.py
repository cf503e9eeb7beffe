"""The analysis scripts run end to end (as a user would) and say what they should."""

from __future__ import annotations

import importlib.util
import math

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
    result = load_script("identification_study").run(duration=4.0, axes=("roll",), cases=("rich", "stick"), out_dir=tmp_path)
    assert result["results"][("roll", "rich")].success
    assert not any(p.identifiable for p in result["results"][("roll", "stick")].parameters)
    assert [p.name for p in result["figures"]] == ["identification_roll.png"]


def test_benchmark_margins_script():
    # Structure only, never timings: the machine is shared. One axis, no tuning (seconds each).
    result = load_script("benchmark_margins").run(repeat=1, actuator_repeat=1, axes=("pitch",), tune_axes=())
    assert list(result["loops"]) == ["pitch"]
    pitch = result["loops"]["pitch"]
    assert set(pitch["ms"]) == {"python_control", "full", "coarse", "analyze_axis"}
    assert all(math.isfinite(t) and t > 0 for t in pitch["ms"].values())
    assert pitch["stable"] and pitch["gm"]["full"]["where"] == "nyquist"
    # The tuner's coarse grid brackets the same crossing; the refinement is exact, so to brentq's precision.
    assert pitch["gm"]["coarse"]["gain_margin_db"] == pytest.approx(pitch["gm"]["full"]["gain_margin_db"], abs=1e-6)
    assert result["actuator_loops"]["stable"] and result["actuator_loops"]["channels"] == 10
    assert math.isfinite(result["actuator_loops"]["ms"]) and result["tune"] == {}
