"""Where the cells of a sweep run: this process, a local process pool, or Dask (a LocalCluster or a
running scheduler). Each cell is the whole `hil run` of its configuration, so the results depend on
the configuration alone, never on the executor or the number of workers.

An executor yields (task number, outcome) as cells finish, in any order; a cell that raises becomes
an outcome with its error, and the others go on.
"""
from __future__ import annotations

import os
import socket
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from foundation.errors import UsageError
from foundation.config import Config

Task = tuple[Config, str]  # a cell's configuration and the scenario's name


@dataclass
class Outcome:
    """What one cell returned: the metrics of `hil run --json`, or the error that stopped it."""

    metrics: dict[str, Any] | None
    error: str | None
    worker: str


def run_cell(cfg: Config, name: str) -> Outcome:
    """One full `hil run` (the code of `flexsort hil run --json`) on a worker."""
    from hil.harness import run
    from hil.metrics import metrics

    worker = f"{socket.gethostname()}:{os.getpid()}"
    try:
        return Outcome(metrics(run(cfg, name, progress=False)), None, worker)
    except Exception as e:  # noqa: BLE001  (a failed cell is reported; the sweep goes on)
        return Outcome(None, f"{type(e).__name__}: {e}".splitlines()[0], worker)


@dataclass(frozen=True)
class ExecutorSpec:
    """`local`, `local:N`, `dask-local[:N]` or `dask://HOST:PORT`."""

    kind: str  # "local" | "dask-local" | "dask"
    workers: int  # 1 for local: this process
    address: str = ""

    def __str__(self) -> str:
        if self.kind == "dask":
            return f"dask://{self.address}"
        return self.kind if self.kind == "local" and self.workers == 1 else f"{self.kind}:{self.workers}"


def parse_executor(text: str) -> ExecutorSpec:
    bad = UsageError(f"hil sweep: --executor {text!r}: expected local[:N], dask-local[:N] or dask://HOST:PORT")
    if text.startswith("dask://"):
        host, _, port = text[len("dask://"):].rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise bad
        return ExecutorSpec("dask", 0, f"{host}:{port}")
    kind, _, n = text.partition(":")
    if kind not in ("local", "dask-local"):
        raise bad
    if not n:
        return ExecutorSpec(kind, 1 if kind == "local" else (os.cpu_count() or 1))
    if not n.isdigit() or int(n) < 1:
        raise UsageError(f"hil sweep: --executor {text!r}: N must be an integer >= 1")
    return ExecutorSpec(kind, int(n))


class Executor:
    """An executor ready to take cells: `run` yields (task number, outcome) as each finishes."""

    def __init__(self, spec: ExecutorSpec) -> None:
        self.spec = spec
        self._client: Any = None
        self._cluster: Any = None
        if spec.kind in ("dask", "dask-local"):
            self._connect()

    def _connect(self) -> None:
        """Start the LocalCluster or reach the scheduler now, so a wrong address fails before any work."""
        spec = self.spec
        try:
            import logging

            from distributed import Client, LocalCluster
        except ImportError:
            raise UsageError(f"hil sweep: --executor {spec}: dask.distributed is not installed "
                             "(pip install 'flexsort[dask]')") from None
        if spec.kind == "dask-local":
            self._cluster = LocalCluster(n_workers=spec.workers, threads_per_worker=1, processes=True,
                                         dashboard_address=None, silence_logs=logging.ERROR)
            self._client = Client(self._cluster)
            return
        try:
            self._client = Client(f"tcp://{spec.address}", timeout="10s")
        except (OSError, TimeoutError) as e:
            raise UsageError(f"hil sweep: --executor {spec}: no Dask scheduler answers there ({e})") from None

    def run(self, tasks: Sequence[Task]) -> Iterator[tuple[int, Outcome]]:
        """Run every task; yield (its number, its outcome) as each finishes."""
        if not tasks:
            return
        if self._client is not None:
            yield from _dask(self._client, tasks)
        elif self.spec.workers == 1:
            for i, (cfg, name) in enumerate(tasks):
                yield i, run_cell(cfg, name)
        else:
            yield from _pool(self.spec.workers, tasks)

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _pool(workers: int, tasks: Sequence[Task]) -> Iterator[tuple[int, Outcome]]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    # spawn: a clean interpreter per worker (no forked threads of tqdm or matplotlib)
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(run_cell, cfg, name): i for i, (cfg, name) in enumerate(tasks)}
        try:
            for f in as_completed(futures):
                try:
                    yield futures[f], f.result()
                except BrokenProcessPool as e:
                    yield futures[f], Outcome(None, f"the worker process died: {e}", "local pool")
        finally:
            for f in futures:
                f.cancel()


def _dask(client: Any, tasks: Sequence[Task]) -> Iterator[tuple[int, Outcome]]:
    from distributed import as_completed

    futures = {client.submit(run_cell, cfg, name, pure=False): i for i, (cfg, name) in enumerate(tasks)}
    try:
        for f in as_completed(futures):
            try:
                yield futures[f], f.result()
            except Exception as e:  # noqa: BLE001  (a lost worker, a task Dask gave up on)
                yield futures[f], Outcome(None, f"{type(e).__name__}: {e}".splitlines()[0], "dask")
    finally:
        client.cancel(list(futures))
