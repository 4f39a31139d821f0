"""Where the protocol's runs execute: one after the other, in ``jobs`` local processes (joblib's loky), or on a
Dask distributed cluster (``scheduler``). The runs are independent and each is seeded by its number, and every
worker keeps the parent's thread count, so for a fixed seed local processes give the serial run's results, and a
Dask worker the same answers, with a net's probabilities within :data:`DASK_PROBABILITY_BOUND` of them (docs/models.md,
"Processes and clusters": what differs in a Dask worker, and what was ruled out).

    with Runner(jobs=2) as runner:                   # or Runner(scheduler="tcp://host:8786")
        for record in runner.map(fit_and_score, tasks):  # in task order, as each finishes
            ...
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator

from ..errors import DeepterraError

#: How far a net's class probabilities from a Dask worker may lie from the serial run's (what was measured: the
#: docs/models.md, "Processes and clusters"); tested against a two-worker ``LocalCluster``.
DASK_PROBABILITY_BOUND = 1e-5


def _in_worker(fn: Callable, task, threads: int):
    """Run ``fn(task)`` with the parent's thread count for torch and the BLAS/OpenMP pools."""
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(threads)
    with threadpool_limits(threads):
        return fn(task)


class Runner:
    """Executes independent runs; a context manager (a cluster client is closed on exit)."""

    def __init__(self, jobs: int = 1, scheduler: str | None = None):
        if not isinstance(jobs, int) or jobs < 1:
            raise DeepterraError(f"jobs {jobs}: expected a whole number of processes, 1 or more", parameter="jobs")
        self.jobs, self.scheduler, self._client = jobs, scheduler, None

    @property
    def serial(self) -> bool:
        return self.jobs == 1 and self.scheduler is None

    def __enter__(self) -> Runner:
        if self.scheduler is not None:
            try:
                from dask.distributed import Client
            except ImportError:
                raise DeepterraError(
                    "scheduler: needs Dask's distributed scheduler (pip install 'dask[distributed]')",
                    parameter="scheduler",
                ) from None
            try:
                self._client = Client(self.scheduler, timeout="10s", set_as_default=False)
            except (OSError, TimeoutError, ValueError) as exc:
                raise DeepterraError(
                    f"scheduler {self.scheduler}: cannot reach the Dask scheduler ({exc})", parameter="scheduler"
                ) from None
        return self

    def __exit__(self, *exc) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def map(self, fn: Callable, tasks: Iterable) -> Iterator:
        """``fn(task)`` for each task, yielded in task order."""
        tasks = list(tasks)
        if self.serial or not tasks:
            yield from map(fn, tasks)
            return
        if self.scheduler is not None and self._client is None:
            raise RuntimeError("Runner(scheduler=...) is used inside a 'with' block, which connects to the cluster")
        import torch

        threads = torch.get_num_threads()
        if self._client is not None:
            futures = self._client.map(_in_worker, [fn] * len(tasks), tasks, [threads] * len(tasks), pure=False)
            for future in futures:
                yield future.result()
            return
        from joblib import Parallel, delayed

        parallel = Parallel(n_jobs=min(self.jobs, len(tasks)), backend="loky", return_as="generator")
        yield from parallel(delayed(_in_worker)(fn, task, threads) for task in tasks)


SERIAL = Runner()
