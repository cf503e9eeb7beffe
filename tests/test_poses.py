"""Reaction zeros against their analytic value, and the pose sweep against one-point analysis."""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest

from lavctl import analyze_axis, linearize
from lavctl.controllers.allocation import cog_of
from lavctl.linear import analysis_allocation, hover_operating_point, linear_plant, linear_pose
from lavctl.linear.poses import plot_pose_sweep, reaction_terms, reaction_zero, sweep_poses


@pytest.fixture(scope="module")
def plant(params):
    return linear_plant(params)


@pytest.fixture(scope="module")
def allocation(params):
    return analysis_allocation(params)


def _numeric_pair(model, axis):
    """The imaginary-axis zero pair of the continuous angle plant, straight from python-control."""
    reduced = control.minreal(model.axis_plant(axis, dt=0)[0, 0], tol=1e-7, verbose=False)
    zeros = reduced.zeros()
    on_axis = zeros[(np.abs(zeros.real) < 1e-6 * np.abs(zeros)) & (zeros.imag > 0)]
    assert on_axis.size == 1, f"{axis}: expected one imaginary-axis pair, got {zeros}"
    return float(on_axis[0].imag)


@pytest.mark.parametrize("roll_deg", [5.0, 30.0, 60.0])
def test_pitch_and_roll_zeros_equal_sqrt_of_thrust_times_cog_shift_over_reaction(vehicle, plant, allocation,
                                                                                 roll_deg):
    pose = linear_pose(roll_deg)
    model = linearize(vehicle, hover_operating_point(vehicle, pose, plant=plant), allocation=allocation, plant=plant)
    for axis in ("roll", "pitch"):
        terms = reaction_terms(vehicle, pose, axis, plant=plant, allocation=allocation)
        assert terms.imaginary
        # The issue asks for 1 %; at a symmetric pose the derivation makes no
        # approximation (the servos on the allocation's direction are mirror
        # images, the other axes stay still), so the two agree to the rounding
        # of the zero computation. 1e-6 still catches the coupling taken with
        # the base held in translation (roll 1.5 % off, pitch 16 %).
        assert _numeric_pair(model, axis) == pytest.approx(terms.frequency_rad_s, rel=1e-6)


def test_the_reaction_terms_are_the_physical_ones(vehicle, plant, allocation, params):
    terms = reaction_terms(vehicle, linear_pose(30.0), "roll", plant=plant, allocation=allocation)
    weight = params.total_mass * params.environment.gravity
    # The trim's rotors carry the weight (their speed loops hold the trimmed speed).
    assert terms.thrust_N == pytest.approx(weight, rel=1e-9)
    # c against Eq. 14 by hand: lowering a roll joint by dq moves that leg's CoG
    # radially by -(m_u L_ur + m_l L_lr + m_f L_fr) sin(theta_r) dq / m_leg; the
    # roll direction lowers the left legs and lifts the right (all by 1 rad).
    leg = params.leg
    moment = sum(link.mass * link.cog_distance for link in leg.distal_links)
    d = terms.direction
    assert np.allclose(np.abs(d[4:]), 1.0) and np.allclose(d[:4], 0.0)
    # Sum over legs of sy * d(cos theta_r) * moment, Eq. 13's mass ratio cancels m_leg.
    op = hover_operating_point(vehicle, linear_pose(30.0), plant=plant)
    roll = op.x[11:15]
    sy = np.array([1, -1, 1, -1])
    dgy = np.sum(sy * -np.sin(roll) * d[4:] * moment) / params.total_mass
    assert terms.cog_shift_m_per_rad == pytest.approx(-dgy, rel=1e-9)  # roll's torque sign: -T dG_y
    assert terms.cog_shift_m_per_rad == pytest.approx(
        -float((np.asarray(_cog_jacobian_numeric(params, op.x[7:15])) @ d)[1]), rel=1e-6)
    # k against the multibody model's momentum Function (built from the body
    # velocities, not from the mass matrix): with the base at rest and the legs
    # moving along d, the angular momentum about the vehicle's CoG is the
    # coupling with the translations eliminated, and the body takes its negative.
    nu = np.zeros(16)
    nu[6:14] = d
    _, h_ang = plant.multibody.momentum(op.x[3:7], op.x[7:15], nu)
    assert terms.reaction_N_m_s2 == pytest.approx(-float(h_ang[0]), rel=1e-9)
    assert terms.cog_shift_m_per_rad > 0 and terms.reaction_N_m_s2 > 0  # same signs: the pair is imaginary
    assert terms.frequency_rad_s == pytest.approx(math.sqrt(terms.thrust_N * terms.cog_shift_m_per_rad
                                                            / terms.reaction_N_m_s2), rel=1e-12)


def _cog_jacobian_numeric(params, theta, h=1e-6):
    """Central differences of Eqs. 13-14 (truncation O(h^2), far below the tolerance)."""
    cols = []
    for k in range(8):
        dt = np.zeros(8)
        dt[k] = h
        cols.append((np.asarray(cog_of(params, theta + dt)) - np.asarray(cog_of(params, theta - dt))).ravel() / (2 * h))
    return np.column_stack(cols)


