"""The Dask cluster that the sweeps and the experiment campaigns run their jobs on.

:func:`dask_client` gives a ``dask.distributed`` client either on an existing scheduler (``--scheduler ADDRESS``,
e.g. ``tcp://host:8786``; its workers need robotherd installed, no shared file system) or on a ``LocalCluster``
on the loopback interface with single-threaded worker processes (the compiled kernels hold the GIL, so threads
would not help). Worker processes are spawned, so a job's function must live in a library module: a function of
``__main__`` is pickled by reference to a module the workers do not have.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["SCHEDULER_TIMEOUT", "check_scheduler", "dask_client", "default_workers", "scheduler_address"]

SCHEDULER_TIMEOUT = 10.0
"""Seconds to wait for a ``--scheduler`` to answer."""


def default_workers() -> int:
    """One worker per CPU this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def scheduler_address(text: str) -> str:
    """A ``--scheduler`` address as ``tcp://HOST:PORT`` (``HOST:PORT`` means TCP); ``ValueError`` for anything else.

    Only plain TCP is taken: ``tls://`` needs certificates and ``ucx://`` a UCX build that robotherd does not set up,
    so they are refused here rather than failing inside Dask."""
    scheme, _, rest = text.rpartition("://")
    if scheme and scheme != "tcp":
        raise ValueError(f"{text!r}: the scheme {scheme}:// is not supported; give tcp://HOST:PORT")
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{text!r} is not HOST:PORT or tcp://HOST:PORT (e.g. tcp://127.0.0.1:8786)")
    return f"tcp://{rest}"


def check_scheduler(address: str, timeout: float = SCHEDULER_TIMEOUT) -> None:
    """Raise ``ValueError`` unless a Dask scheduler answers at ``address`` within ``timeout`` seconds, the connection
    and Dask's handshake included (a server that accepts TCP and never speaks Dask, or speaks HTTP, is refused in
    ``timeout`` instead of hanging the client; a refused connection, at once)."""
    import asyncio  # with the optional Dask cluster only: the commands that import this module start without it

    from distributed.comm import connect  # the optional Dask cluster

    async def identity():
        host, _, port = address.removeprefix("tcp://").rpartition(":")
        # A port nobody listens on is refused at once; Dask's connect would retry it for the whole timeout.
        _, writer = await asyncio.open_connection(host.strip("[]"), int(port))
        writer.close()
        await writer.wait_closed()
        comm = await connect(address, timeout=timeout)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    try:
        reply = asyncio.run(asyncio.wait_for(identity(), timeout))
    except ConnectionRefusedError:
        raise ValueError(f"no Dask scheduler answers at {address!r} (the connection is refused: nothing listens "
                         f"there)") from None
    except Exception as error:  # noqa: BLE001 - whatever the other end did, the address is not a scheduler
        kind = "no answer" if isinstance(error, TimeoutError) else f"{type(error).__name__}: {error}"
        raise ValueError(f"no Dask scheduler answers at {address!r} within {timeout:g} s ({kind})") from None
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        raise ValueError(f"{address!r} answers, but not as a Dask scheduler ({str(reply)[:60]!r})")


def dask_setup(worker) -> None:
    """Dask's preload hook, run in each local worker process as it starts: SIGINT is ignored there, so that a
    Ctrl-C at the terminal (sent to the whole process group) stops the command, which closes the cluster, instead
    of printing a ``KeyboardInterrupt`` traceback from every worker."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[object]:
    """``with dask_client(scheduler, workers) as client:`` a ``distributed.Client`` on the scheduler at
    ``scheduler``, or (None) on a LocalCluster of ``workers`` single-threaded worker processes (default
    :func:`default_workers`), closed at the end.

    Raises:
        ValueError: the scheduler does not answer within :data:`SCHEDULER_TIMEOUT` or its address is not one
            (one line, naming it).
    """
    import logging

    from distributed import Client, LocalCluster  # the optional Dask cluster: only the commands that run jobs

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None, silence_logs=logging.ERROR,
                               preload=[__name__])  # dask_setup
    try:
        if cluster is None:
            check_scheduler(scheduler)
            try:
                client = Client(scheduler, timeout=SCHEDULER_TIMEOUT)
            except (OSError, TimeoutError, ValueError) as error:
                raise ValueError(f"cannot reach the Dask scheduler at {scheduler!r} "
                                 f"({type(error).__name__}: {error})") from None
        else:
            client = Client(cluster)
        with client:
            yield client
    finally:
        if cluster is not None:
            cluster.close()
