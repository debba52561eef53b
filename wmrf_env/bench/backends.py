"""Where bench cells run: in this process, a local process pool (default), or Ray.

Every backend calls :func:`~wmrf_env.bench.runner.run_cell` on each cell and hands each
result to ``on_result`` in the driver as soon as it arrives (the driver writes it to disk).
A cell's result depends only on the cell, so all backends give the same numbers (QP solve
times, being wall-clock measurements, excepted). The pool and Ray code is
:mod:`wmrf_env._jobs`, shared with ``wmrf sweep``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from wmrf_env import _jobs
from wmrf_env._jobs import BACKENDS, Backend
from wmrf_env.bench.runner import Cell, failed_cell, run_cell

__all__ = ["BACKENDS", "Backend", "run_local", "run_ray"]


def run_local(cells: Sequence[Cell], workers: int, on_result: Callable[[dict], None]) -> None:
    """A process pool of ``workers`` (spawned, one BLAS thread each); 1: in this process."""
    _jobs.run_local(cells, workers, on_result, run_cell, failed_cell)


def run_ray(
    cells: Sequence[Cell],
    workers: int | None,
    on_result: Callable[[dict], None],
    address: str | None = None,
) -> None:
    """One Ray task per cell (``num_cpus=1``) on a cluster at ``address`` or a local one.

    A local instance is started with ``workers`` CPUs and shut down at the end; a cluster
    is left running. Every node needs this package installed (and model files reachable).
    """
    _jobs.run_ray(cells, workers, on_result, address, run_cell, failed_cell)
