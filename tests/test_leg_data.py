"""Leg experiment files: the format, the LED angle, and one-line errors naming file, row and column."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from lavctl.errors import DataFileError
from lavctl.leg_data import LedCamera, read_leg_experiment

from .conftest import REPO

EXAMPLE = REPO / "tests" / "data" / "roll_steps_example.csv"

GOOD = """t_s,theta_ref_deg,theta_deg
0.0,0.0,0.01
0.0333,0.0,-0.02
0.05,10.0,
0.0667,10.0,3.5
0.1,10.0,8.9
"""


def write(tmp_path, text, name="exp.csv"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_reads_frames_and_reference_only_rows(tmp_path):
    exp = read_leg_experiment(write(tmp_path, GOOD))
    assert exp.n_frames == 4
    assert exp.t_frames.tolist() == [0.0, 0.0333, 0.0667, 0.1]
    assert np.degrees(exp.theta_frames) == pytest.approx([0.01, -0.02, 3.5, 8.9], abs=1e-12)
    assert not exp.has_rate and np.all(exp.omega_ref == 0.0)


def test_reference_is_held_from_its_row_on_the_control_grid(tmp_path):
    """The step logged at 0.05 s is in force from the grid instant 0.050 s, not before."""
    exp = read_leg_experiment(write(tmp_path, GOOD))
    ref, rate = exp.reference_on_grid(1e-3)
    assert ref.size == 102  # through 0.100 s, plus one sample for the interpolation
    assert np.all(ref[:50] == 0.0) and np.all(np.degrees(ref[50:]) == pytest.approx(10.0, abs=1e-12))
    assert np.all(rate == 0.0)


def test_led_angle_inverts_the_projection_for_any_zero_and_sense():
    """Step 4 of Section 2: the angle from two LED positions, through +-180 deg without a jump."""
    theta = np.radians(np.linspace(-170.0, 200.0, 50))
    for camera in (LedCamera(), LedCamera(zero_deg=90.0, sense=-1), LedCamera(zero_deg=-30.0)):
        assert camera.angle(camera.project(theta)) == pytest.approx(theta, abs=1e-12)


def test_image_y_points_down():
    """A leg turned +90 deg (counter-clockwise) puts LED 2 above LED 1: smaller image y."""
    led = LedCamera().project([math.pi / 2])[0]
    assert led[3] < led[1] and led[2] == pytest.approx(led[0], abs=1e-9)


def test_led_file_gives_the_same_angles(tmp_path):
    camera = LedCamera()
    theta = np.radians([0.0, 5.0, 12.0])
    led = camera.project(theta)
    rows = ["t_s,theta_ref_deg,led1_x_px,led1_y_px,led2_x_px,led2_y_px"]
    rows += [f"{0.0333 * k},10," + ",".join(repr(float(v)) for v in led[k]) for k in range(3)]
    exp = read_leg_experiment(write(tmp_path, "\n".join(rows) + "\n"))
    assert exp.theta_frames == pytest.approx(theta, abs=1e-12)


def test_example_file_reads(tmp_path):
    exp = read_leg_experiment(EXAMPLE)
    assert exp.led is not None and exp.n_frames > 60
    assert np.all(np.diff(exp.t) > 0)


def test_csv_round_trip(tmp_path):
    exp = read_leg_experiment(EXAMPLE)
    back = read_leg_experiment(exp.to_csv(tmp_path / "copy.csv"))
    assert np.array_equal(back.t, exp.t) and np.array_equal(back.is_frame, exp.is_frame)
    assert np.array_equal(back.theta_ref, exp.theta_ref)
    assert np.array_equal(back.led[exp.is_frame], exp.led[exp.is_frame])


@pytest.mark.parametrize(
    "text, row, column, problem",
    [
        ("t_s,theta_deg\n0,1\n", 1, "theta_ref_deg", "missing from the header"),
        ("t_s,theta_ref_deg\n0,1\n", 1, None, "no measurement"),
        ("t_s,theta_ref_deg,theta_deg,led1_x_px\n0,1,1,2\n", 1, "led1_x_px", "not both"),
        ("t_s,theta_ref_deg,led1_x_px,led1_y_px,led2_x_px\n0,1,1,2,3\n", 1, "led2_y_px", "come as four"),
        ("t_s,theta_ref_deg,theta_dg\n0,1,1\n", 1, "theta_dg", "did you mean 'theta_deg'"),
        ("t_s,theta_ref_deg,theta_deg\n0,1,1\n0.1,abc,2\n", 3, "theta_ref_deg", "not a number: 'abc'"),
        ("t_s,theta_ref_deg,theta_deg\n0,1,1\n0.1,1,nan\n", 3, "theta_deg", "NaN"),
        ("t_s,theta_ref_deg,theta_deg\n0,1,1\n0.1,1,inf\n", 3, "theta_deg", "not finite"),
        ("t_s,theta_ref_deg,theta_deg\n0,1,1\n0.2,1,2\n0.1,1,2\n", 4, "t_s", "time not increasing"),
        ("t_s,theta_ref_deg,theta_deg\n0,1,1\n0,1,2\n", 3, "t_s", "time not increasing"),
        ("t_s,theta_ref_deg,theta_deg\n0,1,1\n,1,2\n", 3, "t_s", "empty cell"),
        ("t_s,theta_ref_deg,theta_deg\n0,1,1\n0.1,1\n", 3, None, "has 2 cells, the header has 3"),
        ("t_s,theta_ref_deg,led1_x_px,led1_y_px,led2_x_px,led2_y_px\n0,1,1,2,3,4\n0.1,1,1,,3,4\n", 3, "led1_y_px", "empty cell in a frame"),
        ("t_s,theta_ref_deg,theta_deg\n0,1,\n0.1,1,\n", None, None, "no measured frames"),
        ("", None, None, "empty file"),
    ],
)
def test_bad_files_name_the_file_row_and_column(tmp_path, text, row, column, problem):
    path = write(tmp_path, text)
    with pytest.raises(DataFileError) as info:
        read_leg_experiment(path)
    err = info.value
    message = str(err)
    assert "\n" not in message and message.startswith(str(path))
    assert err.row == row and err.column == column
    assert problem in message
    if row is not None:
        assert f"row {row}" in message


def test_missing_and_binary_files(tmp_path):
    with pytest.raises(DataFileError, match="cannot read the file"):
        read_leg_experiment(tmp_path / "none.csv")
    path = tmp_path / "bin.csv"
    path.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(DataFileError, match="not a UTF-8 text file"):
        read_leg_experiment(path)


def test_reading_never_modifies_the_file(tmp_path):
    path = write(tmp_path, GOOD)
    before = hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns
    read_leg_experiment(path)
    assert (hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns) == before
