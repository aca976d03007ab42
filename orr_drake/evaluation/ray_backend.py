"""Episodes of ``orr-nav evaluate`` on a Ray cluster (``--backend ray [--address ADDR]``).

Each episode is one Ray task running ``harness.run_one``, exactly what a local worker
process runs, so the rows are the same bit for bit wherever they ran, provided every
worker's float kernels agree with the driver's (``provenance.numerics_fingerprint``): a task
returns its worker's fingerprint with its row, and a row from a worker that differs stops
the run with a one-line error instead of mixing two machines' numerics.

Ray is an optional extra (``pip install -e ".[ray]"``). Without ``--address`` a local Ray
is started with ``workers`` CPUs and shut down afterwards; with one, the run joins that
cluster (``ray start --head`` on one machine, ``ray start --address HEAD:6379`` on the
others) and every node needs this package, and any policy file named on the command
line, at the same path (a shared checkout, or the same install everywhere).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from orr_drake.errors import OrrError


def _ray():
    try:
        import ray
    except ImportError:
        raise OrrError("--backend ray: Ray is not installed; install the extra with "
                       "pip install -e \".[ray]\" (or pip install ray)") from None
    return ray


def _first_line(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ""
    return text[:120]


def _episode(task: tuple, overrides: dict[str, Any] | None, run_one: Callable[..., dict],
             init: Callable[..., None]) -> tuple[dict[str, Any], str]:
    """One episode in a Ray worker: its row and the worker's numerics fingerprint."""
    from orr_drake.provenance import numerics_fingerprint

    init(in_worker=False)  # Ray owns the worker's signals
    return run_one(*task, overrides), numerics_fingerprint()


def run_on_ray(tasks: list[tuple], overrides: dict[str, Any] | None, finished: Callable[[dict], None],
               stopped: Callable[[], bool], workers: int, address: str | None, fingerprint: str,
               run_one: Callable[..., dict], init: Callable[..., None]) -> int:
    """Run ``tasks`` as Ray tasks (``run_one(*task, overrides)`` after ``init`` in each, the
    harness's own functions, passed by reference), calling ``finished(row)`` for each as it completes, until
    all are done or ``stopped()``; returns the cluster's CPU count. Tasks still running at a
    stop are cancelled (their episodes are lost, like a local worker's)."""
    import signal

    ray = _ray()
    started = not ray.is_initialized()
    if started:
        ours = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            if address:
                ray.init(address=address, log_to_driver=False, include_dashboard=False)
            else:
                ray.init(num_cpus=workers, log_to_driver=False, include_dashboard=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise OrrError(f"--address: cannot connect to a Ray cluster at {address!r:.80} "
                           f"({type(exc).__name__}: {_first_line(exc)})") from None
        for sig, handler in ours.items():  # Ray's init may install its own; the caller's decide
            signal.signal(sig, handler)
    try:
        cpus = int(ray.cluster_resources().get("CPU", 0))
        remote = ray.remote(num_cpus=1, max_retries=0)(_episode)
        pending = [remote.remote(t, overrides, run_one, init) for t in tasks]
        while pending and not stopped():
            done, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            for ref in done:
                row, theirs = ray.get(ref)
                if theirs != fingerprint:
                    raise OrrError(f"--backend ray: a worker computes with other float kernels (numerics "
                                   f"fingerprint {theirs}, this machine {fingerprint}); its rows would not "
                                   f"match: run on nodes of one CPU kind")
                finished(row)
        for ref in pending:
            ray.cancel(ref, force=True)
        return cpus
    finally:
        if started:
            ray.shutdown()
