"""Leg experiment files: the format, the LED angle, and one-line errors naming file, row and column."""

from __future__ import annotations

import dataclasses
import hashlib
import math

import numpy as np
import pytest

from lavctl import DataFileError
from lavctl.identification.experiments import ADDED_GRAVITY_MOMENT, ADDED_INERTIA, LedCamera, read_leg_experiment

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


def test_calibration_columns_round_trip_exactly(tmp_path):
    """A load written by to_csv reads back bit for bit; a plain experiment's file gains no columns."""
    plain = read_leg_experiment(EXAMPLE)
    assert plain.added_inertia == 0.0 and plain.added_gravity_moment == 0.0 and plain.calibration == ""
    header = plain.to_csv(tmp_path / "plain.csv").read_text(encoding="utf-8").splitlines()[0]
    assert ADDED_INERTIA not in header and ADDED_GRAVITY_MOMENT not in header
    # Values with no short decimal form, and a negative moment (a mass hung on the other side).
    loads = ((2 * 0.04 * 0.08**2, 0.0, "added inertia"), (0.04 * 0.08**2, -0.04 * 9.80665 * 0.08, "hanging mass"))
    for inertia, moment, label in loads:
        exp = dataclasses.replace(plain, added_inertia=inertia, added_gravity_moment=moment)
        back = read_leg_experiment(exp.to_csv(tmp_path / "calib.csv"))
        assert back.added_inertia == inertia and back.added_gravity_moment == moment
        assert back.calibration == label
        assert np.array_equal(back.t, exp.t) and np.array_equal(back.led[exp.is_frame], exp.led[exp.is_frame])


def test_calibration_columns_read_from_hand_written_files(tmp_path):
    text = (
        "t_s,added_gravity_moment_N_m,theta_ref_deg,theta_deg,added_inertia_kg_m2\n"
        "0,-0.0314,0,0,0\n0.05,-0.0314,10,,0\n0.1,-0.0314,10,4,0\n"
    )
    exp = read_leg_experiment(write(tmp_path, text))
    assert exp.added_gravity_moment == -0.0314 and exp.added_inertia == 0.0  # zero inertia is allowed
    assert exp.calibration == "hanging mass" and exp.n_frames == 2


def test_an_experiment_refuses_a_load_it_could_not_write():
    plain = read_leg_experiment(EXAMPLE)
    with pytest.raises(ValueError, match="added_inertia"):
        dataclasses.replace(plain, added_inertia=-1e-4)
    with pytest.raises(ValueError, match="added_gravity_moment"):
        dataclasses.replace(plain, added_gravity_moment=math.inf)


CAL = "t_s,theta_ref_deg,theta_deg,"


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
        # Increasing, by a subnormal step: named as too close, not as "not increasing".
        ("t_s,theta_ref_deg,theta_deg\n0,1,1\n1e-320,1,2\n", 3, "t_s", "rows closer than 1e-09 s are one instant"),
        ("t_s,theta_ref_deg,theta_deg\n0,1,1\n,1,2\n", 3, "t_s", "empty cell"),
        ("t_s,theta_ref_deg,theta_deg\n0,1,1\n0.1,1\n", 3, None, "has 2 cells, the header has 3"),
        ("t_s,theta_ref_deg,led1_x_px,led1_y_px,led2_x_px,led2_y_px\n0,1,1,2,3,4\n0.1,1,1,,3,4\n", 3, "led1_y_px",
         "empty cell in a frame"),
        ("t_s,theta_ref_deg,theta_deg\n0,1,\n0.1,1,\n", None, None, "no measured frames"),
        ("", None, None, "empty file"),
        (CAL + "added_inertia_kg_m2\n0,1,1,5e-4\n0.1,1,,\n", 3, ADDED_INERTIA,
         "empty cell: an added-inertia experiment needs its added inertia in every row"),
        (CAL + "added_gravity_moment_N_m\n0,1,1,\n0.1,1,2,0.03\n", 2, ADDED_GRAVITY_MOMENT,
         "empty cell: a hanging-mass experiment needs its added gravity moment in every row"),
        (CAL + "added_inertia_kg_m2\n0,1,1,-5e-4\n", 2, ADDED_INERTIA, "negative added inertia (-0.0005 kg*m^2)"),
        (CAL + "added_inertia_kg_m2\n0,1,1,5e-4\n0.1,1,2,5e-4\n0.2,1,2,6e-4\n0.3,1,2,7e-4\n", 4, ADDED_INERTIA,
         "0.0006 differs from 0.0005 in row 2: the added inertia is one value per file"),
        (CAL + "added_gravity_moment_N_m\n0,1,1,0.03\n0.1,1,2,-0.03\n", 3, ADDED_GRAVITY_MOMENT,
         "differs from 0.03 in row 2"),
        (CAL + "added_inertia_kg_m2\n0,1,1,5e-4 kg\n", 2, ADDED_INERTIA, "not a number: '5e-4 kg'"),
        (CAL + "added_gravity_moment_N_m\n0,1,1,nan\n", 2, ADDED_GRAVITY_MOMENT, "NaN"),
        (CAL + "added_gravity_moment_N_m\n0,1,1,-inf\n", 2, ADDED_GRAVITY_MOMENT, "not finite"),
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


def _example_rows():
    import csv

    with EXAMPLE.open(newline="") as fh:
        return list(csv.reader(fh))


