"""lavctl.linear.loops: an axis's loop as python-control systems, and the drop-in margin functions.

The drop-ins are checked against the reference values of python-control's own margin tests
(``control/tests/margin_test.py``, four significant figures there) wherever the reference loop's
closed loop is stable, and against MATLAB's figures for python-control's issues 465 and 947; the axis
loop against lavctl's own analysis (the root scan) and the identities that define T and S.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

import lavctl
from lavctl.linear.loops import axis_loop, margin, stability_margins

s = control.tf("s")
inf, nan = math.inf, math.nan

#: (loop, python-control's stability_margins reference, returnall reference), from its margin tests.
REFERENCE = {
    "no crossing (1st order)": (control.tf([1, 2], [1, 2, 3]), (inf, inf, inf, nan, nan, nan)),
    "one phase crossing": (control.tf([1], [1, 2, 3, 4]), (2.0, inf, 0.4170, 1.7321, nan, 1.6620)),
    "three crossovers": ((8.75 * (4 * s**2 + 0.4 * s + 1)) / ((100 * s + 1) * (s**2 + 0.22 * s + 1))
                         / (s**2 / 10.0**2 + 2 * 0.04 * s / 10.0 + 1),
                         (2.2716, 97.5941, 0.5591, 10.0053, 0.0850, 9.9918)),
    "1/(1+s)": (1 / (1 + s), (inf, inf, inf, nan, nan, nan)),
    "lead, no crossing": (3 * (10 + s) / (2 + s), (inf, inf, inf, nan, nan, nan)),
    "non-minimum phase": (0.01 * (10 - s) / (2 + s) / (1 + s), (300.0, inf, 0.9917, 5.6569, nan, 2.3171)),
}


def _close(ours, ref):
    """Four significant figures, as python-control's references (its atol 1.5e-3 on margin())."""
    for a, b in zip(ours, ref):
        if math.isnan(b):
            assert math.isnan(a)
        elif math.isinf(b):
            assert a == b
        else:
            assert a == pytest.approx(b, rel=2e-4, abs=1.5e-3)


@pytest.mark.parametrize("name", list(REFERENCE))
def test_the_drop_ins_give_python_controls_reference_values(name):
    L, ref = REFERENCE[name]
    _close(stability_margins(L), ref)
    _close(margin(L), [ref[i] for i in (0, 1, 3, 4)])


def test_every_crossing_of_the_three_crossover_loop_is_listed():
    # python-control's returnall reference: PMs [97.5941, -157.7844, 134.7359] at [0.0850, 0.9373, 1.0919]
    # rad/s, GM [2.2716] at [10.0053], local minima of |1 + L| [1.0381, 0.5591] at [0.4064, 9.9918].
    gm, pm, sm, wpc, wgc, wms = stability_margins(REFERENCE["three crossovers"][0], returnall=True)
    _close(gm + wpc, [2.2716, 10.0053])
    _close(pm + wgc, [97.5941, -157.7844, 134.7359, 0.0850, 0.9373, 1.0919])
    _close(sm + wms, [1.0381, 0.5591, 0.4064, 9.9918])


def test_an_unstable_closed_loop_gets_no_margins():
    # python-control's margin test quotes PM 147.07 deg at 2.548 rad/s for this loop; its closed loop
    # A - B C = [[0, 4], [7, 2]] has a pole at 1 + sqrt(29) > 0, so there is no margin to quote.
    L = control.ss([[1.0, 4.0], [3.0, 2.0]], [[1.0], [-4.0]], [[1.0, 0.0]], [[0.0]])
    gm, pm, sm, wpc, wgc, wms = stability_margins(L)
    assert math.isnan(gm) and math.isnan(pm) and math.isnan(wpc) and math.isnan(wgc)
    assert stability_margins(L, returnall=True)[4] == [pytest.approx(2.5483, rel=2e-4)]


def test_matlabs_margin_of_python_controls_issue_465():
    # MATLAB: c2d(2 / (s (s + 1) (s + 2)), 0.05, 'zoh'): GM 2.79 at 1.36 rad/s, PM 31.5 deg at 0.749 rad/s.
    L = control.c2d(control.ss(control.tf([2], [1, 3, 2, 0])), 0.05, "zoh")
    gm, pm, wcg, wcp = margin(L)
    assert (gm, pm, wcg, wcp) == pytest.approx((2.79, 31.5, 1.36, 0.749), rel=0.01)


def test_the_gain_reduction_margin_of_python_controls_issue_947():
    # (s^2 + 0.5 s + 0.05) / s^3, a conditionally stable loop (closed-loop poles -0.129, -0.436 +- 0.445j):
    # its phase crosses -180 deg where w^2 = 0.05 and L = -0.5 / w^2 = -10, so the gain may fall to 0.1
    # (-20 dB, the figure python-control and MATLAB give) before the loop goes unstable; PM 63.84 deg
    # at 1.065 rad/s, where |L| = 1: (0.05 - w^2)^2 + 0.25 w^2 = w^6.
    L = control.tf([1, 0.5, 0.05], [1, 0, 0, 0])
    x = np.roots([1, -1, -0.15, -0.0025])  # w^2: x^3 - (0.05 - x)^2 - 0.25 x = 0
    w_gc = math.sqrt(max(r.real for r in x if abs(r.imag) < 1e-12 and r.real > 0))
    L_gc = complex(L(1j * w_gc))
    gm, pm, wcg, wcp = margin(L)
    assert (gm, wcg) == pytest.approx((0.1, math.sqrt(0.05)), rel=1e-9)
    assert (pm, wcp) == pytest.approx((180 + math.degrees(np.angle(L_gc)), w_gc), rel=1e-9)
    assert (pm, wcp) == pytest.approx((63.84, 1.065), rel=2e-4)
    gms, _, _, wpcs, _, _ = stability_margins(L, returnall=True)
    assert gms == [pytest.approx(0.1, rel=1e-9)] and wpcs == [pytest.approx(math.sqrt(0.05), rel=1e-9)]


