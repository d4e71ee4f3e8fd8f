"""Robustness studies: parameter sweeps and Monte Carlo of the scenarios, on dask.distributed.

``python -m scenarios sweep STUDY``. One module per job:

* :mod:`~scenarios.sweep.studies`: the studies as data (scenarios, grid axes, distributions);
* :mod:`~scenarios.sweep.plan`: a study's runs, each with a stable id;
* :mod:`~scenarios.sweep.worker`: one run in a worker process, with its loaded masters;
* :mod:`~scenarios.sweep.execute`: the runs on a Dask cluster, rows stored as they finish;
* :mod:`~scenarios.sweep.store`: the results, append-only Parquet parts safe against a kill;
* :mod:`~scenarios.sweep.summary`: the text summary and the figure;
* :mod:`~scenarios.sweep.run`: a study end to end, resuming what is stored.
"""
