"""lavctl.plotting: figures whose layout is a claim (what a map shows and what it counts beyond its view)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from lavctl.linear.poles_zeros import Pole, PoleSummary  # noqa: E402
from lavctl.plotting import plot_pole_zero, pole_zero_view  # noqa: E402


def _summary(*poles):
    return PoleSummary(dt=0.0, poles=tuple(Pole(complex(s), None, complex(s).imag != 0) for s in poles),
                       unstable=(), hidden_integrators=0, hidden_other=0, hidden_unstable=())


def test_a_pole_zero_map_fits_its_cluster_and_counts_what_lies_beyond():
    # The roll loop's case: zeros at +-4.6j near the axis, poles within 2 rad/s, two beyond 60 rad/s. A fixed
    # 60 rad/s view put them all in one corner; the fitted view spans the cluster with 15 % to spare.
    zeros = [0.05 + 4.6j, 0.05 - 4.6j, -900.0]
    fig = plot_pole_zero(zeros, {"Table 3": _summary(-1.5, -0.3 + 4.0j, -200.0 + 300.0j)}, radius_rad_s=60.0)
    ax = fig.axes[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    span = 4.6  # the largest |Im| and more than the real spread (1.55)
    assert (x0, x1) == pytest.approx((-1.5 - 0.15 * span, 0.05 + 0.15 * span))
    assert (y0, y1) == pytest.approx((-(4.6 + 0.15 * span), 4.6 + 0.15 * span))
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["plant zeros (torque to angle); 1 beyond 60 rad/s",
                      "closed-loop poles, Table 3; 2 beyond 60 rad/s"]  # the pair counts twice
    matplotlib.pyplot.close(fig)


def test_the_view_keeps_the_origin_and_room_right_of_the_axis():
    x0, x1, y = pole_zero_view(np.array([-3.0, -2.0, 0.0]))
    assert x0 == pytest.approx(-3.45) and x1 == pytest.approx(0.45) and y == pytest.approx(1.5 + 0.45)
    assert pole_zero_view(np.zeros(1, complex)) == pytest.approx((-0.075, 0.075, 0.325))  # nothing: 0.5 rad/s


def test_thinning_a_time_series_keeps_its_envelope_and_leaves_the_rest_alone():
    import matplotlib.pyplot as plt

    from lavctl.plotting import thin_lines

    t = np.arange(30_000) * 1e-3  # a 30 s flight at 1 kHz
    y = np.sin(2 * np.pi * 1.0 * t) + 0.3 * np.sign(np.sin(2 * np.pi * 120.0 * t))  # a cycle with chatter
    fig, ax = plt.subplots()
    long_line, = ax.plot(t, y)
    marked, = ax.plot(t, y, ".")  # markers: each point is drawn, so none may go
    short, = ax.plot(t[:500], y[:500])
    assert thin_lines(fig, buckets=2000) == 1
    x2, y2 = long_line.get_xdata(), long_line.get_ydata()
    assert len(x2) <= 4002 and x2[0] == t[0] and x2[-1] == t[-1] and np.all(np.diff(x2) > 0)
    # Every 15-sample run's extremes are kept, so the envelope over any whole number of runs is exact.
    for a, b in ((0, 15), (1200, 4500), (29_985, 30_000)):
        inside = (x2 >= t[a]) & (x2 <= t[b - 1])
        assert y2[inside].max() == y[a:b].max() and y2[inside].min() == y[a:b].min()
    assert len(marked.get_xdata()) == 30_000 and len(short.get_xdata()) == 500
    plt.close(fig)
