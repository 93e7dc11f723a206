"""Where independent evaluations run: this process, a local process pool, or a Dask
cluster.

``hpfc calibrate``, ``hpfc reproduce --jobs``, ``tools/contact_stiffness_sweep.py`` and
``tools/inertia_sweep.py`` hand their runs to an :class:`Engine`, so a sweep too big for
one PC runs on a cluster unchanged: ``--cluster tcp://HOST:8786`` (the scheduler of an
existing ``dask.distributed`` cluster). Each run is a plain function of picklable
arguments that builds its own plant, bus and controller and is seeded: where it runs
changes nothing but the wall time.

Why Dask distributed rather than Ray: it is pure Python and installs in seconds with no
daemon of its own, a ``LocalCluster`` of processes starts in about a second on loopback
(what the tests start), its futures mirror ``concurrent.futures``, and a run here is a
coarse task (0.3-20 s of CPU) that needs none of Ray's actors or object store. The workers
need the same hpfc-hil install and config files as this process (the tasks carry their
configs, not the code).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import logging
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

log = logging.getLogger(__name__)

#: how long a scheduler may take to answer before the cluster counts as unreachable [s]
CONNECT_TIMEOUT = 10.0


class EngineError(RuntimeError):
    """The engine cannot run the tasks: an unreachable cluster, or one with no workers."""


def default_jobs() -> int:
    """The CPUs this process may run on (its affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def jobs_argument(text: str) -> int:
    """argparse ``type=`` of a tool's ``--jobs``: a whole number >= 1."""
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"--jobs = {text!r}; accepted: a whole number >= 1")
    return v


def add_engine_arguments(ap: argparse.ArgumentParser) -> None:
    """A sweep tool's ``--jobs`` and ``--cluster`` (:class:`EngineSpec`'s two fields)."""
    ap.add_argument(
        "--jobs",
        type=jobs_argument,
        default=None,
        help="runs at once, each in a process of its own (default: the CPUs this process may use)",
    )
    ap.add_argument(
        "--cluster", default=None, help="a Dask scheduler's address (tcp://HOST:8786): the runs go there"
    )


@dataclass(frozen=True)
class EngineSpec:
    """What ``--jobs`` and ``--cluster`` ask for: ``jobs`` local worker processes (1: in
    this process; None: one per CPU), or the Dask scheduler at ``cluster``."""

    jobs: int | None = None
    cluster: str | None = None

    def describe(self) -> str:
        if self.cluster:
            return f"Dask cluster at {self.cluster}"
        n = self.jobs or default_jobs()
        return "this process" if n == 1 else f"{n} local worker processes"


class Engine:
    """Runs ``fn(*args)`` for many argument tuples and hands back the results as they
    finish. A context manager: leaving it stops the local workers (or closes the client;
    the cluster stays)."""

    def __init__(self, spec: EngineSpec = EngineSpec()):
        self.spec = spec
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        self._client: Any = None
        if spec.cluster:
            self._client = _connect(spec.cluster)
            self.workers = max(1, _worker_threads(self._client))
        else:
            self.workers = spec.jobs or default_jobs()

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._client is not None:
            self._client.close()
            self._client = None

    def _local_pool(self) -> concurrent.futures.ProcessPoolExecutor:
        if self._pool is None:
            # forkserver: the workers start from a clean process, not a copy of this one
            # with its threads (a progress bar, a sampler's storage) and PyBullet clients
            ctx = multiprocessing.get_context(
                "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
            )
            self._pool = concurrent.futures.ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx)
        return self._pool

    def run(self, fn: Callable[..., Any], tasks: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        """``(i, fn(*tasks[i]))`` for each task, in the order they finish. A task's
        exception is raised here (the tasks not yet started are dropped)."""
        if not tasks:
            return iter(())
        if self._client is not None:
            return self._run_dask(fn, tasks)
        if self.workers == 1 or len(tasks) == 1:
            return ((i, fn(*t)) for i, t in enumerate(tasks))
        return self._run_pool(fn, tasks)

    def map(
        self, fn: Callable[..., Any], tasks: Sequence[tuple], done: Callable[[int, Any], None] | None = None
    ) -> list:
        """The results of :meth:`run` in the order of ``tasks``; ``done(i, result)`` as
        each finishes."""
        out: list[Any] = [None] * len(tasks)
        for i, r in self.run(fn, tasks):
            out[i] = r
            if done is not None:
                done(i, r)
        return out

    def _run_pool(self, fn: Callable[..., Any], tasks: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        pool = self._local_pool()
        futures = {pool.submit(fn, *t): i for i, t in enumerate(tasks)}
        try:
            for fut in concurrent.futures.as_completed(futures):
                yield futures[fut], fut.result()
        except BrokenProcessPool as e:  # a worker died (killed, out of memory)
            self._pool = None
            raise EngineError(f"a local worker process died ({e}); nothing of this batch is kept") from None
        finally:
            for fut in futures:
                fut.cancel()

    def _run_dask(self, fn: Callable[..., Any], tasks: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        from distributed import as_completed  # noqa: PLC0415 - only with --cluster

        futures = [self._client.submit(fn, *t, pure=False) for t in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        from distributed import KilledWorker  # noqa: PLC0415

        try:
            for fut in as_completed(futures):
                yield index[fut.key], fut.result()
        except (OSError, KilledWorker) as e:  # the scheduler went away, or workers kept dying
            raise EngineError(f"cluster {self.spec.cluster}: lost ({type(e).__name__}: {e})") from None
        finally:
            self._client.cancel([f for f in futures if not f.done()])


def _connect(address: str) -> Any:
    """A Dask client of the scheduler at ``address``; EngineError when there is none."""
    try:
        from distributed import Client  # noqa: PLC0415
    except ImportError:
        raise EngineError("--cluster needs Dask distributed: pip install 'hpfc-hil[cluster]'") from None
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT, set_as_default=True)
    except (OSError, TimeoutError, ValueError) as e:
        raise EngineError(
            f"cluster {address}: unreachable ({e.__class__.__name__}: {e}); "
            "give the scheduler's address, e.g. tcp://127.0.0.1:8786"
        ) from None
    try:
        if _worker_threads(client) == 0:
            client.wait_for_workers(1, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError) as e:
        client.close()
        raise EngineError(f"cluster {address}: no workers ({e})") from None
    log.info("cluster %s: %d worker threads", address, _worker_threads(client))
    return client


def _worker_threads(client: Any) -> int:
    return sum(client.nthreads().values())
