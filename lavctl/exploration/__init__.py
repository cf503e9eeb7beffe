"""Design exploration: many flights of one vehicle with varied parameters and gains.

The data flow: a sweep spec (:mod:`.spec`) names flights, varied parameters and
requirements; a sampler (:mod:`.sampling`) draws the cases (:mod:`.cases`);
batches of cases fly on one compiled closed loop (:mod:`.batch`), locally or on
a Dask cluster (:mod:`.runner`), into a results table that survives
interruption (:mod:`.table`); statistics (:mod:`.statistics`) and a page
(:mod:`.page`) summarise it; :mod:`.robust` tunes gains across the samples.
"""
