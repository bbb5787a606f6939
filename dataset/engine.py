"""Running many independent rollouts: in-process, on a local process pool (default) or as Ray tasks.

Each task is a picklable argument for a module-level function; results come back in completion order
through ``on_result(index, result)``, so the caller can write them as they arrive. A tqdm bar on stderr
shows rollouts/s and the ETA (stdout stays free for ``--json``).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from typing import Any, TypeVar

from tqdm import tqdm

from forgerl.dataset.workers import bind_to_parent, sigint_ignored, stop_workers
from forgerl.errors import InputError

ENGINES = ("local", "ray")
"""``local``: ``concurrent.futures`` process pool (in-process for one worker); ``ray``: Ray tasks."""

T = TypeVar("T")


def check_workers(workers: int) -> None:
    """Workers must be between 1 and the machine's CPU count."""
    cpus = os.cpu_count() or 1
    if not 1 <= workers <= cpus:
        raise InputError(f"--workers must be between 1 and {cpus} (this machine's CPUs), got {workers}")


def check_engine(engine: str) -> None:
    """The engine must be one of ``ENGINES`` and, for Ray, installed."""
    if engine not in ENGINES:
        raise InputError(f"unknown engine {engine!r}; allowed: {', '.join(ENGINES)}")
    if engine == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise InputError("--engine ray needs the optional extra: pip install 'forgerl[ray]'") from None


def run_tasks(
    function: Callable[[T], Any],
    tasks: Sequence[T],
    on_result: Callable[[int, Any], None],
    *,
    workers: int = 1,
    engine: str = "local",
    description: str = "rollouts",
    progress: bool = True,
) -> None:
    """Run ``function`` on every task and hand each result to ``on_result`` as soon as it is done.

    :param function: a module-level (picklable) function of one task.
    :param tasks: the tasks, identified to ``on_result`` by their index.
    :param on_result: called in the parent process, in completion order.
    :param workers: parallel workers (1 … os.cpu_count()).
    :param engine: one of ``ENGINES``.
    :param description: label of the progress bar.
    :param progress: show the progress bar (off for ``--json`` runs).
    """
    check_workers(workers)
    check_engine(engine)
    bar = tqdm(
        total=len(tasks), unit=" rollouts", desc=description, file=sys.stderr, smoothing=0.1, disable=not progress
    )
    with bar:
        if engine == "ray":
            _run_ray(function, tasks, on_result, workers, bar)
        elif workers == 1 or len(tasks) <= 1:
            for index, task in enumerate(tasks):
                on_result(index, function(task))
                bar.update()
        else:
            # spawn: workers start clean (no inherited threads or solver state from the parent); they end
            # with the parent however it ends (``workers.bind_to_parent``).
            pool = ProcessPoolExecutor(
                max_workers=min(workers, len(tasks)),
                mp_context=get_context("spawn"),
                initializer=bind_to_parent,
                initargs=(os.getpid(),),
            )
            try:
                with sigint_ignored():  # the workers are spawned by the submits
                    pending = {pool.submit(function, task): i for i, task in enumerate(tasks)}
                while pending:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for future in done:
                        on_result(pending.pop(future), future.result())
                        bar.update()
            except BaseException:
                # An interrupt or an error: stop the running rollouts instead of waiting for them.
                stop_workers(pool)
                raise
            finally:
                # Drop the queued tasks instead of running them all first.
                pool.shutdown(wait=True, cancel_futures=True)


def _run_ray(
    function: Callable[[T], Any], tasks: Sequence[T], on_result: Callable[[int, Any], None], workers: int, bar: tqdm
) -> None:
    import ray

    started = not ray.is_initialized()
    if started and "RAY_ADDRESS" in os.environ:
        ray.init(log_to_driver=False)  # an existing cluster: its own size, --workers does not apply
    elif started:
        # A local instance of --workers CPUs, so Ray runs at most that many rollouts at once.
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    pending: dict[Any, int] = {}
    try:
        remote = ray.remote(num_cpus=1)(function)
        pending = {remote.remote(task): i for i, task in enumerate(tasks)}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                on_result(pending.pop(ref), ray.get(ref))
                bar.update()
    except BaseException:
        # An interrupt or an error: cancel the queued and running tasks (force: kill their workers), also on
        # a cluster that outlives this driver.
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()
