"""Where the per-video work runs: in this process, or as Ray tasks (a local runtime or a cluster).

Ray is imported here only, when a :class:`RayExecutor` is built. Its local runtime is started
with ``address="local"`` (a new runtime on this machine's cores even when another one is
running; ``ray.init()`` with no address would attach to that one), registered as 127.0.0.1,
without the dashboard and with usage statistics off (nothing is reported anywhere). With
an address the driver joins that cluster (``ray start --head`` on a lab server) and every node
must have this project installed and see the videos and the output folder under the same paths.

A task whose worker process dies (killed, out of memory, node lost) is retried by Ray up to
``max_retries`` times (Ray's own mechanism, ``@ray.remote(max_retries=...)``); an exception the
function raises is not retried and comes back as the item's error.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

from dino_explorer.companion.errors import UserError

log = logging.getLogger(__name__)

Outcome = tuple[int, Any, BaseException | None]  # (item's position, value, error)


class Executor(Protocol):
    name: str
    workers: int

    def map_unordered(self, fn: Callable[..., Any], items: Sequence[Any], *args: Any) -> Iterator[Outcome]:
        """``fn(item, *args)`` for every item, yielded as each finishes."""
        ...

    def close(self) -> None: ...


class SerialExecutor:
    """Everything in this process, one item after the other (the default of ``bench``)."""

    name = "serial"
    workers = 1

    def map_unordered(self, fn: Callable[..., Any], items: Sequence[Any], *args: Any) -> Iterator[Outcome]:
        for i, item in enumerate(items):
            yield i, fn(item, *args), None

    def close(self) -> None:
        pass


class RayExecutor:
    """One Ray task per item (1 CPU each)."""

    name = "ray"

    def __init__(
        self,
        address: str | None = None,
        num_cpus: int | None = None,
        max_retries: int = 3,
        object_store_mb: int | None = 256,
    ) -> None:
        if num_cpus is not None and num_cpus < 1:
            raise UserError(f"--workers must be >= 1, got {num_cpus}")
        if max_retries < 0:
            raise UserError(f"max_retries must be >= 0, got {max_retries}")
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # before ray is imported
        try:
            import ray
        except ModuleNotFoundError:
            raise UserError("Ray is not installed: pip install -e '.[archive]'") from None
        self._ray = ray
        self.max_retries = max_retries
        kwargs: dict[str, Any] = {"include_dashboard": False, "configure_logging": False, "log_to_driver": True}
        if address is None:
            kwargs |= {"address": "local", "num_cpus": num_cpus or os.cpu_count() or 1, "_node_ip_address": "127.0.0.1"}
            if object_store_mb is not None:
                kwargs["object_store_memory"] = object_store_mb * 1024 * 1024
        else:
            kwargs["address"] = address
        # Ray gives a new node's raylet 30 s to register (fixed in ray/_private/node.py): on an
        # overloaded machine a local start can miss it once and make it on a second try
        for attempt in (1, 2):
            try:
                ray.init(**kwargs)
                break
            except Exception as exc:  # ray.init raises a bare Exception for that timeout
                ray.shutdown()
                what = f"join {address}" if address else "start a local runtime"
                if address is not None or attempt == 2:
                    raise UserError(f"Ray: cannot {what}: {exc}") from None
                log.warning("Ray: could not %s (%s); trying once more", what, exc)
        resources = ray.cluster_resources()
        self.workers = max(1, int(resources.get("CPU", 1)))
        if address is not None and num_cpus is not None:
            self.workers = min(self.workers, num_cpus)
        log.info("ray: %s, %d CPU(s) on %d node(s)", address or "local runtime", self.workers, len(ray.nodes()))

    def map_unordered(self, fn: Callable[..., Any], items: Sequence[Any], *args: Any) -> Iterator[Outcome]:
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=self.max_retries)(fn)
        shared = [ray.put(a) for a in args]
        pending = {remote.remote(item, *shared): i for i, item in enumerate(items)}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                i = pending.pop(ref)
                try:
                    yield i, ray.get(ref), None
                except ray.exceptions.RayTaskError as exc:  # fn raised: its own exception type
                    yield i, None, exc.as_instanceof_cause()
                except ray.exceptions.RayError as exc:  # the worker died past max_retries, node lost, ...
                    yield i, None, exc

    def close(self) -> None:
        self._ray.shutdown()


EXECUTORS: dict[str, Callable[..., Executor]] = {"serial": SerialExecutor, "ray": RayExecutor}


def build_executor(name: str, address: str | None = None, workers: int | None = None) -> Executor:
    if name not in EXECUTORS:
        raise UserError(f"executor {name!r}: valid are {', '.join(EXECUTORS)}")
    if name == "serial":
        if address is not None:
            raise UserError("--ray needs the ray executor")
        return SerialExecutor()
    return RayExecutor(address, workers)
