"""The gyro's low-pass (the optional [sensors] section), in the flight and in the sampled linear loops alike.

Issue 27's table, from an independent analysis of the sampled loops: a first-order gyro low-pass of the
MPU-6000 class at 98 Hz takes Table 3's roll to a largest stable gain scale of 0.048 and the tuned roll
(kp 0.109, kd 0.176, tf 0.167 s) to +9.2 dB; at 42 Hz, to 0.055 and +5.7 dB. lavctl's loops must agree
within 5 %. The second-order Butterworth rows: see the second-order tests below.
"""

from __future__ import annotations

import math

import casadi as ca
import control
import numpy as np
import pytest

import lavctl
from lavctl import TABLE4, ClosedLoop
from lavctl.controllers.attitude import attitude_rates_pry
from lavctl.dynamics.plant import OMEGA_B, QUAT
from lavctl.errors import ModelFileError
from lavctl.linear import analyze_axis, loop, loop_margins
from lavctl.params import AxisGains
from lavctl.tuning import Designer

from .conftest import TUNED_ROLL as TUNED_ROLL_GAINS
from .conftest import on_prototype, write_on_prototype

TUNED_ROLL = AxisGains(*TUNED_ROLL_GAINS)


def _model(folder, hz) -> lavctl.Vehicle:
    return on_prototype(folder / f"gyro{hz}.toml", "sensors", "gyro_lowpass_hz", hz, "Hz")


@pytest.mark.parametrize("hz, table3, tuned_db", [(98, 0.048, 9.2), (42, 0.055, 5.7)])
def test_the_gyro_low_pass_gives_issue_27s_gain_scales(tmp_path, hz, table3, tuned_db):
    vehicle = _model(tmp_path, hz)
    plant = Designer(vehicle).model.axis_plant("roll")
    t3 = analyze_axis(plant, "roll", vehicle.params.gains.roll).margins
    assert not t3.stable and t3.gain_range.upper_limit(1e-3) == pytest.approx(table3, rel=0.05)
    tu = analyze_axis(plant, "roll", TUNED_ROLL).margins
    assert tu.stable and 20 * math.log10(tu.gain_margin) == pytest.approx(tuned_db, rel=0.05)


def test_the_filtered_plant_is_the_filter_after_the_plants_rate(tmp_path, vehicle):
    """axis_plant's filtered rate against python-control's own composition of the filter and the plant."""
    plant = Designer(_model(tmp_path, 98)).model.axis_plant("roll")
    undelayed = Designer(vehicle).model.axis_plant("roll")
    b = math.exp(-2 * math.pi * 98 * undelayed.dt)
    gyro = control.ss(b, 1 - b, 1, 0, undelayed.dt)  # g[k] = b g[k-1] + (1 - b) y[k-1]
    theirs = control.append(control.ss([], [], [], 1, undelayed.dt), gyro) * undelayed
    ours_m = loop_margins(loop(plant, TUNED_ROLL), disk=False)
    theirs_m = loop_margins(loop(theirs, TUNED_ROLL), disk=False)
    assert ours_m.gain_margin == pytest.approx(theirs_m.gain_margin, rel=1e-9)
    assert ours_m.phase_margin_deg == pytest.approx(theirs_m.phase_margin_deg, abs=1e-9)


def test_the_controller_reads_the_filtered_body_rates(tmp_path):
    """In flight, the rates the controller used are those of the gyro filter's state: g[0] the initial body
    rates, g[k] = b g[k-1] + (1 - b) omega[k-1], taken to attitude rates with the true attitude."""
    vehicle = _model(tmp_path, 98)
    r = ClosedLoop(vehicle, compile=False).fly(np.radians(TABLE4[2]), 0.2)
    b = math.exp(-2 * math.pi * 98 * r.dt)
    omega = r.states[:, OMEGA_B]
    g = omega[0].copy()
    worst, lag = 0.0, 0.0
    for k in range(r.t.size):
        if k:
            g = b * g + (1 - b) * omega[k - 1]
        quat = ca.DM(r.states[k, QUAT])
        expected = np.asarray(attitude_rates_pry(quat, ca.DM(g)), dtype=float).ravel()
        true = np.asarray(attitude_rates_pry(quat, ca.DM(omega[k])), dtype=float).ravel()
        worst = max(worst, float(np.max(np.abs(r.rates[k] - expected))))
        lag = max(lag, float(np.max(np.abs(r.rates[k] - true))))
    assert worst < 1e-12
    assert lag > 1e-3  # the filter did lag the true rates (rad/s)


