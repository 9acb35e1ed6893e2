"""Batches over a Ray cluster (optional extra ``caal[ray]``): the same chunk functions as the local process
pool, run as Ray tasks.

The batch's context (source, folders, settings) is put into Ray's object store once; each task labels one
chunk of frames and writes its outputs itself, so inputs and the output folder must be on storage every node
sees (a shared or network file system), at the same paths. Outputs are byte for byte those of a local run.

``address``: None starts a local Ray with ``workers`` CPUs; ``"auto"`` or ``"ray://HOST:10001"`` connects
to a running cluster (inside ``ray job submit``, ``"auto"`` is the job's own cluster).
"""

from __future__ import annotations

from typing import Callable, Iterator

from caal.errors import CaalError


def require_ray():
    try:
        import ray
    except ImportError as exc:
        raise CaalError("--executor ray needs the optional extra: pip install 'caal[ray]'") from exc
    return ray


def connect(address: str | None, workers: int):
    """Ray, initialised: connected to ``address``, or a local instance of ``workers`` CPUs."""
    ray = require_ray()
    if not ray.is_initialized():
        if address not in (None, "auto"):
            _check_reachable(address)
        try:
            if address is None:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, configure_logging=False)
            else:
                ray.init(address=address, log_to_driver=False, configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError, SystemExit) as exc:  # Ray exits when it gives up on a cluster
            if address == "auto":
                raise CaalError("--ray-address auto: no running Ray cluster found on this machine (start one with `ray start --head`, "
                                "or leave --ray-address out for a local Ray of --workers CPUs)") from exc
            raise CaalError(f"cannot start or reach Ray{' at ' + address if address else ''}: {str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__}") from exc
    return ray


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """CaalError unless ``[ray://]HOST:PORT`` accepts a connection (Ray itself retries for minutes, then exits)."""
    import socket

    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not port.isdigit():
        raise CaalError(f"--ray-address {address!r}: expected auto, HOST:PORT (the head's GCS, 6379) or ray://HOST:10001 (Ray Client)")
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise CaalError(f"cannot reach Ray at {address}: {exc.strerror or exc}") from exc


def _call(function: Callable, context: dict, chunk: list[str]):
    return function(context, chunk)


def run_chunks(function: Callable, context: dict, chunks: list[list[str]], workers: int, address: str | None) -> Iterator[tuple]:
    """``function(context, chunk)`` of every chunk as Ray tasks; results as they finish (not in order)."""
    ray = connect(address, workers)
    shared = ray.put(context)
    task = ray.remote(_call)
    pending = [task.remote(function, shared, chunk) for chunk in chunks]
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        yield ray.get(ready[0])
