"""The servos' PWM frames (the optional [servo_pwm] section), in the flight and in the lifted linear loops.

Issue 27's table, from an independent analysis of the sampled loops (its own multirate loop closing): a
servo command frame at 333 / 200 / 50 Hz (sample and hold) takes Table 3's roll to a largest stable gain
scale of 0.037 / 0.021 / 0.006 and the tuned roll (kp 0.109, kd 0.176, tf 0.167 s) to +13.5 / +8.9 /
+0.5 dB; with a 98 Hz gyro low-pass and one sample of delay beside 333 Hz frames, 0.022 and +3.3 dB; with
42 Hz, one sample and 50 Hz frames, 0.0073 and unstable (at 95.6 rad/s). lavctl's loops must agree within
5 %. The gain margins are compared as factors (a scale, as Table 3's column is): 5 % of a margin in dB
means nothing near 0 dB, where the 50 Hz row sits.
"""

from __future__ import annotations

import math
import re

import control
import numpy as np
import pytest

import lavctl
from lavctl import TABLE4, ClosedLoop
from lavctl.dynamics.servo import pd_voltage
from lavctl.errors import ModelFileError
from lavctl.linear import (actuator_loops, analyze_axis, closed_loop, lift_plant, periodic_spectral_radius,
                           plant_controller)
from lavctl.linear.axis_loops import controller
from lavctl.params import AxisGains
from lavctl.tuning import Designer

from .conftest import REPO
from .conftest import TUNED_ROLL as TUNED_ROLL_GAINS
from .conftest import write_on_prototype

TUNED_ROLL = AxisGains(*TUNED_ROLL_GAINS)


def _model(folder, frame_hz, *, resolution_deg=0.0, deadband_deg=0.0, sensors_hz=None, delay=None):
    sections = {"servo_pwm": {"frame_rate": (frame_hz, "Hz"), "resolution": (resolution_deg, "deg"),
                              "deadband": (deadband_deg, "deg")}}
    if sensors_hz is not None:
        sections["sensors"] = {"gyro_lowpass_hz": (sensors_hz, "Hz")}
    if delay is not None:
        sections["timing"] = {"computation_delay": (delay, "1")}
    return write_on_prototype(folder / f"pwm{frame_hz:g}-{sensors_hz}-{delay}.toml", sections)


def _scale_and_margin(vehicle):
    """Table 3's roll's largest stable scale, and the tuned roll's margins."""
    plant = Designer(vehicle).model.axis_plant("roll")
    t3 = analyze_axis(plant, "roll", vehicle.params.gains.roll).margins
    assert not t3.stable
    return plant, t3.gain_range.upper_limit(1e-3), analyze_axis(plant, "roll", TUNED_ROLL).margins


@pytest.mark.parametrize("hz, table3, tuned_db", [(1000 / 3, 0.037, 13.5), (200, 0.021, 8.9), (50, 0.006, 0.5)])
def test_servo_frames_give_issue_27s_gain_scales(tmp_path, hz, table3, tuned_db):
    _, scale, tuned = _scale_and_margin(_model(tmp_path, hz))
    assert scale == pytest.approx(table3, rel=0.05)
    assert tuned.stable and tuned.gain_margin == pytest.approx(10 ** (tuned_db / 20), rel=0.05)


def test_frames_with_the_filter_and_the_delay_give_the_tables_combined_rows(tmp_path):
    """98 Hz, one sample, 333 Hz: Table 3 0.0223 (the table 0.022); the tuned roll 3.64 dB, a factor of 1.52
    against the table's 3.3 dB (1.46, 4 % less). The table's 3.3 dB is a rounded figure of a loop whose
    other rows lavctl meets to 1-2 %; the difference is within the 5 % asked, in the scale, not in dB."""
    _, scale, tuned = _scale_and_margin(_model(tmp_path, 1000 / 3, sensors_hz=98, delay=1))
    assert scale == pytest.approx(0.022, rel=0.05)
    assert tuned.stable and tuned.gain_margin == pytest.approx(10 ** (3.3 / 20), rel=0.05)
    # 42 Hz, one sample, 50 Hz: Table 3 0.0073; the tuned roll unstable, its growing mode at 95.6 rad/s.
    plant, scale, tuned = _scale_and_margin(_model(tmp_path, 50, sensors_hz=42, delay=1))
    assert scale == pytest.approx(0.0073, rel=0.05)
    assert not tuned.stable
    poles = closed_loop(plant, TUNED_ROLL).poles()
    growing = poles[np.abs(poles) > 1]
    assert growing.size == 2  # one complex pair (sampled at the 20 ms frame, its Nyquist 157 rad/s)
    assert float(np.max(np.abs(np.angle(growing)))) / plant.dt == pytest.approx(95.6, rel=0.05)


@pytest.mark.parametrize("n", [3, 5, 20])
def test_the_lifted_loop_is_the_periodic_loop(vehicle, n):
    """The lifted loop's closed-loop spectral radius equals the periodic loop's own monodromy over a frame
    (built sample by sample, independently), at the gains and either side of the stability boundary."""
    undelayed = Designer(vehicle).model.axis_plant("roll")
    reduced = control.minreal(undelayed, 1e-9, verbose=False)  # its hidden modes sit on |z| = 1 either way
    lifted = lift_plant(reduced, n)
    for gains in (vehicle.params.gains.roll, TUNED_ROLL):
        k_sampled = controller(gains, undelayed.dt)
        for scale in (0.01, 0.3, 1.0, 3.0):
            scaled = AxisGains(gains.kp * scale, gains.kd * scale, gains.tf)
            ours = float(np.max(np.abs(closed_loop(lifted, scaled).poles())))
            exact = periodic_spectral_radius(reduced, k_sampled, n, gain=scale)
            # The lifted radius is per frame; the monodromy's too (both over n periods).
            assert ours == pytest.approx(exact, rel=1e-9, abs=1e-12), (gains, scale)
    assert plant_controller(TUNED_ROLL, lifted).ninputs == 2 * n


