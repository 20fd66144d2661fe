"""The Ray engine of ``evaluate --engine ray``: closed-loop runs as Ray tasks.

``ray_batches(tasks)`` submits one Ray task per item (by default a call of
``pipeline.runs._run_task(args) -> RunResult``) and yields the finished results in batches of
``(task index, result)``, so the driver, the only DuckDB writer, can store each batch in one
transaction and an interrupted sweep keeps what finished. The order inside and across batches
is the order of completion; the index says which task a result belongs to.

Where Ray runs:

* ``address=None``: a local Ray started by the call with ``num_cpus=workers`` (no dashboard)
  and shut down when the generator finishes, fails or is closed;
* ``address="auto"`` or ``"ray://HOST:10001"`` / ``"HOST:6379"``: an existing cluster. Its
  nodes need socialav installed (the same version), and a recording folder in the tasks
  (``evaluate --record DIR``) must be a path that every node can write.
* a Ray already initialized in this process (a notebook, a test fixture) is used as it is and
  left running.

Ray is the optional extra ``socialav[ray]``. The calls set ``RAY_AUTH_MODE=disabled`` and
``RAY_USAGE_STATS_ENABLED=0`` unless the environment says otherwise.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from .errors import InputError
from .runs import RunResult, _run_task

T = TypeVar("T")
R = TypeVar("R")

DEFAULT_BATCH_INTERVAL_S = 5.0


def _apply(fn: Callable[[T], R], task: T) -> R:
    """What each Ray task runs (any picklable callable, builtins included)."""
    return fn(task)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise InputError("--engine ray needs Ray: pip install 'socialav[ray]'") from exc
    return ray


def ray_batches(tasks: Sequence[T], fn: Callable[[T], R] = _run_task,  # type: ignore[assignment]
                *, workers: int = 1, address: str | None = None, batch_size: int | None = None,
                batch_interval_s: float = DEFAULT_BATCH_INTERVAL_S,
                ) -> Iterator[list[tuple[int, R]]]:
    """Run ``fn(task)`` for every task as a Ray task (1 CPU each); yield lists of
    ``(index into tasks, result)`` as they finish: a batch as soon as ``batch_size`` (default
    ``workers``) more are done, or whatever finished within ``batch_interval_s``. ``fn`` and
    the tasks must be picklable. A task's exception is raised here (pending tasks are
    cancelled). Raises ``InputError`` when Ray is not installed or ``workers`` < 1."""
    if workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    if not tasks:
        return
    ray = _import_ray()
    os.environ.setdefault("RAY_AUTH_MODE", "disabled")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    started = False
    pending: list[Any] = []
    try:
        if not ray.is_initialized():
            if address is None:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                         logging_level=logging.ERROR)
            else:
                ray.init(address=address, log_to_driver=False, logging_level=logging.ERROR)
            started = True
        remote = ray.remote(num_cpus=1)(_apply)
        fn_ref = ray.put(fn)
        index = {}
        for i, task in enumerate(tasks):
            ref = remote.remote(fn_ref, task)
            index[ref] = i
            pending.append(ref)
        size = max(1, batch_size if batch_size is not None else workers)
        while pending:
            ready, pending = ray.wait(pending, num_returns=min(size, len(pending)),
                                      timeout=batch_interval_s)
            if ready:
                yield [(index[ref], value) for ref, value in zip(ready, ray.get(ready),
                                                                 strict=True)]
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def run_tasks_ray(tasks: Sequence[Any], *, workers: int = 1, address: str | None = None
                  ) -> list[RunResult]:
    """All of ``tasks`` (``runs._run_task`` arguments) through Ray, in the tasks' order."""
    results: list[RunResult | None] = [None] * len(tasks)
    for batch in ray_batches(tasks, _run_task, workers=workers, address=address):
        for i, result in batch:
            results[i] = result
    return [r for r in results if r is not None]
