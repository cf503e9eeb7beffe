"""A sweep's HTML page: what its results table says, in figures and tables, beside the spec that made it.

:func:`write_page` writes ``index.html`` (self-contained: figures embedded as PNG,
as the report embeds them) and ``statistics.json`` (every number on the page) into
the sweep's folder, each atomically. In reading order: the probability of meeting
each requirement and all of them, per gain set and flight, with its exact interval;
the cases that did not fly and why; per metric its distribution per gain set, the
sensitivity ranking of the varied parameters and the scatter of the top-ranked
ones against it; the spec. A statistic whose premise fails is not shown: the page
says why instead (no interval without trials, no correlation for a column that
does not vary).
"""

from __future__ import annotations

import base64
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import fileio
from . import statistics as st
from .cases import AXES, METRICS, RESPONSES

__all__ = ["TOP_PARAMETERS", "MAX_SCATTER_FLIGHTS", "PANELS_PER_ROW", "ENVELOPE_QUANTILES", "PageResult",
    "plot_metric_histogram", "plot_parameter_scatter", "plot_probabilities", "plot_response_envelope",
    "stepped_axes", "write_page"]

#: Parameters drawn against each metric (the top of its ranking).
TOP_PARAMETERS = 3
#: Flights drawn per metric in the scatter figure (the ranking table has them all).
MAX_SCATTER_FLIGHTS = 4
#: Panels per row of a figure.
PANELS_PER_ROW = 4
#: The band of a response envelope: these quantiles of the flown cases at each instant (the extremes drawn
#: beside it); with fewer than :data:`ENVELOPE_MIN_CASES` cases the band is their whole range.
ENVELOPE_QUANTILES = (0.05, 0.95)
ENVELOPE_MIN_CASES = 20


@dataclass(frozen=True)
class PageResult:
    """A written page: its file, and the statistics it shows.

    Attributes
    ----------
    path : pathlib.Path
        ``folder/index.html``.
    probabilities : tuple of lavctl.exploration.statistics.Probability
    sensitivities : tuple of lavctl.exploration.statistics.Sensitivity
        Per metric with any finite value, per flight and gain set where it is defined.
    status_counts : dict
        Status -> number of cases, over the whole table.
    """

    path: Path
    probabilities: tuple
    sensitivities: tuple
    status_counts: dict

    def to_dict(self) -> dict:
        return {"probabilities": [p.to_dict() for p in self.probabilities],
                "sensitivities": [s.to_dict() for s in self.sensitivities], "status_counts": self.status_counts}


# --- figures -------------------------------------------------------------------------------

def _plain(text) -> str:
    """A spec's text (a flight's name, a gain set's label) as matplotlib shows it: ``$`` as itself, not math."""
    return str(text).replace("$", r"\$")


def _colors(gain_sets) -> dict:
    return {g: f"C{i % 10}" for i, g in enumerate(gain_sets)}


def _new_ax(ax, size=(5.0, 3.4)):
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=size, layout="constrained")
    return ax


def _finite_values(rows, metric, mask):
    v = np.asarray(rows[metric], dtype=float)[mask & (np.asarray(rows["status"]) == "ok")]
    return v[np.isfinite(v)]


