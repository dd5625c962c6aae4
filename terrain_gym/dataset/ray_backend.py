"""Running generator episodes on a Ray cluster (the optional ``ray`` extra).

``ray.init()`` joins the cluster named by ``RAY_ADDRESS`` if set, else starts a local one with
``workers`` CPUs. The output folder must be reachable at the same path from every node (a
shared file system): workers write their episode's files there directly, atomically, exactly
as local workers do, so the output is byte-identical to the local backend's.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any, Callable, Iterable


def import_ray(purpose: str = "this") -> ModuleType:
    """``import ray`` for ``purpose`` (named in the errors), refusing a folder named ``ray`` on
    ``sys.path`` that imports as an empty namespace package (Ray's own session folder
    ``/tmp/ray``, for ``python -m`` started in ``/tmp``): it has no ``ray.init`` and failed later
    as "module 'ray' has no attribute 'is_initialized'"."""
    try:
        import ray
    except ImportError:
        raise RuntimeError(f"{purpose} needs Ray: pip install 'terrain-gym[ray]'") from None
    if not hasattr(ray, "init"):
        where = ", ".join(getattr(ray, "__path__", [])) or "?"
        raise RuntimeError(f"{purpose} needs Ray, and 'import ray' found the folder {where}, not the Ray package (a "
                           "folder named ray in the working directory, such as Ray's session folder /tmp/ray): run "
                           "from another folder, or install Ray: pip install 'terrain-gym[ray]'")
    return ray


def _initialized(initializer: Callable[[], None] | None, function: Callable[..., dict[str, Any]],
                 *job: Any) -> dict[str, Any]:
    """One Ray task: ``initializer()`` (a Ray worker runs many tasks, and a pool's initializer
    runs once a process; calling it each task is the same), then ``function(*job)``."""
    if initializer is not None:
        initializer()
    return function(*job)


def run_on_ray(function: Callable[..., dict[str, Any]], jobs: list[tuple[Any, ...]], workers: int,
               initializer: Callable[[], None] | None = None) -> Iterable[dict[str, Any]]:
    """Run ``function(*job)`` for every job as Ray tasks, ``initializer()`` first in each, as
    ``ProcessPoolExecutor``'s ``initializer`` runs in each worker; yield results as they finish."""
    ray = import_ray("--backend ray")
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    try:
        remote = ray.remote(num_cpus=1)(_initialized)
        pending = [remote.remote(initializer, function, *job) for job in jobs]
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                try:
                    yield ray.get(done[0])
                except ray.exceptions.RayTaskError as err:  # the task's own error (a full disk's errno too),
                    if isinstance(err.cause, Exception):  # not Ray's traceback of it
                        raise err.cause from None
                    raise
        finally:  # a failed or interrupted run stops the tasks not yet finished
            for ref in pending:
                ray.cancel(ref)
    finally:
        if started_here:
            ray.shutdown()
