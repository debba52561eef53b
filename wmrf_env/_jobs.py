"""Where jobs run: in this process, a local process pool, or Ray (the base layer's runner).

Every backend calls ``fn`` on each job and hands each result to ``on_result`` in the driver
as soon as it arrives (the driver writes it to disk); a job whose worker died becomes
``fail(job, message)``. ``wmrf bench`` runs its cells through it
(:mod:`wmrf_env.bench.backends`), ``wmrf sweep`` its training runs (:mod:`training.sweep`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any, Literal, get_args

Backend = Literal["local", "ray"]
BACKENDS: tuple[str, ...] = get_args(Backend)
_THREADS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _one_thread_env() -> dict[str, str]:
    """Each worker runs one cell at a time on one core: one BLAS thread per worker."""
    return {k: os.environ.get(k, "1") for k in _THREADS}


def run_local(
    cells: Sequence[Any],
    workers: int,
    on_result: Callable[[dict], None],
    fn: Callable[[Any], dict],
    fail: Callable[[Any, str], dict],
) -> None:
    """A process pool of ``workers`` (spawned, one BLAS thread each); 1: in this process."""
    if workers <= 1 or len(cells) <= 1:
        for c in cells:
            on_result(fn(c))
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    saved = {k: os.environ.get(k) for k in _THREADS}
    os.environ.update(_one_thread_env())  # inherited by the spawned workers
    try:
        with ProcessPoolExecutor(
            max_workers=min(workers, len(cells)), mp_context=mp.get_context("spawn")
        ) as pool:
            futs = {pool.submit(fn, c): c for c in cells}
            pending = set(futs)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    try:
                        res = f.result()
                    except Exception as e:  # noqa: BLE001 - e.g. a worker killed by the OS
                        res = fail(futs[f], f"{type(e).__name__}: {e}")
                    on_result(res)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _reachable(address: str, timeout: float = 15.0) -> None:
    """Fail within ``timeout`` s when a ``host:port`` address does not answer.

    ``ray.init`` waits for a plain GCS address without a bound; ``ray://`` addresses fail on
    their own within about 30 s, and ``auto`` is Ray's to resolve.
    """
    import socket

    target = address.removeprefix("ray://")
    if address == "auto" or ":" not in target:
        return
    host, _, port = target.rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except (OSError, ValueError) as e:
        raise RuntimeError(
            f"could not reach the Ray cluster at {address!r} within {timeout:.0f} s: {e}"
        ) from None


def run_ray(
    cells: Sequence[Any],
    workers: int | None,
    on_result: Callable[[dict], None],
    address: str | None,
    fn: Callable[[Any], dict],
    fail: Callable[[Any, str], dict],
    num_cpus: float = 1,
) -> None:
    """One Ray task per job (``num_cpus``) on a cluster at ``address`` or a local one.

    A local instance is started with ``workers`` CPUs and shut down at the end; a cluster
    is left running. Every node needs this package installed (and model files reachable).
    """
    try:
        import ray
    except ImportError:
        raise RuntimeError(
            "--backend ray needs Ray: pip install 'wmrf-env[ray]' (or pip install ray)"
        ) from None
    started = not ray.is_initialized()
    if started:
        kw: dict = dict(
            include_dashboard=False,
            log_to_driver=False,
            runtime_env={"env_vars": _one_thread_env()},
        )
        if address:
            _reachable(address)
            kw["address"] = address
        elif workers:
            kw["num_cpus"] = int(workers)
        try:
            ray.init(**kw)
        except Exception as e:  # noqa: BLE001 - ConnectionError, TimeoutError, RuntimeError...
            where = f"the Ray cluster at {address!r}" if address else "a local Ray instance"
            raise RuntimeError(f"could not start or reach {where}: {type(e).__name__}: {e}") from e
    try:
        task = ray.remote(num_cpus=num_cpus, max_retries=0)(fn)
        futs = {task.remote(c): c for c in cells}
        while futs:
            done, _ = ray.wait(list(futs), num_returns=1)
            for f in done:
                c = futs.pop(f)
                try:
                    res = ray.get(f)
                except Exception as e:  # noqa: BLE001 - a lost worker or node
                    res = fail(c, f"{type(e).__name__}: {e}")
                on_result(res)
    finally:
        if started:
            ray.shutdown()
