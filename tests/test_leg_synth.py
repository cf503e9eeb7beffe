"""Synthetic leg experiments: timing, reference log, noise level, and what each profile excites."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lavctl.leg_data import LedCamera
from lavctl.leg_response import simulate_leg
from lavctl.leg_synth import PROFILES, reference_profile, synthesize_experiment


@pytest.fixture(scope="module")
def steps(vehicle):
    return synthesize_experiment(vehicle, "roll", "steps", duration=6.0, rng=np.random.default_rng(1))


def test_frames_are_30_fps_off_the_control_grid(steps):
    t = steps.t_frames
    assert t.size == 179 and np.diff(t) == pytest.approx(1 / 30, abs=1e-12)
    assert np.all(np.diff(steps.t) > 0)
    off_grid = np.abs(t * 1000 - np.round(t * 1000)) > 1e-6
    assert off_grid.mean() > 0.6  # two frames in three fall between control instants


def test_the_reference_log_reproduces_the_profile_exactly(vehicle, steps):
    ref, rate = steps.reference_on_grid(1e-3)
    profile, prate = reference_profile("steps", 6.0, reach=0.9 * math.radians(90))
    assert np.array_equal(ref[: profile.size], profile[: ref.size])
    assert np.all(rate == 0.0) and np.all(prate == 0.0)


def test_angle_noise_is_the_pixel_noise_through_the_led_geometry(vehicle):
    """sigma_theta = sqrt(2) sigma_px / d for LEDs d = 300 px apart: 0.135 deg at 0.5 px."""
    exp = synthesize_experiment(vehicle, "yaw", "stick", duration=30.0, rng=np.random.default_rng(2))
    response = simulate_leg(vehicle.leg_servo("yaw"), theta_ref=exp.reference_on_grid(1e-3)[0])
    err = exp.theta_frames - response.angle_at(exp.t_frames)
    expected = math.sqrt(2) * 0.5 / (LedCamera().scale_px_per_m * 0.06)
    # 899 frames: the sample sd is within 3/sqrt(2 n) = 7 % of the true one.
    assert np.std(err) == pytest.approx(expected, rel=0.07)


def test_dropped_frames(vehicle):
    exp = synthesize_experiment(vehicle, "roll", "steps", duration=6.0, drop_fraction=0.3, rng=np.random.default_rng(3))
    assert exp.n_frames == round(179 * 0.7)
    assert np.max(np.diff(exp.t_frames)) > 1.5 / 30


@pytest.mark.parametrize("kind", PROFILES)
def test_what_each_profile_excites(vehicle, kind):
    """steps clip the voltage, sines carry a rate, small steps stay linear, stick never moves."""
    leg = vehicle.leg_servo("roll")
    ref, rate = reference_profile(kind, 10.0, reach=0.9 * math.radians(90))
    r = simulate_leg(leg, theta_ref=ref, omega_ref=rate)
    clipped = np.mean(np.abs(r.voltage) >= leg.servo.supply_voltage)
    moving = np.mean(r.omega != 0.0)
    expect = {
        "steps": (clipped > 0.2, moving > 0.3, not rate.any()),
        "sines": (clipped > 0.05, moving > 0.7, np.abs(rate).max() > 5.0),
        "small-steps": (clipped < 0.001, moving > 0.05, not rate.any()),
        "stick": (clipped == 0.0, moving == 0.0, not rate.any()),
    }[kind]
    assert all(expect), (clipped, moving)


def test_bad_arguments(vehicle):
    with pytest.raises(ValueError, match="unknown profile"):
        reference_profile("chirp", 5.0)
    with pytest.raises(ValueError, match="measure"):
        synthesize_experiment(vehicle, "roll", "steps", measure="video")
    with pytest.raises(ValueError, match="drop_fraction"):
        synthesize_experiment(vehicle, "roll", "steps", drop_fraction=1.0)
