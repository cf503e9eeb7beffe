"""The sweep's HTML page: what it shows, what it refuses to show, and how it is written."""

from __future__ import annotations

import base64
import json
import re
from html.parser import HTMLParser

import numpy as np
import pytest

from lavctl.exploration import statistics as st
from lavctl.exploration.cases import FlightSpec
from lavctl.exploration.page import (plot_metric_histogram, plot_parameter_scatter, plot_probabilities,
                                     plot_response_envelope, stepped_axes, write_page)

from .sweep_tables import Requirement, make_table

REQS = [Requirement("pitch.settling_time_s", max=1.5, name="pitch settles in 1.5 s"),
        Requirement("tracking.iae_deg_s", max=2.5)]
PARAMS = ["a", "b", "c", "body.mass"]
PNG = re.compile(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"')


class _Text(HTMLParser):
    def __init__(self):
        super().__init__()
        self.parts = []

    def handle_data(self, data):
        self.parts.append(data)


def page_text(html: str) -> str:
    parser = _Text()
    parser.feed(html)
    return " ".join(" ".join(parser.parts).split())


@pytest.fixture(scope="module")
def rows():
    return make_table(samples=120, flights=("pattern 1", "pattern 3"), gain_sets=("table3", "tuned"), not_flown=3)


@pytest.fixture(scope="module")
def written(rows, tmp_path_factory):
    folder = tmp_path_factory.mktemp("sweep")
    result = write_page(folder, rows, parameters=PARAMS, requirements=REQS, title="synthetic",
                        spec_text='[sweep]\nsamples = 120\nnote = "<script>alert(1)</script>"\n',
                        summary={"sampler": "sobol, seed 1"})
    return folder, result, (folder / "index.html").read_text(encoding="utf-8")


def test_page_shows_the_probabilities_with_their_intervals(rows, written):
    _, result, html = written
    text = page_text(html)
    for gain_set in ("table3", "tuned"):
        for flight in ("pattern 1", "pattern 3", None):
            p = st.requirement_probability(rows, REQS[0], gain_set=gain_set, flight=flight)
            # The page's rounding of the same k/n and interval, computed here independently of the page.
            assert f"{p.estimate:.3f} [{p.low:.3f}, {p.high:.3f}]" in text
    k = int(np.sum((rows["a"] <= 0.5) & (rows["status"] == "ok") & (rows["gain_set"] == "tuned")
                   & (rows["flight"] == "pattern 1")))
    assert f"{k}/120 cases (3 not flown)" in text
    assert "all requirements" in text and "all flights (per sample)" in text
    # Per gain set: two flights and all flights, each with two requirements and all of them.
    assert len(result.probabilities) == 2 * 3 * 3


def test_page_figures_and_rankings(written):
    folder, result, html = written
    images = PNG.findall(html)
    # The probability figure, the response envelopes, and a histogram and a scatter for each metric that
    # varies (pitch.settling_time_s, tracking.iae_deg_s, saturated); servo.voltage_limit_fraction is constant.
    assert len(images) == 2 + 3 * 2
    assert all(base64.b64decode(d)[:8] == b"\x89PNG\r\n\x1a\n" for d in images)
    text = page_text(html)
    assert "servo.voltage_limit_fraction is 0.02 in every one of the" in text
    assert "does not vary over the 117 usable cases" in text
    assert "Undefined in every case (no finite value), so not shown: pitch.rise_time_s" in text
    iae = [s for s in result.sensitivities if s.metric == "tracking.iae_deg_s"]
    assert len(iae) == 4 and all(s.effects[0].parameter == "a" for s in iae)
    stats = json.loads((folder / "statistics.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    assert stats["status_counts"] == {"diverged": 12, "ok": 468}


def test_the_worst_cases_table_shows_each_cases_values(written, rows):
    # Jinja's w.values was the dict's method: the page showed "<built-in method values ...>" in the column.
    from lavctl.exploration.page import worst_cases

    _, _, html = written
    text = page_text(html)
    worst = worst_cases(rows, REQS, PARAMS)
    assert worst and "built-in method" not in text
    assert all(w["values"] in text and w["values"].startswith("a = ") for w in worst)


def test_page_says_why_cases_did_not_fly_and_escapes_the_spec(written):
    _, _, html = written
    text = page_text(html)
    assert "attitude beyond 90 deg at t = 1.2 s 12" in text
    assert "<script>alert(1)</script>" not in html and "&lt;script&gt;" in html


def test_no_statistic_without_its_premise(tmp_path):
    rows = make_table(samples=10)
    rows["status"][:] = "error"
    rows["message"][:] = "compile failed"
    for m in ("tracking.iae_deg_s", "pitch.settling_time_s", "saturated", "servo.voltage_limit_fraction"):
        rows[m][:] = np.nan
    write_page(tmp_path, rows, parameters=PARAMS, requirements=REQS, title="nothing flew")
    text = page_text((tmp_path / "index.html").read_text())
    assert "10 case(s) did not fly" in text
    assert "0/10 cases (10 not flown)" in text
    assert "0.000 [0.000, 0.308]" in text  # 0 of 10: the exact upper bound 1 - 0.025^(1/10) = 0.3085
    assert "ρ" not in text.split("Undefined in every case")[-1]  # no ranking of anything

    empty = {k: v[:0] for k, v in rows.items()}
    write_page(tmp_path / "empty", empty, parameters=PARAMS, requirements=REQS, title="empty")
    html = (tmp_path / "empty" / "index.html").read_text()
    assert "The results table holds no case." in page_text(html)
    section = page_text(html).split("1. Probability of meeting the requirements")[1].split("2. Cases that")[0]
    assert "pitch settles in 1.5 s" in section and "[" not in section  # the requirements, and no interval
    assert not PNG.findall(html)


def test_bad_table_leaves_the_old_page(tmp_path, rows):
    (tmp_path / "index.html").write_text("old page")
    with pytest.raises(ValueError, match="no column 'wingspan'"):
        write_page(tmp_path, rows, parameters=["wingspan"], requirements=REQS, title="x")
    assert (tmp_path / "index.html").read_text() == "old page"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["index.html"]  # no temporary left behind


def test_plots_draw_on_a_given_axes(rows, capsys):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3)
    assert plot_metric_histogram(rows, "tracking.iae_deg_s", flight="pattern 1", ax=axes[0]) is fig
    assert plot_parameter_scatter(rows, "a", "tracking.iae_deg_s", ax=axes[1]) is fig
    probs = st.probability_table(rows, REQS)
    assert plot_probabilities(probs, ax=axes[2]) is fig
    # Two gain sets: one histogram outline each, one scatter series each.
    assert len(axes[0].patches) == 2 and len(axes[1].lines) == 2
    plt.close(fig)
    assert capsys.readouterr() == ("", "")


def test_a_flight_or_gain_set_named_with_dollars_is_drawn_as_written():
    import matplotlib.pyplot as plt

    # "$...$" is matplotlib's math text: "cost $x^$" failed to draw and took the page with it.
    rows = make_table(samples=12, flights=("cost $x^$",), gain_sets=("$tuned",), not_flown=0)
    for fig in (plot_metric_histogram(rows, "tracking.iae_deg_s", flight="cost $x^$"),
                plot_parameter_scatter(rows, "a", "tracking.iae_deg_s", flight="cost $x^$")):
        fig.canvas.draw()  # raises on a math-text parse error
        assert fig.axes[0].get_title() == r"cost \$x^\$"  # shown as written: the dollars escaped
        plt.close(fig)


def test_the_scatter_shows_a_parameter_in_the_units_the_spec_wrote():
    import matplotlib.pyplot as plt

    from lavctl.exploration.page import display_units, plot_parameter_scatter

    spec = ('[parameters."leg.link_b.mass"]\nrange = [40, 50]\nunit = "g"\n'
            '[parameters."body.cog_offset_x"]\ndistribution = "normal"\nmean = 0\nsd = 0.3\nunit = "mm"\n'
            '[parameters."body.mass"]\nrelative = 0.1\n')
    units = display_units(spec)
    assert units == {"leg.link_b.mass": ("g", pytest.approx(1e-3)), "body.cog_offset_x": ("mm", pytest.approx(1e-3))}
    assert display_units("not = [toml") == {}  # unreadable: SI
    rows = {"status": np.array(["ok"] * 3), "flight": np.array(["f"] * 3), "gain_set": np.array(["g"] * 3),
            "leg.link_b.mass": np.array([0.040, 0.045, 0.050]), "m": np.array([1.0, 2.0, 3.0])}
    fig = plot_parameter_scatter(rows, "leg.link_b.mass", "m", unit=units["leg.link_b.mass"])
    ax = fig.axes[0]
    assert ax.get_xlabel() == "leg.link_b.mass [g]"
    assert np.allclose(ax.get_lines()[0].get_xdata(), [40.0, 45.0, 50.0])
    plt.close(fig)


def test_the_worst_cases_are_those_failing_most_requirements_with_a_command_that_re_flies_each():
    from lavctl.exploration.page import worst_cases
    from lavctl.exploration.spec import Requirement

    reqs = [Requirement("step.max_tail_error_deg", None, 0.5, "tail"), Requirement("saturated", None, 0.0, "sat")]
    rows = {"key": np.array(["a" * 16, "b" * 16, "c" * 16, "d" * 16]), "flight": np.array(["f"] * 4),
            "gain_set": np.array(["g"] * 4), "status": np.array(["ok", "ok", "ok", "diverged"]),
            "body.mass": np.array([0.5, 0.6, 0.7, 0.8]),
            "step.max_tail_error_deg": np.array([0.1, 0.9, 2.0, np.nan]),
            "saturated": np.array([0.0, 1.0, 0.0, np.nan])}
    worst = worst_cases(rows, reqs, ["body.mass"], {"body.mass": ("g", 1e-3)}, "spec.toml")
    # d (not flown: both fail, metric undefined), b (both fail), c (the tail only, 1.5 past its bound); a passes.
    assert [w["key"][0] for w in worst] == ["d", "b", "c"]
    assert [w["failed"] for w in worst] == [2, 2, 1]
    assert worst[1]["values"] == "body.mass = 600 g" and worst[0]["status"] == "diverged"
    assert worst[2]["command"] == f"lavctl simulate --case {'c' * 16} --spec spec.toml"


def test_the_response_envelope_is_the_cases_median_and_band_against_the_reference(rows):
    import math

    # make_table's pitch: 5 (1 - exp(-t / (0.2 + a))) deg over 10 s, falling in a at every instant, so the
    # median over the 117 flown cases (odd) is that curve at the median of their a.
    spec = FlightSpec("pattern 1", (math.radians(5.0), 0.0, 0.0), 10.0)
    assert stepped_axes(spec) == ["pitch"] and stepped_axes(FlightSpec("hover", (0.0,) * 3, 5.0)) == ["pitch", "roll",
                                                                                                       "yaw"]
    fig = plot_response_envelope(rows, "pattern 1", "pitch", flight_spec=spec)
    ax = fig.axes[0]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    median = lines["table3: median of 117"]
    t = median.get_xdata()
    assert (t[0], t[-1], len(t)) == (0.0, 10.0, 201)
    a = np.median(rows["a"][3:])
    assert median.get_ydata() == pytest.approx(5.0 * (1.0 - np.exp(-t / (0.2 + a))), rel=1e-6, abs=1e-6)
    assert lines["reference 5 deg"].get_ydata()[0] == pytest.approx(5.0)
    # The band (5-95 %) lies between the extremes and holds the median; the fastest case is the upper extreme.
    band = next(c for c in ax.collections if c.get_label() == "table3: 5-95 %")
    lo, hi = band.get_paths()[0].vertices[:, 1].min(), band.get_paths()[0].vertices[:, 1].max()
    assert lines["table3: extremes"].get_ydata()[-1] >= hi - 1e-9 and lo >= -1e-9
    fastest = 5.0 * (1.0 - np.exp(-t / (0.2 + rows["a"][3:].min())))
    assert lines["table3: extremes"].get_ydata() == pytest.approx(fastest, rel=1e-6, abs=1e-6)
    # Without the flight: time as the share of it, no reference.
    bare = plot_response_envelope(rows, "pattern 1", "pitch").axes[0]
    assert bare.get_lines()[0].get_xdata()[-1] == 1.0 and not any("reference" in ln.get_label()
                                                                  for ln in bare.get_lines())
    with pytest.raises(ValueError, match="axis must be one of pitch, roll, yaw"):
        plot_response_envelope(rows, "pattern 1", "heave")