@pytest.fixture(scope="module")
def pitch(point):
    return axis_loop(point, "pitch")


def test_the_axis_loop_is_python_control_systems_sampled_at_the_control_period(pitch, point, params):
    assert pitch.gains == params.gains.pitch and pitch.dt == 1e-3
    for sys in (pitch.L, pitch.T, pitch.S, pitch.C):
        assert isinstance(sys, control.StateSpace) and sys.dt == 1e-3
    assert (pitch.C.ninputs, pitch.C.noutputs, pitch.plant.noutputs) == (2, 1, 2)
    # S = 1/(1 + L) and L = C P at any point of the unit circle; T tracks a constant reference (type 1).
    for w in (0.3, 7.0, 300.0):
        z = np.exp(1j * w * 1e-3)
        L = complex(np.ravel(pitch.L(z))[0])
        assert complex(np.ravel(pitch.S(z))[0]) == pytest.approx(1 / (1 + L), rel=1e-9)
        cp = np.ravel(pitch.C(z)) @ np.ravel(pitch.plant(z))
        assert complex(cp) == pytest.approx(L, rel=1e-9)
    near_dc = np.exp(1j * 1e-4 * 1e-3)  # z = 1 itself is a pole of the other axes' hidden integrators
    # |T| = 1 at DC; the phase lag there is w times the loop's time constant (~0.5 s): 5e-5 rad.
    assert complex(np.ravel(pitch.T(near_dc))[0]) == pytest.approx(1.0, abs=1e-4)
    # python-control's own tools run on them: the closed loop's step settles at the reference.
    out = control.step_response(pitch.T, np.arange(0, 10.0, 1e-3))
    assert np.ravel(out.outputs)[-1] == pytest.approx(1.0, abs=1e-3)


def test_the_axis_loop_margins_are_analyzes_and_the_drop_in_gives_them(pitch, point, params):
    from lavctl.linear import analyze_axis

    a = analyze_axis(point.model.axis_plant("pitch"), "pitch", params.gains.pitch, step_time_s=2.0, stride=10)
    m = pitch.margins
    assert m.gain_margin_db == pytest.approx(a.gain_margin_db, abs=1e-9)
    assert m.phase_margin_deg == pytest.approx(a.phase_margin_deg, abs=1e-9)
    gm, pm, wcg, wcp = margin(pitch.L)
    assert gm == pytest.approx(m.gain_margin, rel=1e-9) and pm == pytest.approx(m.phase_margin_deg, abs=1e-9)
    assert wcg == pytest.approx(math.pi / 1e-3, rel=1e-12) and wcp == pytest.approx(m.crossover_rad_s, rel=1e-9)
    # The root scan's first destabilising gain is the gain margin (bisected to 1e-7).
    assert gm == pytest.approx(m.gain_range.upper_limit(1.0), rel=1e-5)


def test_axis_loop_takes_a_vehicle_a_point_or_a_model_and_refuses_the_rest(vehicle, point, params, pitch):
    g = params.gains.pitch
    via_model = axis_loop(point.model, "pitch", g)
    assert via_model.gains == pitch.gains and np.allclose(via_model.L.A, pitch.L.A)
    with pytest.raises(ValueError, match="carries no model file's gains"):
        axis_loop(point.model, "pitch")
    with pytest.raises(ValueError, match="axis must be one of"):
        axis_loop(point, "heave")
    with pytest.raises(ValueError, match="source must be a Vehicle"):
        axis_loop("models/prototype.toml", "pitch")


def test_the_plots_take_the_loop_and_return_their_figures(pitch):
    import matplotlib.pyplot as plt

    fig = lavctl.bode_plot(pitch)
    labels = [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]
    assert f"GM {pitch.margins.gain_margin_db:.1f} dB at 3142 rad/s (Nyquist)" in labels
    assert f"PM {pitch.margins.phase_margin_deg:.1f} deg at {pitch.margins.crossover_rad_s:.4g} rad/s" in labels
    assert max(line.get_xdata()[-1] for line in fig.axes[0].get_lines()) == pytest.approx(math.pi / 1e-3)
    fig2 = lavctl.nyquist_plot(pitch)
    fig3 = lavctl.step_plot(pitch, 2.0)
    y = fig3.axes[0].get_lines()[0].get_ydata()
    assert y[0] == 0.0 and y[-1] == pytest.approx(1.0, abs=0.02)  # 1 deg step, settled by 2 s
    with pytest.raises(ValueError, match="duration_s"):
        lavctl.step_plot(pitch, 0.0)
    for f in (fig, fig2, fig3):
        plt.close(f)


def test_a_crossover_past_minus_180_reads_as_a_distance_not_a_negative_margin():
    # The three-crossover loop's middle crossover has the signed margin -157.78 deg (python-control's
    # reference): a stable loop, so the text gives the distance from -180 deg and which side it is on.
    from lavctl.linear.margins import loop_margins

    m = loop_margins(REFERENCE["three crossovers"][0])
    texts = [c.margin_text() for c in m.gain_crossovers]
    assert texts[0] == "PM 97.6 deg" and texts[2] == "PM 134.7 deg"
    assert texts[1] == ("PM 157.8 deg, on the far side of -180 deg (-1 a lead of 157.8 deg or a lag of 202.2 deg "
                        "away)")
