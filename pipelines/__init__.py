"""Pipelines built on actintrack and the simulator: sweeps, campaigns, comparisons.

- :mod:`pipelines.execution`: the one execution layer (Dask: a local cluster, a
  running scheduler or a SLURM/PBS cluster; atomic per-task results, resume,
  retries, task seeds), shared by sweeps and campaigns.
- :mod:`pipelines.sweep`: phase-diagram sweeps of simulations (``actintrack sweep``).
- :mod:`pipelines.batch`: experimental campaigns, many movies (``actintrack batch``).
- :mod:`pipelines.compare`: experiment against matched simulations (``actintrack compare``).
- :mod:`pipelines.report`: self-contained HTML reports.

Names are imported on first use, so ``import pipelines`` costs nothing.
"""

from __future__ import annotations

import importlib

_API = {
    "Task": "pipelines.execution",
    "TaskContext": "pipelines.execution",
    "RunReport": "pipelines.execution",
    "run_tasks": "pipelines.execution",
    "task_key": "pipelines.execution",
    "task_seed": "pipelines.execution",
    "task_seed_sequence": "pipelines.execution",
    "SweepConfig": "pipelines.sweep",
    "run_sweep": "pipelines.sweep",
    "load_sweep_config": "pipelines.sweep",
    "collect_runs": "pipelines.sweep",
    "uturn_fraction_figure": "pipelines.sweep",
    "run_batch": "pipelines.batch",
    "load_campaign": "pipelines.batch",
    "fit_power_law": "pipelines.batch",
    "compare_movie": "pipelines.compare",
    "compare_tables": "pipelines.compare",
    "HtmlReport": "pipelines.html",
}

__all__ = list(_API)


def __getattr__(name):
    try:
        module = _API[name]
    except KeyError:
        raise AttributeError(f"module 'pipelines' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
