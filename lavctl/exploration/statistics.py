"""What a sweep's results table says: the probability of meeting each requirement, and which parameters matter.

The table is a set of columns (a dict of name -> numpy array, one entry per case;
:func:`as_columns` makes one from the evaluator's list of row dicts): ``key``,
``sample``, ``flight``, ``gain_set``, ``status`` and ``message``, one float column
per varied parameter (SI), and one per metric of :data:`lavctl.exploration.cases.METRICS`.

Probabilities (:func:`requirement_probability`, :func:`all_requirements`) are
proportions of trials with an exact (Clopper-Pearson) confidence interval. A case
that did not fly (status other than ``"ok"``) counts as failing, as does a metric
that is NaN: a requirement is met only where it is shown to be met. Within one
flight a trial is a case; across flights (``flight=None``) a trial is a parameter
sample, met only if every flight of that sample meets it, since the flights of one
sample are not independent draws and counting them apart would narrow the interval
without cause.

Sensitivity (:func:`sensitivity`) ranks the varied parameters per metric by two
measures. Spearman's rank correlation (with its p-value) is the marginal monotone
association of one parameter with the metric. The standardised rank regression
coefficient (SRRC: the coefficients of a least-squares fit of the metric's ranks on
all parameters' ranks, each standardised) is the second, chosen because it is a
partial measure: where parameters are drawn correlated (the identified servo
parameters' Gaussian copula), a parameter merely correlated with an influential one
shows a large Spearman coefficient but a small SRRC. The fit's R^2 on ranks says how
much of the metric's variation a monotone, additive model explains; where it is
low, neither measure tells the whole story (interactions, non-monotone effects).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["KEY_COLUMNS", "MIN_CASES", "as_columns", "table_size", "labels", "status_counts", "failure_messages",
    "requirement_label", "Probability", "clopper_pearson", "requirement_probability", "all_requirements",
    "probability_table", "ParameterEffect", "Sensitivity", "sensitivity", "first_order"]

#: Columns every results table carries besides the parameters and metrics.
KEY_COLUMNS = ("key", "sample", "flight", "gain_set", "status", "message")

#: Below this many usable cases no Spearman coefficient is quoted (scipy's p-value needs a few).
MIN_CASES = 3


# --- the table ----------------------------------------------------------------------------

def as_columns(records, names=None) -> dict:
    """The evaluator's row dicts as a table of columns.

    Parameters
    ----------
    records : sequence of dict
        One per case, as :func:`lavctl.exploration.batch.evaluate_cases` returns them.
    names : sequence of str, optional
        Columns to take (default: the keys of the first record).

    Returns
    -------
    dict of str -> numpy.ndarray
        String columns for ``key``, ``flight``, ``gain_set``, ``status``, ``message``;
        int for ``sample``; float for every other column.
    """
    records = list(records)
    if names is None:
        names = list(records[0]) if records else list(KEY_COLUMNS)
    out = {}
    for name in names:
        values = [r[name] for r in records]
        if name == "sample":
            out[name] = np.asarray(values, dtype=np.int64)
        elif name in KEY_COLUMNS:
            out[name] = np.asarray(values, dtype=str)
        else:
            out[name] = np.asarray(values, dtype=float)
    return out


def table_size(rows) -> int:
    """Number of cases in a table; a ValueError naming the column if the columns differ in length."""
    sizes = {name: len(col) for name, col in rows.items()}
    if not sizes:
        return 0
    n = sizes.get("status", next(iter(sizes.values())))
    for name, size in sizes.items():
        if size != n:
            raise ValueError(f"results table: column {name!r} has {size} entries, the table {n}")
    return n


def _column(rows, name: str) -> np.ndarray:
    try:
        return np.asarray(rows[name])
    except KeyError:
        raise ValueError(f"results table: no column {name!r} (it has {', '.join(sorted(rows))})") from None


def _select(rows, gain_set, flight) -> np.ndarray:
    """Boolean mask of the cases of one gain set and flight (None: every one)."""
    n = table_size(rows)
    mask = np.ones(n, dtype=bool)
    if gain_set is not None:
        mask &= _column(rows, "gain_set") == gain_set
    if flight is not None:
        mask &= _column(rows, "flight") == flight
    return mask


def labels(rows, column: str) -> list[str]:
    """The distinct values of a string column, in order of first appearance (the spec's order)."""
    col = _column(rows, column)
    _, first = np.unique(col, return_index=True)
    return [str(col[i]) for i in sorted(first)]


def status_counts(rows, *, gain_set=None, flight=None) -> dict:
    """How many cases ended with each status (only statuses that occur), e.g. ``{"ok": 198, "diverged": 2}``."""
    status = _column(rows, "status")[_select(rows, gain_set, flight)]
    names, counts = np.unique(status, return_counts=True)
    return {str(s): int(c) for s, c in zip(names, counts)}


def failure_messages(rows, *, limit: int = 5) -> list[tuple[str, str, int]]:
    """The commonest reasons cases did not fly: ``(status, message, count)``, most frequent first."""
    status = _column(rows, "status")
    message = _column(rows, "message")
    bad = status != "ok"
    pairs: dict[tuple[str, str], int] = {}
    for s, m in zip(status[bad], message[bad]):
        pairs[(str(s), str(m))] = pairs.get((str(s), str(m)), 0) + 1
    ranked = sorted(pairs.items(), key=lambda kv: (-kv[1], kv[0]))
    return [(s, m, c) for (s, m), c in ranked[:limit]]


# --- probability of meeting requirements ----------------------------------------------------

def requirement_label(requirement) -> str:
    """A requirement's name, or its condition written out (``pitch.settling_time_s <= 1.5``)."""
    name = getattr(requirement, "name", "") or ""
    if name:
        return name
    lo, hi = requirement.min, requirement.max
    if lo is not None and hi is not None:
        return f"{lo:g} <= {requirement.metric} <= {hi:g}"
    if hi is not None:
        return f"{requirement.metric} <= {hi:g}"
    return f"{requirement.metric} >= {lo:g}"


@dataclass(frozen=True)
class Probability:
    """The probability of meeting a requirement (or all of them), with its exact confidence interval.

    Attributes
    ----------
    requirement : str
        The requirement's label, or ``"all requirements"``.
    gain_set, flight : str or None
        The cases counted (None: every gain set, every flight).
    successes, trials : int
        k and n: a trial is a case within one flight, a parameter sample across flights.
    n_not_flown : int
        Trials that failed because a case of theirs did not fly (status other than "ok").
    n_undefined : int
        Trials whose cases all flew that failed because a metric was NaN (undefined, e.g. an axis not stepped).
    confidence : float
        Confidence level of the interval (0.95 for 95 %).
    estimate, low, high : float
        k/n and the Clopper-Pearson interval; NaN where n = 0 (nothing to estimate).
    unit : str
        ``"case"`` or ``"sample"``: what a trial is.
    """

    requirement: str
    gain_set: str | None
    flight: str | None
    successes: int
    trials: int
    n_not_flown: int
    n_undefined: int
    confidence: float
    estimate: float
    low: float
    high: float
    unit: str = "case"

    @property
    def defined(self) -> bool:
        """True where there was at least one trial, so an estimate and an interval exist."""
        return self.trials > 0

    @property
    def message(self) -> str:
        """One sentence: the estimate, its interval and the trials, or why there is none."""
        if not self.defined:
            return f"{self.requirement}: no {self.unit}s to count, so no probability"
        extra = []
        if self.n_not_flown:
            extra.append(f"{self.n_not_flown} not flown, counted as failing")
        if self.n_undefined and self.n_undefined + self.n_not_flown == self.trials:  # cannot pass: say so
            extra.append(f"the metric is undefined in every {self.unit} that flew (a step metric of an axis the "
                         "flight does not step?), so this requirement cannot be met")
        elif self.n_undefined:
            extra.append(f"{self.n_undefined} with the metric undefined, counted as failing")
        tail = f"; {', '.join(extra)}" if extra else ""
        return (f"{self.requirement}: {self.estimate:.3f} ({self.successes}/{self.trials} {self.unit}s), "
                f"{100 * self.confidence:g} % interval [{self.low:.3f}, {self.high:.3f}]{tail}")

    def to_dict(self) -> dict:
        return {"requirement": self.requirement, "gain_set": self.gain_set, "flight": self.flight,
                "successes": self.successes, "trials": self.trials, "unit": self.unit,
                "n_not_flown": self.n_not_flown, "n_undefined": self.n_undefined, "confidence": self.confidence,
                "estimate": _finite(self.estimate), "low": _finite(self.low), "high": _finite(self.high)}


def _finite(v):
    return float(v) if math.isfinite(v) else None


def clopper_pearson(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """The exact two-sided binomial interval for k of n, (NaN, NaN) for n = 0.

    Parameters
    ----------
    successes, trials : int
    confidence : float
        In (0, 1).
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), not {confidence!r}")
    if trials == 0:
        return math.nan, math.nan
    from scipy.stats import binomtest

    ci = binomtest(int(successes), int(trials)).proportion_ci(confidence_level=confidence, method="exact")
    return float(ci.low), float(ci.high)


def _met_mask(rows, requirement, mask) -> tuple[np.ndarray, np.ndarray]:
    """Per selected case: whether it meets the requirement, and whether its metric was NaN."""
    values = np.asarray(_column(rows, requirement.metric), dtype=float)[mask]
    ok = _column(rows, "status")[mask] == "ok"
    undefined = ~np.isfinite(values)
    met = np.array([bool(o) and not u and bool(requirement.met(float(v)))
                    for o, u, v in zip(ok, undefined, values)], dtype=bool)
    return met, undefined


def _probability(rows, label, met, undefined, mask, *, gain_set, flight, confidence) -> Probability:
    ok = _column(rows, "status")[mask] == "ok"
    if flight is None and len(labels({"flight": _column(rows, "flight")[mask]}, "flight")) > 1:
        # Across flights a trial is a sample (of a gain set): met only if each of its flights is.
        groups = np.char.add(np.char.add(_column(rows, "gain_set")[mask].astype(str), "\x00"),
                             _column(rows, "sample")[mask].astype(str))
        _, inverse = np.unique(groups, return_inverse=True)
        count = inverse.max() + 1 if inverse.size else 0
        met_t = np.ones(count, dtype=bool)
        flown_t = np.ones(count, dtype=bool)
        undef_t = np.zeros(count, dtype=bool)
        np.logical_and.at(met_t, inverse, met)
        np.logical_and.at(flown_t, inverse, ok)
        np.logical_or.at(undef_t, inverse, undefined & ok)
        met, ok, undefined, unit = met_t, flown_t, undef_t, "sample"
    else:
        undefined = undefined & ok
        unit = "case"
    k, n = int(met.sum()), int(met.size)
    low, high = clopper_pearson(k, n, confidence)
    return Probability(requirement=label, gain_set=gain_set, flight=flight, successes=k, trials=n,
                       n_not_flown=int((~ok).sum()), n_undefined=int((ok & undefined & ~met).sum()),
                       confidence=confidence, estimate=k / n if n else math.nan, low=low, high=high, unit=unit)


def requirement_probability(rows, requirement, *, gain_set=None, flight=None, confidence: float = 0.95) -> Probability:
    """The probability that a case meets one requirement, with its Clopper-Pearson interval.

    Parameters
    ----------
    rows : dict of str -> numpy.ndarray
        The results table.
    requirement : object
        With ``.metric`` (a column of ``rows``), ``.min``, ``.max``, ``.name`` and ``.met(value) -> bool``.
    gain_set, flight : str, optional
        Count only these cases (default every one). Across several flights a trial is a
        parameter sample, met only if every flight of it meets the requirement.
    confidence : float
        Level of the two-sided interval.

    Returns
    -------
    Probability
        Not-flown cases and NaN metrics count as failing (and are counted apart).
    """
    mask = _select(rows, gain_set, flight)
    met, undefined = _met_mask(rows, requirement, mask)
    return _probability(rows, requirement_label(requirement), met, undefined, mask,
                        gain_set=gain_set, flight=flight, confidence=confidence)


def all_requirements(rows, requirements, *, gain_set=None, flight=None, confidence: float = 0.95) -> Probability:
    """The probability that a case meets every requirement at once (see :func:`requirement_probability`).

    With no requirements there is nothing to meet: a ValueError, not a probability of 1.
    """
    requirements = list(requirements)
    if not requirements:
        raise ValueError("all_requirements: no requirements given")
    mask = _select(rows, gain_set, flight)
    met = np.ones(int(mask.sum()), dtype=bool)
    undefined = np.zeros_like(met)
    for r in requirements:
        m, u = _met_mask(rows, r, mask)
        met &= m
        undefined |= u & ~m
    return _probability(rows, "all requirements", met, undefined, mask,
                        gain_set=gain_set, flight=flight, confidence=confidence)


def probability_table(rows, requirements, *, confidence: float = 0.95) -> list[Probability]:
    """Every requirement and all together, per gain set and flight and per gain set over all flights."""
    out = []
    flights = labels(rows, "flight")
    for g in labels(rows, "gain_set"):
        for f in flights + ([None] if len(flights) > 1 else []):
            out += [requirement_probability(rows, r, gain_set=g, flight=f, confidence=confidence)
                    for r in requirements]
            if requirements:
                out.append(all_requirements(rows, requirements, gain_set=g, flight=f, confidence=confidence))
    return out


# --- sensitivity -----------------------------------------------------------------------------

@dataclass(frozen=True)
class ParameterEffect:
    """How one parameter moves one metric.

    Attributes
    ----------
    parameter : str
    spearman, p_value : float
        Spearman's rank correlation and its two-sided p-value; NaN where undefined (see ``note``).
    srrc : float
        Standardised rank regression coefficient; NaN where undefined.
    first_order : float
        The share of the metric's rank variance explained by the parameter alone, whatever the
        shape of the dependence: the correlation ratio of the metric's ranks over quantile bins
        of the parameter (a binned estimate of the first-order Sobol index), less its expected
        value under no effect, ``(bins - 1) / (n - 1)``, and rescaled. A V-shaped dependence (a
        CoG offset either way) has rho near 0 but a large first-order share. Near 0 or below: no
        effect seen.
    n : int
        Cases used (flown, metric and parameter finite).
    note : str
        Empty where both measures exist; else why not ("the parameter does not vary", ...).
    """

    parameter: str
    spearman: float
    p_value: float
    srrc: float
    n: int
    note: str = ""
    first_order: float = math.nan

    @property
    def defined(self) -> bool:
        return math.isfinite(self.spearman)

    def to_dict(self) -> dict:
        return {"parameter": self.parameter, "spearman": _finite(self.spearman), "p_value": _finite(self.p_value),
                "srrc": _finite(self.srrc), "first_order": _finite(self.first_order), "n": self.n,
                "note": self.note}


@dataclass(frozen=True)
class Sensitivity:
    """The parameters ranked by their effect on one metric.

    Attributes
    ----------
    metric : str
    gain_set, flight : str or None
        The cases used (None: every one).
    n_cases, n_used : int
        Cases selected, and those that flew with the metric finite.
    effects : tuple of ParameterEffect
        Defined ones first, by decreasing |Spearman|, then the undefined ones in the order given.
    rank_r2 : float
        R^2 of the rank regression behind the SRRCs; NaN where it was not fitted.
    note : str
        Why nothing was ranked or the regression not fitted; empty otherwise.
    """

    metric: str
    gain_set: str | None
    flight: str | None
    n_cases: int
    n_used: int
    effects: tuple[ParameterEffect, ...]
    rank_r2: float
    note: str = ""

    def top(self, count: int) -> list[ParameterEffect]:
        """The ``count`` highest-ranked parameters with a defined effect."""
        return [e for e in self.effects if e.defined][:count]

    def to_dict(self) -> dict:
        return {"metric": self.metric, "gain_set": self.gain_set, "flight": self.flight, "n_cases": self.n_cases,
                "n_used": self.n_used, "rank_r2": _finite(self.rank_r2), "note": self.note,
                "effects": [e.to_dict() for e in self.effects]}


def _ranks(x: np.ndarray) -> np.ndarray:
    from scipy.stats import rankdata

    return rankdata(x)


def sensitivity(rows, parameters, metric: str, *, gain_set=None, flight=None) -> Sensitivity:
    """Rank the varied parameters by their effect on a metric: Spearman's rho (with p-value) and the SRRC.

    Parameters
    ----------
    rows : dict of str -> numpy.ndarray
        The results table.
    parameters : sequence of str
        The varied parameters' columns.
    metric : str
        The metric's column.
    gain_set, flight : str, optional
        Use only these cases (the metric of different flights or gain sets is a different quantity).

    Returns
    -------
    Sensitivity
        A parameter that does not vary among the usable cases, or a metric that is NaN
        (or constant) throughout, is reported as such, with NaN measures and a note: never a 0.
    """
    from scipy.stats import spearmanr

    parameters = list(parameters)
    mask = _select(rows, gain_set, flight)
    y_all = np.asarray(_column(rows, metric), dtype=float)[mask]
    ok = (_column(rows, "status")[mask] == "ok") & np.isfinite(y_all)
    X_all = np.column_stack([np.asarray(_column(rows, p), dtype=float)[mask] for p in parameters]) \
        if parameters else np.zeros((int(mask.sum()), 0))
    if parameters:
        ok &= np.all(np.isfinite(X_all), axis=1)
    y, X = y_all[ok], X_all[ok]
    n = int(y.size)

    def undefined(note):
        return tuple(ParameterEffect(p, math.nan, math.nan, math.nan, n, note) for p in parameters)

    base = dict(metric=metric, gain_set=gain_set, flight=flight, n_cases=int(mask.sum()), n_used=n)
    if n == 0:
        note = "no case flew with this metric defined"
        return Sensitivity(**base, effects=undefined(note), rank_r2=math.nan, note=note)
    if n < MIN_CASES:
        note = f"only {n} usable case(s), fewer than {MIN_CASES}"
        return Sensitivity(**base, effects=undefined(note), rank_r2=math.nan, note=note)
    if np.ptp(y) == 0.0:
        note = f"the metric is constant ({y[0]:.6g}) over the {n} usable cases"
        return Sensitivity(**base, effects=undefined(note), rank_r2=math.nan, note=note)

    varies = [bool(np.ptp(X[:, j]) > 0.0) for j in range(len(parameters))]
    ry = _ranks(y)
    R = np.column_stack([_ranks(X[:, j]) for j in range(len(parameters)) if varies[j]]) \
        if any(varies) else np.zeros((n, 0))
    srrc, r2, reg_note = _rank_regression(R, ry)

    effects, k = [], 0
    for j, p in enumerate(parameters):
        if not varies[j]:
            effects.append(ParameterEffect(p, math.nan, math.nan, math.nan, n,
                                           f"does not vary over the {n} usable cases"))
            continue
        res = spearmanr(X[:, j], y)
        effects.append(ParameterEffect(p, float(res.statistic), float(res.pvalue), float(srrc[k]), n,
                                       reg_note, first_order(X[:, j], ry)))
        k += 1
    defined = sorted((e for e in effects if e.defined), key=lambda e: -abs(e.spearman))
    rest = [e for e in effects if not e.defined]
    note = "" if any(varies) else "no parameter varies over the usable cases"
    if reg_note and any(varies):
        note = reg_note
    if n < base["n_cases"]:  # a parameter that makes cases fail is invisible to a ranking of those that flew
        dropped = f"ranked over the {n} of {base['n_cases']} cases that flew with the metric defined; see the status " \
                  "counts for the rest"
        note = f"{note}; {dropped}" if note else dropped
    return Sensitivity(**base, effects=tuple(defined + rest), rank_r2=r2, note=note)


def first_order(x: np.ndarray, y: np.ndarray, bins: int | None = None) -> float:
    """Bias-corrected correlation ratio of ``y`` over quantile bins of ``x`` (see :class:`ParameterEffect`).

    ``bins`` defaults to about sqrt(n) / 2 (8 for 256 cases), at least 3 and at most 20: enough
    bins to see a curved dependence, enough cases per bin to average.
    """
    n = x.size
    if bins is None:
        bins = int(min(20, max(3, round(math.sqrt(n) / 2))))
    order = np.argsort(x, kind="stable")
    groups = np.array_split(y[order], bins)  # equal-count bins along x
    total = float(np.sum((y - y.mean()) ** 2))
    if total == 0.0 or n <= bins:
        return math.nan
    between = sum(g.size * (g.mean() - y.mean()) ** 2 for g in groups if g.size)
    null = (bins - 1) / (n - 1)  # E[eta^2] when y does not depend on x
    return float((between / total - null) / (1.0 - null))


def _rank_regression(R: np.ndarray, ry: np.ndarray) -> tuple[np.ndarray, float, str]:
    """SRRCs of the metric's ranks on the parameters' ranks, R^2, and why not where they are not fitted."""
    n, m = R.shape
    nan = np.full(m, math.nan)
    if m == 0:
        return nan, math.nan, ""
    if n <= m + 1:
        return nan, math.nan, f"SRRC not fitted: {n} cases for {m} parameters (needs more than {m + 1})"
    Z = (R - R.mean(axis=0)) / R.std(axis=0)
    zy = (ry - ry.mean()) / ry.std()
    if np.linalg.matrix_rank(Z) < m:
        return nan, math.nan, "SRRC not fitted: the parameters' ranks are linearly dependent"
    beta, *_ = np.linalg.lstsq(Z, zy, rcond=None)
    resid = zy - Z @ beta
    r2 = 1.0 - float(resid @ resid) / float(zy @ zy)
    return beta, r2, ""