def test_a_cutoff_not_positive_is_refused_naming_the_key(tmp_path):
    with pytest.raises(ModelFileError, match=r"sensors\.gyro_lowpass_hz.*must be positive"):
        on_prototype(tmp_path / "bad.toml", "sensors", "gyro_lowpass_hz", 0, "Hz")


def _second_order(folder, hz) -> lavctl.Vehicle:
    return write_on_prototype(folder / f"butter{hz}.toml", {"sensors": {"gyro_lowpass_hz": (hz, "Hz"),
                                                                        "gyro_lowpass_order": (2, "1")}})


def test_the_second_order_butterworth_gives_the_tables_98_hz_row(tmp_path):
    """The digital Butterworth (bilinear, prewarped), read a sample late as the first-order filter is:
    Table 3's roll 0.0224 (the table 0.022), the tuned roll 5.49 dB (5.5 dB)."""
    vehicle = _second_order(tmp_path, 98)
    plant = Designer(vehicle).model.axis_plant("roll")
    t3 = analyze_axis(plant, "roll", vehicle.params.gains.roll).margins
    assert not t3.stable and t3.gain_range.upper_limit(1e-3) == pytest.approx(0.022, rel=0.05)
    tu = analyze_axis(plant, "roll", TUNED_ROLL).margins
    assert tu.stable and tu.gain_margin_db == pytest.approx(5.5, rel=0.05)


def test_the_tables_42_hz_butterworth_row_is_the_filter_read_without_the_samples_delay(tmp_path, vehicle):
    """At 42 Hz the same filter, read a sample late, gives 0.0168 and 0.55 dB, not the table's 0.022 and
    1.7 dB. The reference computation: the same digital Butterworth composed with the paper's plant by
    python-control, read with and without the sample's delay. Without it, the table's 42 Hz row comes back
    (0.0218, 1.73 dB); with it, lavctl's (the 98 Hz row is met with it: the table's two rows disagree on
    the read's timing, and lavctl reads every filter a sample late, as its first-order one)."""
    from scipy import signal

    plant = Designer(_second_order(tmp_path, 42)).model.axis_plant("roll")
    ours = analyze_axis(plant, "roll", TUNED_ROLL).margins.gain_margin_db
    undelayed = Designer(vehicle).model.axis_plant("roll")
    num, den = signal.butter(2, 42, fs=1 / undelayed.dt)
    butter = control.tf(num, den, undelayed.dt)
    one = control.ss([], [], [], 1, undelayed.dt)
    for read, table3, tuned_db in ((butter * control.tf([1], [1, 0], undelayed.dt), 0.0168, ours),
                                   (butter, 0.022, 1.7)):
        theirs = control.append(one, control.ss(read)) * undelayed
        t3 = loop_margins(loop(theirs, vehicle.params.gains.roll), disk=False)
        assert t3.gain_range.upper_limit(1e-3) == pytest.approx(table3, rel=0.05)
        assert loop_margins(loop(theirs, TUNED_ROLL), disk=False).gain_margin_db == pytest.approx(tuned_db, rel=0.05)


def test_the_flight_reads_the_butterworths_output_of_the_sample_before(tmp_path):
    """In flight, the controller's rates are scipy's lfilter of the true body rates (the same filter,
    settled at the initial rates), one sample late: an independent implementation of the difference
    equation."""
    from scipy import signal

    vehicle = _second_order(tmp_path, 98)
    r = ClosedLoop(vehicle, compile=False).fly(np.radians(TABLE4[2]), 0.2)
    num, den = signal.butter(2, 98, fs=1 / r.dt)
    omega = r.states[:, OMEGA_B]
    filtered = np.column_stack([signal.lfilter(num, den, omega[:, k], zi=signal.lfilter_zi(num, den) * omega[0, k])[0]
                                for k in range(3)])
    read = np.vstack([omega[:1], filtered[:-1]])  # the first sample reads the settled filter: the initial rates
    worst = 0.0
    for k in range(r.t.size):
        quat = ca.DM(r.states[k, QUAT])
        expected = np.asarray(attitude_rates_pry(quat, ca.DM(read[k])), dtype=float).ravel()
        worst = max(worst, float(np.max(np.abs(r.rates[k] - expected))))
    assert worst < 1e-9


def test_a_low_pass_order_other_than_one_or_two_is_refused(tmp_path):
    with pytest.raises(ModelFileError, match=r"sensors\.gyro_lowpass_order"):
        write_on_prototype(tmp_path / "third.toml", {"sensors": {"gyro_lowpass_hz": (98, "Hz"),
                                                                 "gyro_lowpass_order": (3, "1")}})
