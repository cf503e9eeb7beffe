"""Design exploration: many flights of one vehicle with varied parameters and gains.

The data flow: a sweep spec (:mod:`.spec`) names flights, varied parameters and
requirements; a sampler (:mod:`.sampling`) draws the cases (:mod:`.cases`);
batches of cases fly on one compiled closed loop (:mod:`.batch`), locally or on
a Dask cluster (:mod:`.runner`), into a results table that survives
interruption (:mod:`.table`); statistics (:mod:`.statistics`) and a page
(:mod:`.page`) summarise it; :mod:`.robust` tunes gains across the samples.

Entry points: :func:`load_spec` -> :class:`SweepSpec` (refusals as :class:`SpecError`);
:func:`run_sweep` -> :class:`SweepResult` (the table and page on disk);
:func:`robust_tune` -> :class:`RobustResult`; :func:`read_table` reads a results table back.
"""

from .robust import RobustResult, robust_tune
from .spec import Requirement, SpecError, SweepSpec, load_spec
from .sweep import SweepResult, refly_case, run_sweep
from .table import read_table

__all__ = ["Requirement", "RobustResult", "SpecError", "SweepResult", "SweepSpec", "load_spec", "read_table",
           "refly_case", "robust_tune", "run_sweep"]
