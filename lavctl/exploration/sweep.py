"""A whole sweep from its spec: cases, flights on local cores or a Dask cluster, the table and the page.

This is what ``lavctl sweep`` runs, and the one call a script needs::

    from lavctl.exploration.sweep import run_sweep
    result = run_sweep("sweep.toml", "sweeps/mc")
    print(result.probabilities[0].estimate)
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..bounds import check_workers
from ..errors import LavctlError
from ..vehicle import model_label, resolve_model_path
from .batch import SweepContext, evaluate_cases, fly_case, warm_cache
from .cases import Case
from .page import write_page
from .runner import RunSummary, check_scheduler, run_cases
from .sampling import cases as spec_cases
from .spec import SweepSpec, load_spec
from .statistics import Probability, all_requirements, labels
from .table import numpy_columns, open_table, read_table

__all__ = ["SweepResult", "context_for", "refly_case", "run_sweep"]


@dataclass(frozen=True)
class SweepResult:
    """A finished (or resumed to its end) sweep.

    Attributes
    ----------
    spec : SweepSpec
    run : RunSummary
        Cases flown, skipped (already in the table), failed by status, retries, time.
    table_path : pathlib.Path
        ``results.parquet``.
    page_path : pathlib.Path or None
        ``index.html`` (None with ``page=False``).
    probabilities : tuple of Probability
        Per gain set: the probability that a parameter sample meets every requirement
        on every flight, with its interval (empty without requirements).
    """

    spec: SweepSpec
    run: RunSummary
    table_path: Path
    page_path: Path | None
    probabilities: tuple[Probability, ...]

    def summary(self) -> str:
        """The run and each gain set's probability in words (what ``lavctl sweep`` prints), before what it wrote."""
        run = self.run
        failed = ", ".join(f"{n} {status}" for status, n in sorted(run.failed.items())) or "none"
        lines = [f"{run.total} cases: {run.done} flown in {run.wall_time_s:.1f} s, {run.skipped} already in the "
                 f"table; not finished: {failed}"]
        for p in self.probabilities:
            if p.defined:
                lines.append(f"gain set {p.gain_set}: P(every requirement on every flight) = {p.estimate:.3f} "
                             f"[{p.low:.3f}, {p.high:.3f}] ({100 * p.confidence:.0f} % interval; {p.successes} of "
                             f"{p.trials} samples)")
            else:
                lines.append(f"gain set {p.gain_set}: no probability: {p.message}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        probs = ", ".join(f"{p.gain_set}: {p.estimate:.3f}" for p in self.probabilities if p.defined)
        return (f"SweepResult({self.run.total} cases, {self.run.done} flown, {self.run.skipped} resumed, "
                f"{sum(self.run.failed.values())} not ok; P(all requirements) {probs or 'n/a'})")


def context_for(spec: SweepSpec) -> SweepContext:
    """The shared part of every case of ``spec`` (the model file's text travels with it)."""
    model = Path(spec.model) if spec.model else resolve_model_path()
    return SweepContext(model_text=model.read_text(encoding="utf-8-sig"), model_name=str(model), dt_s=spec.dt_s,
                        allocation=spec.allocation, gain_sets=tuple(spec.gain_sets))


def refly_case(spec, key: str):
    """Fly one case of a sweep again, by the key its results row and page give it.

    Parameters
    ----------
    spec : str, pathlib.Path or SweepSpec
        The sweep's spec (its cases are drawn again from it: the same spec and seed give the same cases).
    key : str
        The case's key (16 hex digits, the ``key`` column of ``results.parquet``).

    Returns
    -------
    (lavctl.exploration.cases.Case, lavctl.FlightResult)
        The case (its sample, flight, gain set and values) and its flight, whose metrics are its row's.

    Raises
    ------
    LavctlError
        A key that is none of the spec's cases.
    """
    spec = spec if isinstance(spec, SweepSpec) else load_spec(spec)
    if not isinstance(key, str):
        raise LavctlError(f"key: expected a case key (16 hex digits), got {type(key).__name__}")
    found = next((c for c in spec_cases(spec) if c.key == key.strip()), None)
    if found is None:
        raise LavctlError(f"{spec.path}: no case has the key {key!r} (a case key is the 16 hex digits of the "
                          "results' key column and the sweep page's worst cases)")
    return found, fly_case(context_for(spec), found)


def run_sweep(spec, out, *, workers: int | None = None, scheduler: str | None = None, resume: bool = False,
              progress=True, page: bool = True, cases: list[Case] | None = None) -> SweepResult:
    """Fly every case of a sweep spec into ``out/results.parquet`` and write ``out/index.html``.

    Parameters
    ----------
    spec : str, pathlib.Path or SweepSpec
        The spec file (:func:`lavctl.exploration.spec.load_spec`) or a loaded spec.
    out : str or pathlib.Path
        The sweep's folder (created; its parent must exist). A folder holding
        another sweep's table is refused; this sweep's is refused unless ``resume``.
    workers : int, optional
        Local processes (default: the machine's cores).
    scheduler : str, optional
        A Dask scheduler's address (``tcp://host:8786``) to run the cases on instead.
    resume : bool
        Continue this spec's interrupted sweep in ``out``: finished cases are kept, not flown again.
    progress : bool or callable
        As :func:`lavctl.exploration.runner.run_cases`.
    page : bool
        Write the HTML page.
    cases : list of Case, optional
        Fly these instead of the spec's own (e.g. robust tuning's candidates); default the spec's.

    Returns
    -------
    SweepResult
    """
    check_workers(workers)  # before any folder is made; the range `lavctl sweep --workers` takes
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    out = Path(out)
    context = context_for(spec)
    todo = spec_cases(spec) if cases is None else list(cases)
    if scheduler is not None:
        # Before the folder is made: a table left there by a failed start would make the next try need
        # --resume.
        check_scheduler(scheduler)
    start = time.perf_counter()
    with open_table(out, spec_hash=spec.spec_hash, spec_text=spec.text, lavctl_version=__version__,
                    resume=resume) as table:
        try:
            stray = table.finished_keys() - {c.key for c in todo} if cases is None else set()
            if stray:  # rows of this spec's hash but of no case of it: written by hand, or by another lavctl
                raise LavctlError(f"{out}: {len(stray)} row(s) of the table are of no case of this spec; remove "
                                  "the folder's parts/ and results.parquet to fly the sweep again")
            if scheduler is None and len(todo) > len(table.finished_keys()):
                # Compile here, once, into the cache the local workers then load from (else each would compile).
                warm_cache(context)
            summary = run_cases(evaluate_cases, context, todo, table, workers=workers, scheduler=scheduler,
                                progress=progress)
        except BaseException:
            table.close()  # the lock first: its file goes too
            table.discard_if_empty()  # a start that failed leaves no table that would need --resume
            raise
    rows = numpy_columns(read_table(summary.table_path))
    probabilities = ()
    if spec.requirements:
        probabilities = tuple(all_requirements(rows, spec.requirements, gain_set=g)
                              for g in labels(rows, "gain_set"))
    page_path = None
    if page:
        where = f"scheduler {scheduler}" if scheduler else f"{workers or os.cpu_count()} local processes"
        facts = {"cases": summary.total, "flown now": summary.done, "resumed (already in the table)": summary.skipped,
                 "sampler": f"{spec.sampler}, seed {spec.seed}", "samples": spec.samples, "ran on": where,
                 "wall time": f"{time.perf_counter() - start:.1f} s", "lavctl": __version__,
                 "model file": model_label(context.model_name)}
        page_path = write_page(out, rows, parameters=list(spec.varied), requirements=spec.requirements,
                               title=f"Sweep {Path(spec.path).name}", spec_text=spec.text, summary=facts,
                               spec_name=Path(spec.path).name,
                               flight_specs={f.name: f for f in spec.flights}).path
    return SweepResult(spec, summary, summary.table_path, page_path, probabilities)
