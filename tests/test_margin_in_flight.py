"""The printed gain margin against the nonlinear flight, the gains scaled in flight (issue 27).

On the hardware model the tuned roll (kp 0.109, kd 0.176, tf 0.167 s) keeps a gain margin of 5.35 dB, at 180.8
rad/s (29 Hz): the roll servos' reaction on the body, the path the issue names. Flown with its gains scaled 1
dB below and above that margin (a 2 deg roll step, 6 s), with the servos' Coulomb and Stribeck friction taken
out (a1 = a2 = 0, the smooth friction the linear model stands on): 1 dB below, the 20-40 Hz ringing the step
starts dies away to the IMU noise's floor (to 0.54 deg/s peak to peak from 55; 0.61 at 0.5 dB below); 0.5 dB
above it has grown to 4.4 and 1 dB above it holds at a cycle of about 17 deg/s. With the friction in, the
servo sticks through the cycle's small swings, and the ringing still dies 10 dB above the margin (43 to 14
deg/s; at +15 dB it holds): the margin is the smooth loop's, and the friction's stick adds to it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import signal

import lavctl
from lavctl import ClosedLoop
from lavctl.dynamics.tunable import with_values
from lavctl.linear import analyze_axis
from lavctl.params import AxisGains
from lavctl.tuning import Designer

from .conftest import TUNED_ROLL as TUNED_ROLL_GAINS

TUNED_ROLL = AxisGains(*TUNED_ROLL_GAINS)


@pytest.fixture(scope="module")
def hardware():
    vehicle = lavctl.load_vehicle("prototype-hardware")
    margins = analyze_axis(Designer(vehicle).model.axis_plant("roll"), "roll", TUNED_ROLL).margins
    return vehicle, margins, ClosedLoop(vehicle)


def _ringing(loop, vehicle, scale, params=None):
    """20-40 Hz band of the roll rate, peak to peak over the first and the last half second, deg/s."""
    gains = dataclasses.replace(vehicle.params.gains, roll=AxisGains(TUNED_ROLL.kp * scale, TUNED_ROLL.kd * scale,
                                                                      TUNED_ROLL.tf))
    r = loop.fly(np.radians([0.0, 2.0, 0.0]), 6.0, gains=gains, params=params)
    b, a = signal.butter(2, [20, 40], btype="band", fs=1 / r.dt)
    band = signal.filtfilt(b, a, np.degrees(r.rates[:, 1]))
    return float(np.ptp(band[:500])), float(np.ptp(band[-500:]))


def test_the_tuned_rolls_margin_on_the_hardware_model_is_the_servo_reaction_paths(hardware):
    _, margins, _ = hardware
    assert margins.stable and margins.gain_margin_db == pytest.approx(5.35, abs=0.01)
    assert margins.gain_margin_rad_s == pytest.approx(180.8, rel=0.01)


def test_the_smooth_loop_starts_a_cycle_within_one_db_of_the_margin(hardware):
    vehicle, margins, loop = hardware
    smooth = with_values(vehicle.params, {f"servo.{s}.{a}": 0.0 for s in ("yaw", "roll") for a in ("a1", "a2")})
    first, last = _ringing(loop, vehicle, margins.gain_margin * 10 ** (-1 / 20), smooth)
    assert last < 0.1 * first  # it dies, to the noise's floor
    first, last = _ringing(loop, vehicle, margins.gain_margin * 10 ** (1 / 20), smooth)
    assert last > 0.2 * first  # it holds


def test_the_servos_stick_holds_the_loop_well_past_the_margin(hardware):
    vehicle, margins, loop = hardware
    first, last = _ringing(loop, vehicle, margins.gain_margin * 10 ** (10 / 20))
    assert last < 0.5 * first  # 10 dB above, the ringing still dies (the friction's, not the margin's)
