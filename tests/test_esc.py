"""The speed controllers' input lag (the optional [esc] section), in the flight and in the sampled loops alike."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from lavctl import ClosedLoop
from lavctl.dynamics.rotor import speed_controller_voltage
from lavctl.errors import ModelFileError
from lavctl.linear import analyze_axis, loop, loop_margins
from lavctl.tuning import Designer

from .conftest import on_prototype

LAG_S = 1.25e-3  # half of a 400 Hz frame


def _model(folder, lag_s=LAG_S):
    return on_prototype(folder / "esc.toml", "esc", "lag", lag_s * 1e3, "ms")


def test_the_lagged_yaw_plant_is_python_controls_composition(tmp_path, vehicle):
    """The yaw plant's rotor share through c / (z - c) z (1 - c) against python-control's own series of the
    two-input plant, the lag on the rotors' input, and the sum: the same margins (1e-9 relative, 1e-7 deg)."""
    lagged = _model(tmp_path)
    ours = Designer(lagged).model.axis_plant("yaw")
    model = Designer(vehicle).model
    s, column = model.sys, np.asarray(model.torque_map)[:, 2]
    servo, rotor = column.copy(), column.copy()
    servo[16:], rotor[:16] = 0.0, 0.0
    two = control.c2d(control.ss(s.A, np.asarray(s.B) @ np.column_stack([servo, rotor]),
                                 np.asarray(s.C)[[2, 5]], np.zeros((2, 2))), 1e-3, "zoh")
    c = math.exp(-1e-3 / LAG_S)
    lag = control.ss(control.tf([1 - c, 0], [1, -c], 1e-3))
    inputs = control.append(control.ss([], [], [], 1, 1e-3), lag) * control.ss([], [], [], [[1], [1]], 1e-3)
    theirs = two * inputs
    g = vehicle.params.gains.yaw
    a, b = loop_margins(loop(ours, g), disk=False), loop_margins(loop(theirs, g), disk=False)
    assert a.gain_margin == pytest.approx(b.gain_margin, rel=1e-9)
    assert a.phase_margin_deg == pytest.approx(b.phase_margin_deg, abs=1e-7)  # deg: two realisations' rounding
    # Table 3's yaw crosses over through the rotors: the lag costs it phase there (100.4 to 94.0 deg) and cuts
    # the rotor path's gain at its phase crossing (GM 26.5 to 30.9 dB); pitch and roll do not see it.
    plain = analyze_axis(model.axis_plant("yaw"), "yaw", g).margins
    assert (plain.phase_margin_deg, a.phase_margin_deg) == pytest.approx((100.4, 94.0), abs=0.05)
    assert (plain.gain_margin_db, a.gain_margin_db) == pytest.approx((26.5, 30.9), abs=0.05)
    for axis in ("pitch", "roll"):
        assert np.allclose(Designer(lagged).model.axis_plant(axis).A, model.axis_plant(axis).A, rtol=0, atol=0)


def test_the_speed_controllers_act_on_the_lagged_reference(tmp_path):
    """In flight, each sample's rotor voltage is Eq. 7 of the lagged reference, e[k] = c e[k-1] + (1 - c) r[k]
    from e[-1] the initial speeds, recomputed here from the logged references."""
    vehicle = _model(tmp_path)
    r = ClosedLoop(vehicle, compile=False).fly(np.radians([0.0, 0.0, 0.5]), 0.1)  # inside the yaw torque limit
    c = math.exp(-r.dt / LAG_S)
    e = r.psi[0].copy()
    worst = 0.0
    for k in range(r.t.size):
        e = c * e + (1 - c) * r.psi_ref[k]
        expected = [float(speed_controller_voltage(vehicle.params.rotor, e[j], r.psi[k, j])) for j in range(2)]
        worst = max(worst, float(np.max(np.abs(r.rotor_voltage[k] - expected))))
    assert worst < 1e-9
    assert float(np.max(np.ptp(r.psi_ref, axis=0))) > 0.5  # rad/s: the reference did move


def test_a_lag_not_positive_is_refused_naming_the_key(tmp_path):
    with pytest.raises(ModelFileError, match=r"esc\.lag.*must be positive"):
        _model(tmp_path, 0.0)