def plot_metric_histogram(rows, metric: str, *, flight=None, ax=None):
    """Distribution of one metric, one histogram per gain set on shared bins.

    Parameters
    ----------
    rows : dict of str -> numpy.ndarray
        The results table.
    metric : str
        The metric's column (its unit is in its name: ``_s``, ``_pct``, ``_deg``).
    flight : str, optional
        Only this flight's cases (default every one).
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
        Cases that did not fly, and NaN values, are not drawn; the legend counts what is.
    """
    ax = _new_ax(ax)
    gain_sets = st.labels(rows, "gain_set")
    colors = _colors(gain_sets)
    flights = rows["flight"] == flight if flight is not None else np.ones(st.table_size(rows), dtype=bool)
    values = {g: _finite_values(rows, metric, flights & (rows["gain_set"] == g)) for g in gain_sets}
    every = np.concatenate([v for v in values.values()]) if values else np.zeros(0)
    if every.size:
        lo, hi = float(every.min()), float(every.max())
        edges = np.histogram_bin_edges(every, bins=min(40, max(5, int(math.sqrt(every.size)))),
                                       range=(lo, hi) if hi > lo else (lo - _pad(lo), hi + _pad(lo)))
        for g, v in values.items():
            if v.size:
                # Outlines, not filled bars: where the gain sets' distributions coincide both stay visible.
                ax.hist(v, bins=edges, histtype="step", lw=1.6, color=colors[g], label=f"{_plain(g)} (n = {v.size})")
        ax.legend(loc="best", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no finite value", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel(metric)
    ax.set_ylabel("cases")
    ax.set_title(_plain(flight or "every flight"), fontsize=9)
    ax.grid(True, alpha=0.3)
    return ax.figure


def display_units(spec_text: str) -> dict[str, tuple[str, float]]:
    """Each varied parameter's unit as the spec wrote it, and its size in SI: ``{"leg.link_b.mass": ("g", 1e-3)}``.

    Parameters without a ``unit`` (SI, or a relative spread) are left out; so is everything when the
    text does not parse (the page then shows SI).
    """
    import tomllib

    from .. import units
    from .spec import unit_kind

    try:
        table = tomllib.loads(spec_text).get("parameters", {})
    except (tomllib.TOMLDecodeError, AttributeError):
        return {}
    out = {}
    for name, entry in table.items() if isinstance(table, dict) else ():
        unit = entry.get("unit") if isinstance(entry, dict) else None
        if isinstance(unit, str):
            try:
                out[name] = (unit, units.to_si(1.0, unit, unit_kind(name)))
            except (ValueError, KeyError):
                continue
    return out


def plot_parameter_scatter(rows, parameter: str, metric: str, *, flight=None, unit=None, ax=None):
    """One parameter against one metric, a colour per gain set.

    Parameters
    ----------
    rows : dict of str -> numpy.ndarray
    parameter, metric : str
        Columns of ``rows`` (the parameter in SI units).
    flight : str, optional
    unit : (str, float), optional
        The unit to show the parameter in and its size in SI (:func:`display_units`); default SI.
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    ax = _new_ax(ax)
    gain_sets = st.labels(rows, "gain_set")
    colors = _colors(gain_sets)
    ok = np.asarray(rows["status"]) == "ok"
    if flight is not None:
        ok &= rows["flight"] == flight
    unit_name, factor = unit if unit is not None else ("SI", 1.0)
    x_all = np.asarray(rows[parameter], dtype=float) / factor
    y_all = np.asarray(rows[metric], dtype=float)
    for g in gain_sets:
        m = ok & (rows["gain_set"] == g) & np.isfinite(x_all) & np.isfinite(y_all)
        if m.any():
            ax.plot(x_all[m], y_all[m], ".", ms=4, alpha=0.6, color=colors[g], label=_plain(g))
    if len(gain_sets) > 1:
        ax.legend(loc="best", fontsize=8)
    ax.set_xlabel(f"{parameter} [{unit_name}]")
    ax.tick_params(axis="x", labelsize=7)  # long tick labels (0.0405 kg) no longer run into each other
    ax.set_ylabel(metric)
    ax.set_title(_plain(flight or "every flight"), fontsize=9)
    ax.grid(True, alpha=0.3)
    return ax.figure


def stepped_axes(flight_spec) -> list[str]:
    """The axes a flight steps (a nonzero reference), or all three when it steps none (a hover)."""
    stepped = [a for a, r in zip(AXES, flight_spec.reference_rad) if r != 0.0]
    return stepped or list(AXES)


def plot_response_envelope(rows, flight: str, axis: str, *, flight_spec=None, ax=None):
    """One axis's attitude over one flight's cases: per gain set the median and a band, against the reference.

    Parameters
    ----------
    rows : dict of str -> numpy.ndarray
        The results table, with its response columns (:data:`lavctl.exploration.cases.RESPONSES`).
    flight : str
        The flight's name.
    axis : {"pitch", "roll", "yaw"}
    flight_spec : lavctl.exploration.cases.FlightSpec, optional
        The flight: its duration puts time in seconds on the x axis (else the share of the flight) and its
        reference is drawn dashed.
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
        Per gain set: the median over the flown cases, the :data:`ENVELOPE_QUANTILES` band (the whole range
        below :data:`ENVELOPE_MIN_CASES` cases) shaded, and the extremes dotted; the legend counts the cases.
    """
    ax = _new_ax(ax)
    name = f"response.{axis}_deg"
    if axis not in AXES or name not in rows:
        raise ValueError(f"axis must be one of {', '.join(AXES)} with a response column, got {axis!r}")
    gain_sets = st.labels(rows, "gain_set")
    colors = _colors(gain_sets)
    y_all = np.asarray(rows[name], dtype=float)
    chosen = (np.asarray(rows["status"]) == "ok") & (rows["flight"] == flight)
    points = y_all.shape[1]
    if flight_spec is not None:
        x, xlabel = np.linspace(0.0, float(flight_spec.duration_s), points), "time [s]"
    else:
        x, xlabel = np.linspace(0.0, 1.0, points), "share of the flight"
    drawn = False
    for g in gain_sets:
        y = y_all[chosen & (rows["gain_set"] == g)]
        y = y[np.all(np.isfinite(y), axis=1)]
        if not len(y):
            continue
        drawn = True
        c = colors[g]
        if len(y) >= ENVELOPE_MIN_CASES:
            lo, hi = np.quantile(y, ENVELOPE_QUANTILES, axis=0)
            band = f"{100 * ENVELOPE_QUANTILES[0]:g}-{100 * ENVELOPE_QUANTILES[1]:g} %"
        else:
            lo, hi = y.min(axis=0), y.max(axis=0)
            band = "range"
        ax.fill_between(x, lo, hi, color=c, alpha=0.25, lw=0, label=f"{_plain(g)}: {band}")
        ax.plot(x, np.median(y, axis=0), color=c, lw=1.6, label=f"{_plain(g)}: median of {len(y)}")
        if len(y) >= ENVELOPE_MIN_CASES:
            ax.plot(x, y.min(axis=0), ":", color=c, lw=0.8)
            ax.plot(x, y.max(axis=0), ":", color=c, lw=0.8, label=f"{_plain(g)}: extremes")
    if flight_spec is not None:
        ref = math.degrees(flight_spec.reference_rad[AXES.index(axis)])
        ax.axhline(ref, color="k", ls="--", lw=1.0, label=f"reference {ref:g} deg")
    if not drawn:
        ax.text(0.5, 0.5, "no case flew", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"{axis} [deg]")
    ax.set_title(f"{_plain(flight)}: {axis}", fontsize=9)
    ax.legend(loc="best", fontsize=7)
    ax.grid(True, alpha=0.3)
    return ax.figure


def _envelopes(rows, flights, flight_specs) -> dict | None:
    """The envelope figure of every flight's stepped axes, one panel each (None without responses)."""
    if RESPONSES[0] not in rows or not np.any(np.asarray(rows["status"]) == "ok"):
        return None
    specs = flight_specs or {}
    panels = [(f, a) for f in flights for a in (stepped_axes(specs[f]) if f in specs else AXES)]
    fig, axes = _grid(len(panels))
    for (f, a), ax in zip(panels, axes):
        plot_response_envelope(rows, f, a, flight_spec=specs.get(f), ax=ax)
    return _embed(fig, "envelopes")


def plot_probabilities(probabilities, *, ax=None):
    """Probability of meeting each requirement with its interval, a colour per gain set.

    Parameters
    ----------
    probabilities : sequence of lavctl.exploration.statistics.Probability
        Those with no trials are left out (they have no estimate).
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    shown = [p for p in probabilities if p.defined]
    reqs = list(dict.fromkeys(p.requirement for p in shown))
    ax = _new_ax(ax, size=(8.0, 0.5 + 0.45 * max(1, len(reqs)) * max(1, len({p.gain_set for p in shown}))))
    gain_sets = list(dict.fromkeys(p.gain_set for p in shown))
    colors = _colors(gain_sets)
    step = 0.8 / max(1, len(gain_sets))
    for j, g in enumerate(gain_sets):
        ps = {p.requirement: p for p in shown if p.gain_set == g}
        ys = [i + (j - (len(gain_sets) - 1) / 2) * step for i, r in enumerate(reqs) if r in ps]
        est = np.array([ps[r].estimate for r in reqs if r in ps])
        lo = np.array([ps[r].low for r in reqs if r in ps])
        hi = np.array([ps[r].high for r in reqs if r in ps])
        ax.errorbar(est, ys, xerr=[est - lo, hi - est], fmt="o", color=colors[g], capsize=3, label=_plain(g))
    ax.set_yticks(range(len(reqs)), [_plain(r) for r in reqs], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlim(-0.02, 1.02)
    conf = shown[0].confidence if shown else 0.95
    ax.set_xlabel(f"probability of meeting (point: estimate; bar: {100 * conf:g} % Clopper-Pearson interval)")
    ax.grid(True, axis="x", alpha=0.3)
    if gain_sets:
        ax.legend(loc="best", fontsize=8)
    return ax.figure


def _pad(v: float) -> float:
    # Half-width of the axis around a single value: 5 % of it (a bin of width 1 would swamp 0.02).
    return max(0.05 * abs(v), 1e-9)


def _signed(v: float) -> str:
    text = f"{v:+.2f}"
    return "0.00" if text in ("+0.00", "-0.00") else text


def _grid(count: int, width=4.2, height=3.0):
    import matplotlib.pyplot as plt

    cols = min(PANELS_PER_ROW, max(1, count))
    rows = math.ceil(count / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows), layout="constrained", squeeze=False)
    for ax in axes.flat[count:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:count])


def _embed(fig, name: str) -> dict:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return {"name": name, "data": base64.b64encode(buf.getvalue()).decode("ascii")}


# --- tables for the template -----------------------------------------------------------------

def _p_value(p: float) -> str:
    return "p < 1e-6" if p < 1e-6 else f"p = {p:.2g}"


def _probability_cell(p) -> dict:
    if not p.defined:
        return {"text": "no cases", "counts": "", "undefined": True}
    extra = []
    if p.n_not_flown:
        extra.append(f"{p.n_not_flown} not flown")
    if p.n_undefined:
        extra.append(f"{p.n_undefined} metric undefined")
    return {"text": f"{p.estimate:.3f} [{p.low:.3f}, {p.high:.3f}]",
            "counts": f"{p.successes}/{p.trials} {p.unit}s" + (f" ({', '.join(extra)})" if extra else ""),
            "undefined": False}


def _probability_tables(probabilities, gain_sets, flights) -> list[dict]:
    reqs = list(dict.fromkeys(p.requirement for p in probabilities))
    out = []
    for g in gain_sets:
        lines = []
        for f in flights + ([None] if len(flights) > 1 else []):
            cells = {p.requirement: _probability_cell(p) for p in probabilities if p.gain_set == g and p.flight == f}
            lines.append({"flight": f if f is not None else "all flights (per sample)",
                          "cells": [cells[r] for r in reqs]})
        out.append({"gain_set": g, "rows": lines})
    return out


def _metric_section(rows, metric, parameters, gain_sets, flights, shown_units=None):
    """Figures and ranking table of one metric (None if it has no finite value anywhere)."""
    ok = np.asarray(rows["status"]) == "ok"
    y = np.asarray(rows[metric], dtype=float)
    defined_flights = [f for f in flights if np.any(ok & (rows["flight"] == f) & np.isfinite(y))]
    if not defined_flights:
        return None, []
    flown = y[ok & np.isfinite(y)]
    if np.ptp(flown) == 0.0:
        # One value throughout: no distribution to draw and nothing for a parameter to explain.
        sens = [st.sensitivity(rows, parameters, metric, gain_set=g, flight=f)
                for f in defined_flights for g in gain_sets]
        return {"metric": metric, "constant": f"{flown[0]:.6g}", "n": int(flown.size),
                "undefined_flights": [f for f in flights if f not in defined_flights]}, sens
    sens = [st.sensitivity(rows, parameters, metric, gain_set=g, flight=f) for f in defined_flights for g in gain_sets]
    fig, axes = _grid(len(defined_flights))
    for f, ax in zip(defined_flights, axes):
        plot_metric_histogram(rows, metric, flight=f, ax=ax)
    hist = _embed(fig, f"hist_{metric}")

    # Rank parameters by their mean effect over the flights and gain sets where it is defined: the largest
    # over many columns would promote a parameter of no effect that one column's noise lifted. A column's
    # effect is the larger of |rho| and the square root of the first-order share (a correlation's scale),
    # so a V-shaped dependence, which rho misses, still ranks.
    sums = {p: [] for p in parameters}
    for s in sens:
        for e in s.effects:
            if e.defined:
                first = math.sqrt(max(e.first_order, 0.0)) if math.isfinite(e.first_order) else 0.0
                sums[e.parameter].append(max(abs(e.spearman), first))
    has = {p: bool(v) for p, v in sums.items()}
    best = {p: float(np.mean(v)) if v else 0.0 for p, v in sums.items()}
    order = sorted(parameters, key=lambda p: (not has[p], -best[p]))
    columns = [s for s in sens if any(e.defined for e in s.effects)]  # a ranking; its note is shown beside it
    notes = [f"{s.flight}, {s.gain_set}: {s.note}" for s in sens if s not in columns or s.note]
    table = []
    for p in order:
        cells = []
        for s in columns:
            e = next(e for e in s.effects if e.parameter == p)
            if e.defined:
                srrc = _signed(e.srrc) if math.isfinite(e.srrc) else "n/a"
                first = f"{e.first_order:.2f}" if math.isfinite(e.first_order) else "n/a"
                cells.append({"rho": _signed(e.spearman), "p": _p_value(e.p_value), "srrc": srrc, "first": first,
                              "weak": e.p_value > 0.05, "note": ""})
            else:
                cells.append({"note": e.note})
        table.append({"parameter": p, "cells": cells})
    top = [p for p in order if has[p]][:TOP_PARAMETERS]
    scatter = None
    if top:
        shown = defined_flights[:MAX_SCATTER_FLIGHTS]
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(len(shown), len(top), figsize=(4.2 * len(top), 3.0 * len(shown)),
                                 layout="constrained", squeeze=False)
        for i, f in enumerate(shown):
            for j, p in enumerate(top):
                plot_parameter_scatter(rows, p, metric, flight=f, unit=(shown_units or {}).get(p), ax=axes[i][j])
        scatter = _embed(fig, f"scatter_{metric}")
    section = {"metric": metric, "constant": None, "hist": hist, "scatter": scatter, "top": top,
               "scatter_flights": defined_flights[:MAX_SCATTER_FLIGHTS],
               "scatter_omitted": defined_flights[MAX_SCATTER_FLIGHTS:],
               "columns": [{"flight": s.flight, "gain_set": s.gain_set, "n": s.n_used,
                            "r2": f"{s.rank_r2:.2f}" if math.isfinite(s.rank_r2) else "n/a"} for s in columns],
               "table": table, "notes": notes,
               "undefined_flights": [f for f in flights if f not in defined_flights]}
    return section, sens


#: Rows of the page's worst-cases table.
WORST_CASES = 8


def worst_cases(rows, requirements, parameters, shown_units=None, spec_name: str = "SPEC.toml",
                count: int = WORST_CASES) -> list[dict]:
    """The cases that failed most requirements (then by the first requirement's distance past its bound),
    each with its values in the spec's units, its requirements' metrics and the command that re-flies it."""
    n = len(rows["key"]) if "key" in rows else 0
    if not requirements or n == 0:
        return []
    failed = np.zeros(n, dtype=int)
    for r in requirements:
        values = np.asarray(rows[r.metric], dtype=float) if r.metric in rows else np.full(n, np.nan)
        failed += np.array([not r.met(v) for v in values], dtype=int)
    first = requirements[0]
    v0 = np.asarray(rows[first.metric], dtype=float) if first.metric in rows else np.full(n, np.nan)
    past = np.where(np.isnan(v0), np.inf, np.maximum(v0 - (first.max if first.max is not None else np.inf),
                                                      (first.min if first.min is not None else -np.inf) - v0))
    order = np.lexsort((-past, -failed))[:count]
    units = shown_units or {}
    out = []
    for i in order:
        if failed[i] == 0:
            break
        vals = []
        for p in parameters:
            unit, factor = units.get(p, ("SI", 1.0))
            vals.append(f"{p} = {float(rows[p][i]) / factor:.4g} {unit}")
        out.append({"key": str(rows["key"][i]), "flight": _plain(rows["flight"][i]),
                    "gain_set": _plain(rows["gain_set"][i]), "status": str(rows["status"][i]),
                    "failed": int(failed[i]), "values": "; ".join(vals),
                    "metrics": "; ".join(f"{r.metric} = {float(rows[r.metric][i]):.4g}" if r.metric in rows else
                                         f"{r.metric}: n/a" for r in requirements),
                    "command": f"lavctl simulate --case {rows['key'][i]} --spec {spec_name}"})
    return out


def write_page(folder, rows, *, parameters, requirements, title: str, spec_text: str = "", summary=None,
               confidence: float = 0.95, metrics=None, spec_name: str = "SPEC.toml",
               flight_specs=None) -> PageResult:
    """Write a sweep's page, ``folder/index.html``, and its numbers, ``folder/statistics.json``.

    Parameters
    ----------
    folder : path-like
        The sweep's folder (created if missing; its parent must exist).
    rows : dict of str -> numpy.ndarray
        The results table (see :mod:`lavctl.exploration.statistics`).
    parameters : sequence of str
        The varied parameters' columns, SI.
    requirements : sequence
        Objects with ``.metric``, ``.min``, ``.max``, ``.name`` and ``.met(value) -> bool``.
    title : str
        The page's heading.
    spec_text : str
        The sweep spec's TOML, shown verbatim.
    summary : mapping or str, optional
        Facts about the run shown at the top (``{"sampler": "sobol", "elapsed": "63 s"}``), or a sentence.
    confidence : float
        Level of every interval.
    metrics : sequence of str, optional
        The metric columns to show (default :data:`lavctl.exploration.cases.METRICS` present in ``rows``).
    spec_name : str
        How the worst cases' re-fly command names the spec (``lavctl simulate --case KEY --spec NAME``).
    flight_specs : mapping of str -> lavctl.exploration.cases.FlightSpec, optional
        The flights by name: the response envelopes then show time in seconds, the reference, and only
        the axes each flight steps.

    Returns
    -------
    PageResult
    """
    import matplotlib

    matplotlib.use("Agg")
    from .. import __version__

    folder = Path(folder)
    n = st.table_size(rows)
    for name in ("sample", "flight", "gain_set", "status", "message", *parameters):
        st._column(rows, name)  # a missing column fails here, before anything is drawn
    requirements = list(requirements)
    metrics = [m for m in (metrics if metrics is not None else METRICS) if m in rows]
    gain_sets = st.labels(rows, "gain_set") if n else []
    flights = st.labels(rows, "flight") if n else []

    probabilities = st.probability_table(rows, requirements, confidence=confidence) if n else []
    prob_figure = _embed(plot_probabilities(probabilities), "probabilities") \
        if any(p.defined for p in probabilities) else None
    statuses = st.status_counts(rows)
    status_rows = [{"gain_set": g, "flight": f, "counts": st.status_counts(rows, gain_set=g, flight=f)}
                   for g in gain_sets for f in flights]
    status_names = [s for s in ("ok", "diverged", "envelope", "infeasible", "error") if s in statuses] + \
        sorted(s for s in statuses if s not in ("ok", "diverged", "envelope", "infeasible", "error"))

    sections, sensitivities, empty = [], [], []
    shown_units = display_units(spec_text)  # the scatter's axes in the spec's units (g, mm), not SI
    if n and statuses.get("ok", 0):
        for m in metrics:
            section, sens = _metric_section(rows, m, list(parameters), gain_sets, flights, shown_units)
            if section is None:
                empty.append(m)
            else:
                sections.append(section)
                sensitivities += sens
    else:
        empty = list(metrics)

    if isinstance(summary, str):
        summary_items, summary_text = [], summary
    else:
        summary_items, summary_text = [(str(k), str(v)) for k, v in (summary or {}).items()], ""
    context = {
        "title": title, "version": __version__, "summary_items": summary_items, "summary_text": summary_text,
        "n_cases": n, "gain_sets": gain_sets, "flights": flights, "parameters": list(parameters),
        "requirements": [{"label": st.requirement_label(r), "metric": r.metric,
                          "min": "" if r.min is None else f"{r.min:g}", "max": "" if r.max is None else f"{r.max:g}"}
                         for r in requirements],
        "confidence_pct": f"{100 * confidence:g}",
        "prob_tables": _probability_tables(probabilities, gain_sets, flights),
        "prob_columns": list(dict.fromkeys(p.requirement for p in probabilities)), "prob_figure": prob_figure,
        "statuses": statuses, "status_names": status_names, "status_rows": status_rows,
        "not_flown": n - statuses.get("ok", 0), "messages": st.failure_messages(rows, limit=8),
        "sections": sections, "empty_metrics": empty, "top_count": TOP_PARAMETERS, "spec_text": spec_text,
        "worst": worst_cases(rows, list(requirements), list(parameters), shown_units, spec_name),
        "envelopes": _envelopes(rows, flights, flight_specs) if n else None,
        "envelope_band": f"{100 * ENVELOPE_QUANTILES[0]:g}-{100 * ENVELOPE_QUANTILES[1]:g} %",
        "envelope_min": ENVELOPE_MIN_CASES,
    }
    result = PageResult(folder / "index.html", tuple(probabilities), tuple(sensitivities), statuses)
    folder.mkdir(exist_ok=True)
    html = _render(context)
    with fileio.atomic_path(folder / "statistics.json") as tmp:
        tmp.write_text(json.dumps(fileio.json_ready(result.to_dict()), indent=1, allow_nan=False), encoding="utf-8")
    with fileio.atomic_path(folder / "index.html") as tmp:
        tmp.write_text(html, encoding="utf-8")
    return result


def _render(context: dict) -> str:
    from jinja2 import Environment, PackageLoader, select_autoescape

    env = Environment(loader=PackageLoader("lavctl", "templates"), autoescape=select_autoescape(["html"]))
    return env.get_template("sweep.html").render(**context)
