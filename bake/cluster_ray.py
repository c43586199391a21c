"""Ray for ``lightslab bake --workers N`` / ``--ray ADDRESS`` (optional: ``lightslab[ray]``).

``RayPool`` starts a local Ray cluster of N one-CPU workers (``--workers``) or joins a running
one (``--ray``, e.g. a head started with ``ray start --head``), runs one task per group of
objects (``cluster_task.bake_group``) and stops the local cluster, or leaves the joined one, on
success, on error and on Ctrl-C. A task whose worker dies is run again (``MAX_RETRIES``); an
error raised by the bake itself is not retried and reaches the driver as it was raised.

On a cluster of several machines the scene, its meshes and the bundle's folder must be at the
same paths on every node (a shared file system): workers read the meshes and write their
objects' containers themselves.

A local cluster's processes inherit ``LP_NUM_THREADS`` (``local_environment``, unless the user
set it; the driver's environment is restored once they are started): Mesa's llvmpipe otherwise
gives every worker a rasterizer thread per core, so N workers oversubscribe the cores N times
over, and the extra threads cost more CPU than they save (the asset scene baked in one process
on 2 cores: 72 CPU seconds with one thread, 78 with two). Each worker gets ``cores // N``
threads, at least one. The pixels are the same: the threads split the framebuffer into tiles,
each rasterized alike. GPU drivers ignore the variable.

Stopping a local cluster ends its autoscaler monitor first (``_end_monitor``): ``ray.shutdown``
stops the processes one by one, the monitor after the GCS, and the monitor's SIGTERM handler
then waits for the stopped GCS until ``ray.shutdown`` kills it a second later. A local cluster
never autoscales; nothing is lost.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import subprocess
from collections.abc import Callable, Iterable, Iterator

from lightslab.bake.cluster_task import bake_group
from lightslab.core.errors import LightslabError

INSTALL_HINT = "pip install 'lightslab[ray]'"
MAX_RETRIES = 3
"""Runs of a task whose worker process dies (killed, out of memory) before the bake fails."""
CONNECT_SECONDS = 5.0
"""How long ``--ray`` waits for the head's port to answer."""
OBJECT_STORE_BYTES = 100 * 2**20
"""Object store of a local cluster: tasks return only manifest entries, a few kB."""


def local_environment(workers: int, cores: int | None = None) -> dict[str, str]:
    """What a local cluster of ``workers`` adds to its environment (module doc)."""
    if "LP_NUM_THREADS" in os.environ:
        return {}
    threads = max(1, (cores or os.cpu_count() or 1) // max(1, workers))
    return {"LP_NUM_THREADS": str(threads)}


@contextlib.contextmanager
def _environment(extra: dict[str, str]) -> Iterator[None]:
    """``os.environ`` with ``extra`` added while the cluster's processes start."""
    os.environ.update(extra)
    try:
        yield
    finally:
        for k in extra:
            os.environ.pop(k, None)


def _end_monitor(ray) -> None:
    """Kill the autoscaler monitor of the local cluster (module doc); no-op where this Ray
    keeps its processes elsewhere (``ray.shutdown`` then stops it as usual)."""
    try:
        infos = ray._private.worker._global_node.all_processes.get("monitor", [])
    except AttributeError:
        return
    for info in infos:
        with contextlib.suppress(OSError, subprocess.TimeoutExpired):
            info.process.kill()
            info.process.wait(timeout=1)


def import_ray():
    """The ``ray`` module, or a LightslabError saying how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise LightslabError(
            f"--workers and --ray bake on a Ray cluster, and Ray is not installed ({exc}): {INSTALL_HINT}"
        ) from None
    return ray


def _check_reachable(address: str) -> None:
    """Refuse a ``host:port`` that nothing listens on at once (Ray would wait a minute)."""
    host, sep, port = address.rpartition(":")
    if "://" in address or not sep or not port.isdigit():
        return  # "auto", a Ray client address: Ray resolves and reports those itself
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=CONNECT_SECONDS).close()
    except OSError as exc:
        raise LightslabError(
            f"--ray {address}: no Ray cluster answers there ({exc}); start one with "
            f"`ray start --head --port={port}` and give the address it prints"
        ) from None


class RayPool:
    """A Ray cluster for one bake: ``with RayPool(workers=2) as pool: pool.run(...)``."""

    in_process = False
    """Tasks run on workers: started longest first, each line names its worker."""

    def __init__(self, *, workers: int | None = None, address: str | None = None) -> None:
        if (workers is None) == (address is None):
            raise LightslabError("give either --workers N or --ray ADDRESS")
        self.workers = workers
        self.address = address
        self.ray = import_ray()
        self._remote = None
        self.cpus = 0

    @property
    def local(self) -> bool:
        return self.address is None

    def __enter__(self) -> RayPool:
        ray = self.ray
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        common = {"log_to_driver": False, "logging_level": logging.WARNING}
        try:
            if self.local:
                with _environment(local_environment(self.workers)):
                    ray.init(
                        address="local",
                        num_cpus=self.workers,
                        num_gpus=0,
                        object_store_memory=OBJECT_STORE_BYTES,
                        include_dashboard=False,
                        # The workers bake for the command in the foreground: Ray's default
                        # niceness (15) would give them less CPU than the one-process bake gets.
                        _system_config={"worker_niceness": 0},
                        **common,
                    )
            else:
                _check_reachable(self.address)
                ray.init(address=self.address, **common)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            ray.shutdown()
            where = f"the Ray cluster at {self.address}" if self.address else "a local Ray cluster"
            raise LightslabError(f"cannot start or join {where}: {exc}") from None
        except BaseException:  # Ctrl-C while it starts: stop what was started
            ray.shutdown()
            raise
        try:
            resources = ray.cluster_resources()
            self.cpus = int(resources.get("CPU", 0))
            gpus = float(resources.get("GPU", 0))
            if self.cpus < 1:
                raise LightslabError(f"the Ray cluster at {self.address} has no CPUs for bake tasks")
            options = {"num_cpus": 1, "max_retries": MAX_RETRIES, "retry_exceptions": False}
            if gpus > 0:  # GPU nodes: each task gets a GPU for its GL context
                options["num_gpus"] = 1
            self._remote = ray.remote(**options)(bake_group)
        except BaseException:
            ray.shutdown()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self.local:
            _end_monitor(self.ray)
        self.ray.shutdown()

    def run(self, calls: Iterable[dict], on_done: Callable[[int, dict], None]) -> None:
        """Submit one task per keyword dict of ``bake_group`` and call ``on_done(index,
        result)`` as each finishes (in completion order). The first failure cancels the rest."""
        ray = self.ray
        calls_list = list(calls)
        pending = {self._remote.remote(**kw): i for i, kw in enumerate(calls_list)}
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    i = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:
                        cause = exc.cause
                        if isinstance(cause, LightslabError):
                            raise cause from None
                        raise
                    except ray.exceptions.RayError as exc:  # workers lost more often than retried
                        names = ", ".join(calls_list[i]["names"])
                        raise LightslabError(
                            f"baking {names} failed on the Ray cluster after {MAX_RETRIES} retries: {exc}"
                        ) from None
                    on_done(i, result)
        finally:
            for ref in pending:
                try:
                    ray.cancel(ref, force=True)
                except Exception:  # best effort: the cluster may be gone already
                    pass