def test_a_framed_loop_that_moves_the_rotors_is_refused_and_why(tmp_path, vehicle):
    """The yaw torque moves the rotors (every period in flight) and the servos (per frame): a loop of two
    rates, which the linear loops do not model and so refuse, with the loop at the actuators. Why not hold
    the rotors too: the periodic loop (Table 3's yaw on the two paths, servos held for 3 periods) is stable
    to a gain scale of 21.4 with the rotors every period, as the frame-less loop (its GM 21.2), and to 5.0
    with them held. (The yaw plant keeps the other axes' modes at |z| = 1 + 2e-7, which no yaw gain moves:
    unstable is read as a radius past 1 + 1e-3.)"""
    model = Designer(_model(tmp_path, 1000 / 3)).model
    for call in (lambda: model.axis_plant("yaw"), lambda: actuator_loops(model, vehicle.params.gains)):
        with pytest.raises(ValueError, match="moves the rotors every control period.*two rates"):
            call()
    s, tmap = model.sys, np.asarray(model.torque_map)[:, 2]
    servo, rotor = tmap.copy(), tmap.copy()
    servo[16:], rotor[:16] = 0.0, 0.0
    b = np.asarray(s.B) @ np.column_stack([servo, rotor])
    two = control.c2d(control.ss(s.A, b, np.asarray(s.C)[[2, 5]], np.zeros((2, 2))), 1e-3, "zoh")
    k = controller(vehicle.params.gains.yaw, 1e-3)
    both = control.ss(k.A, k.B, np.vstack([k.C, k.C]), np.vstack([k.D, k.D]), 1e-3)  # one command to both
    scales = np.geomspace(1, 100, 201)  # 2.3 % steps

    def first_unstable(held):
        return next(g for g in scales if periodic_spectral_radius(two, both, 3, held=held, gain=g) > 1 + 1e-3)

    assert first_unstable([0]) == pytest.approx(21.4, rel=0.03)
    assert first_unstable([0, 1]) == pytest.approx(5.0, rel=0.03)


def test_the_servos_hold_a_frames_rounded_reference(tmp_path):
    """In flight, the servos' voltage follows Eq. 6 of the reference sent at the frame's first period,
    rounded to the resolution, through the deadband; a frame every third period."""
    vehicle = _model(tmp_path, 1000 / 3, resolution_deg=0.09, deadband_deg=0.18)
    loop = ClosedLoop(vehicle, compile=False)
    assert loop.frame_periods == 3
    r = loop.fly(np.radians(TABLE4[2]), 0.03)
    p, res, band = vehicle.params, math.radians(0.09), math.radians(0.18)
    servos = [p.servo.yaw] * 4 + [p.servo.roll] * 4
    for k in range(r.t.size):
        start = 3 * (k // 3)
        sent = res * np.floor(r.theta_ref[start] / res + 0.5)
        expected = [float(pd_voltage(servos[j], r.theta[k, j], r.states[k, 21 + j], sent[j], 0.0, band))
                    for j in range(8)]
        assert np.allclose(r.servo_voltage[k], expected, rtol=0, atol=1e-12), k
    moved = np.abs(np.diff(r.theta_ref[:, 4])) > 0
    assert moved[:6].any()  # the reference did change inside frames, and the servos did not follow it there


def test_a_frame_rate_no_whole_number_of_periods_makes_is_refused_naming_the_key(tmp_path):
    vehicle = _model(tmp_path, 300)
    with pytest.raises(ModelFileError, match=r"servo_pwm\.frame_rate: 300 Hz is 3\.33 control periods.*333\.3 Hz"):
        ClosedLoop(vehicle, compile=False)
    with pytest.raises(ValueError, match=r"300 Hz is 3\.33 control periods"):
        Designer(vehicle).model.axis_plant("roll")


@pytest.mark.parametrize("key, value, words", [("resolution", -0.1, "must not be negative"),
                                               ("deadband", 6.0, r"must be in \[0, 5\] deg"),
                                               ("frame_rate", 0.0, "must be positive")])
def test_bad_servo_pwm_values_are_refused_naming_the_key(tmp_path, key, value, words):
    values = {"frame_rate": 50.0, "resolution": 0.0, "deadband": 0.0, key: value}
    with pytest.raises(ModelFileError, match=rf"servo_pwm\.{key}.*{words}"):
        _model(tmp_path, values["frame_rate"], resolution_deg=values["resolution"], deadband_deg=values["deadband"])


def test_the_documented_hobby_servo_section_loads_and_frames_every_third_period(tmp_path):
    """docs/model-file.md's [servo_pwm] example, on the prototype: 1000/3 Hz, 0.09 and 0.18 deg."""
    text = (REPO / "docs" / "model-file.md").read_text(encoding="utf-8")
    snippet = re.search(r"```toml\n(\[servo_pwm\]\n.*?)```", text, re.S).group(1)
    path = tmp_path / "hobby.toml"
    path.write_text('[vehicle]\nname = "hobby"\ndescription = "t"\nbase = "prototype"\n\n' + snippet, encoding="utf-8")
    pwm = lavctl.load_vehicle(path).params.servo_pwm
    assert pwm.frame_periods(1e-3) == 3
    assert (math.degrees(pwm.resolution), math.degrees(pwm.deadband)) == pytest.approx((0.09, 0.18), rel=1e-12)