def _write_rows(tmp_path, rows, name="bad.csv"):
    import csv

    path = tmp_path / name
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    return path


def _frame_line(rows, after: int) -> int:
    """Index (0-based, header 0) of the first frame row at or after ``after``: its line number is that + 1."""
    return next(i for i in range(after, len(rows)) if rows[i][2].strip())


def test_the_example_file_passes_the_frame_checks():
    # The checks refuse no real-looking data: 0.5 px noise, 30 fps steps (the example's own frames).
    assert read_leg_experiment(EXAMPLE).n_frames > 50


def test_a_one_frame_led_swap_is_refused_with_its_row(tmp_path):
    rows = _example_rows()
    k = _frame_line(rows, 60)
    r = rows[k]
    r[2], r[3], r[4], r[5] = r[4], r[5], r[2], r[3]  # LED 1 and LED 2 exchanged in this row only
    with pytest.raises(DataFileError, match=rf"bad\.csv: row {k + 1}: the angle jumps by [+-]1[5-8]\d deg: LED 1 and "
                                            "LED 2 swapped in this frame and back in the next"):
        read_leg_experiment(_write_rows(tmp_path, rows))


def test_leds_swapped_from_a_row_on_are_refused_at_that_row(tmp_path):
    rows = _example_rows()
    k = _frame_line(rows, 60)
    for r in rows[k:]:
        if r[2].strip():
            r[2], r[3], r[4], r[5] = r[4], r[5], r[2], r[3]
    with pytest.raises(DataFileError, match=rf"row {k + 1}: the angle jumps by [+-]1[5-8]\d deg: LED 1 and LED 2 "
                                            r"swapped in \d+ ms since the frame in row \d+"):
        read_leg_experiment(_write_rows(tmp_path, rows))


@pytest.mark.parametrize("cell, value", [(4, "1e7"), (4, "-1e300"), (3, "0.5")])
def test_an_absurd_led_coordinate_is_refused_with_its_row(tmp_path, cell, value):
    rows = _example_rows()
    k = _frame_line(rows, 80)
    rows[k][cell] = value  # far outside the image, or LED 1 moved onto LED 2's side at y = 0
    with pytest.raises(DataFileError, match=rf"row {k + 1}: the two LEDs are .* px apart against .* px in the file's "
                                            "other frames: a coordinate is wrong"):
        read_leg_experiment(_write_rows(tmp_path, rows))


def test_an_angle_spike_and_an_angle_beyond_a_turn_are_refused_with_their_row(tmp_path):
    text = GOOD.replace("0.0667,10.0,3.5", "0.0667,10.0,1e300")
    with pytest.raises(DataFileError, match=r"row 5: the angle jumps by \+1e\+300 deg in this frame and back"):
        read_leg_experiment(write(tmp_path, text))
    text = GOOD.replace("0.1,10.0,8.9", "0.1,10.0,400")  # the last frame: a jump, not a spike
    with pytest.raises(DataFileError, match=r"row 6: the angle jumps by \+396.5 deg in 33 ms"):
        read_leg_experiment(write(tmp_path, text))
    slow = "t_s,theta_ref_deg,theta_deg\n0,0,0\n1,0,200\n2,0,400\n"  # slow enough for a leg, but beyond a turn
    with pytest.raises(DataFileError, match=r"row 4: column 'theta_deg': 400 deg is more than a full turn"):
        read_leg_experiment(write(tmp_path, slow))
    ref = GOOD.replace("0.05,10.0,", "0.05,1e9,")
    with pytest.raises(DataFileError, match=r"row 4: column 'theta_ref_deg': 1e\+09 deg is more than a full turn"):
        read_leg_experiment(write(tmp_path, ref))


def test_real_steps_between_sparse_frames_are_not_spikes(tmp_path):
    # A 2 fps camera on a +-81 deg step sequence: out 97 deg and back 162 deg over 1.5 s is a leg's motion
    # (about 170 deg/s), not a bad frame; the same three angles 67 ms apart are (the spike test above).
    text = "t_s,theta_ref_deg,theta_deg\n0,0,0\n0.5,16,16.2\n1.0,-81,-81\n1.5,81,81\n"
    assert read_leg_experiment(write(tmp_path, text)).n_frames == 4
    fast = "t_s,theta_ref_deg,theta_deg\n0,0,0\n0.0333,16,16.2\n0.0667,-81,-81\n0.1,81,81\n"
    with pytest.raises(DataFileError, match=r"row 4: the angle jumps by -97.2 deg in this frame and back"):
        read_leg_experiment(write(tmp_path, fast))


def test_byte_identical_files_and_identical_experiments_are_refused_naming_both(tmp_path):
    from lavctl.identification.experiments import check_distinct_experiments, check_distinct_files

    a = write(tmp_path, GOOD, "a.csv")
    b = write(tmp_path, GOOD, "b.csv")
    c = write(tmp_path, GOOD.replace("8.9", "8.8"), "c.csv")
    check_distinct_files([a, c])  # differing bytes pass
    with pytest.raises(DataFileError, match=rf"^{b}: byte-identical to {a}: the same experiment given twice"):
        check_distinct_files([a, c, b])
    exps = [read_leg_experiment(p) for p in (a, c)]
    check_distinct_experiments(exps)
    with pytest.raises(DataFileError, match=rf"^{b}: the same samples as {a}"):
        check_distinct_experiments([*exps, read_leg_experiment(b)])