@pytest.fixture(scope="module")
def sweep(vehicle):
    # The analysis pose, the same pose holding the CoG 2 mm left, and 20 mm forward (out of reach).
    return sweep_poses(vehicle, roll_deg=(30.0,), cog_offset_mm=((0.0, 0.0), (0.0, 2.0), (20.0, 0.0)))


def test_the_sweep_at_the_analysis_pose_is_the_one_point_analysis(vehicle, sweep, params):
    model = linearize(vehicle)
    point = sweep.point(30.0)
    for axis in ("pitch", "roll", "yaw"):
        g = getattr(params.gains, axis)
        ref = analyze_axis(model.axis_plant(axis), axis, g, step_time_s=1.0)  # margins need no long step
        got = point.axes[axis]
        assert got.stable == ref.stable
        # Same plant, same frequency grid, same routine: equal to rounding.
        if ref.stable:
            assert got.crossover_rad_s == pytest.approx(ref.crossover_rad_s, rel=1e-9)
            assert got.phase_margin_deg == pytest.approx(ref.phase_margin_deg, rel=1e-9)
        else:  # an unstable loop has no margins to report; its lowest |L| = 1 crossing is still drawn
            assert got.phase_margin_deg is None and got.gain_margin_db is None
            assert got.crossover_rad_s == pytest.approx(ref.margins.gain_crossovers[0].frequency_rad_s, rel=1e-9)
    # Table 3's roll loop is unstable here, and its crossover sits just below the zero pair.
    roll = point.axes["roll"]
    assert not roll.stable
    assert roll.crossover_rad_s < roll.zero_rad_s == pytest.approx(roll.analytic_zero_rad_s, rel=1e-6)
    assert point.axes["yaw"].analytic_zero_rad_s is None


def test_an_offset_is_held_by_the_pose_and_balanced_by_a_moment(vehicle, sweep, params):
    point = sweep.point(30.0, (0.0, 2.0))
    assert point.status == "ok"
    assert np.asarray(cog_of(params, point.pose)).ravel() == pytest.approx([0.0, 2e-3], abs=1e-9)
    assert point.imbalance_rad_s2 < 1e-9
    # The moment that holds the CoG 2 mm left of the centre of thrust: W * 2 mm about x.
    # 1 %: the servos' sag moves the real CoG from the reference pose's by a fraction of that.
    weight = params.total_mass * params.environment.gravity
    assert point.moment_N_m[0] == pytest.approx(weight * 2e-3, rel=1e-2)
    assert np.abs(point.moment_N_m[1:]) == pytest.approx([0.0, 0.0], abs=1e-9)
    # Off the symmetric pose the analytic value is an estimate; it stays within 0.1 %.
    roll = point.axes["roll"]
    assert roll.zero_rad_s == pytest.approx(roll.analytic_zero_rad_s, rel=1e-3)
    # The offset pose lowers one side further, so the roll pair moves up.
    assert roll.zero_rad_s > sweep.point(30.0).axes["roll"].zero_rad_s * 1.2


def test_an_offset_out_of_reach_is_reported_not_linearized(sweep, allocation):
    point = sweep.point(30.0, (20.0, 0.0))
    # The allocation's own fore-aft reach, independently of the sweep.
    reach_mm = 1e3 * max(abs(v) for v in allocation.fore_aft_range())
    assert reach_mm < 20.0
    assert point.status.startswith("unreachable") and point.axes == {}


def test_the_sweep_is_json_ready_and_plots(sweep):
    text = json.dumps(sweep.to_dict(), allow_nan=False)
    assert "Infinity" not in text and "NaN" not in text
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plot_pose_sweep(sweep)
    try:
        assert len(fig.axes) == 3
        roll = fig.axes[1].get_lines()
        assert any(line.get_label() == "unstable loop" for line in roll)  # Table 3's roll
        assert not any(line.get_linestyle() == "--" for line in roll)  # crossovers drawn for stable loops only
        legend = [t.get_text() for t in fig.legends[0].get_texts()]
        assert "CoG offset (0, 2) mm" in legend and "sqrt(T c / k)" in legend
    finally:
        plt.close(fig)


def test_bad_input_is_refused(vehicle):
    with pytest.raises(ValueError, match="axis must be one of pitch, roll"):
        reaction_zero(vehicle, linear_pose(30.0), "yaw")
    with pytest.raises(ValueError, match="pose must be 8 finite angles"):
        reaction_zero(vehicle, [0.0] * 7, "roll")
    with pytest.raises(ValueError, match=r"roll_deg must be angles in \(0, 90\]"):
        sweep_poses(vehicle, roll_deg=(0.0,))
    with pytest.raises(ValueError, match="cog_offset_mm must be"):
        sweep_poses(vehicle, roll_deg=(30.0,), cog_offset_mm=((1.0, 2.0, 3.0),))
