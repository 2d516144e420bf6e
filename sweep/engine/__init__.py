"""sweep.engine: the engine of a sweep.

Owns planning (the checks of a run's arguments and size, the layout a store takes:
``plan``), execution (``execute.run_sweep``: lock, atomic template, verify-and-repair on
resume, the epoch, chunk tasks with retries, clean interrupts), the products a run can make
(``products``: the Product record and registry), `sweep status` (``status``), the chunk task
(``tasks``), the batch bridge from a config to kernel calls (``batch``, the only module that
imports JAX, on the workers), the per-lane inputs of sampled rigs and sensors (``lanes``),
dense batches of arbitrary points (``points``), the records a task carries (``records``),
the numerical environment a store's chunks are computed in (``environment``),
the workers (``workers``: clients, LocalCluster, pinning, the worker setup; ``cluster``: batch
systems through dask-jobqueue), signals (``interrupts``) and `sweep repair` (``repair``).
May import: sweep.store, sweep.config, kernels.
"""
