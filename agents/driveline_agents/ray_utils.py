"""Running independent pieces of work on Ray (extra ``[ray]``): the benchmark's cells as Ray tasks,
the training sweeps through Ray Tune.

``address="local"`` starts a Ray cluster on this machine for the run (and stops it afterwards);
any other value is passed to ``ray.init`` (``auto`` for the cluster this machine belongs to,
``ray://HEAD:10001`` for a remote one through Ray Client). Results come back in submission
order, so a Ray run's output equals the serial run's for the same seeds.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any


def _ray() -> Any:
    try:
        import ray
    except ImportError:  # pragma: no cover - depends on the installed extras
        raise SystemExit('--ray needs Ray: pip install "driveline_agents[ray]"') from None
    return ray


# What ray.init raises when a local process misses one of its fixed startup waits (30 s for the
# raylet to register, 30 s for the GCS server's port file), which a loaded 2-core machine can.
_STARTUP_TIMEOUTS = ("timed out during startup", "Timed out waiting for file")
# Attempts in all, and the pause before each retry [s]: in CI the raylet once missed its wait
# twice in a row, right after another test's cluster had stopped.
_ATTEMPTS = 3
_PAUSE = 5.0


def init(**kwargs: Any) -> None:
    """``ray.init(**kwargs)``, tried again (up to ``_ATTEMPTS`` in all, after a pause that grows)
    if the local node does not come up in Ray's fixed startup waits (see ``_STARTUP_TIMEOUTS``)."""
    ray = _ray()
    for attempt in range(1, _ATTEMPTS + 1):
        try:
            ray.init(**kwargs)
            return
        except Exception as e:
            if attempt == _ATTEMPTS or not any(m in str(e) for m in _STARTUP_TIMEOUTS):
                raise
            ray.shutdown()
            time.sleep(_PAUSE * attempt)


@contextlib.contextmanager
def cluster(address: str, workers: int | None = None) -> Iterator[Any]:
    """Ray, connected for the block: ``"local"`` starts a cluster of ``workers`` CPUs (default: all
    cores) on this machine and stops it afterwards; any other address is joined (and left). A
    Ray already initialised in this process is used as it is."""
    ray = _ray()
    started = not ray.is_initialized()
    if started:
        init(
            address=None if address == "local" else address,
            num_cpus=workers if address == "local" else None,
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def importable(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` itself, or, if it was defined in a module run as ``__main__`` (``python -m
    driveline_agents.benchmark``), the same function imported under the module's real name:
    a Ray worker unpickles ``__main__``'s functions by value, and their module-level helpers
    (an ``lru_cache``d table) would not resolve there."""
    import importlib
    import sys

    if getattr(fn, "__module__", None) != "__main__":
        return fn
    spec = getattr(sys.modules["__main__"], "__spec__", None)
    if spec is None or not spec.name or spec.name == "__main__":
        return fn
    return getattr(importlib.import_module(spec.name), fn.__qualname__)


def ray_map(
    fn: Callable[..., Any],
    args: Sequence[tuple[Any, ...]],
    address: str,
    *,
    desc: str = "ray",
    progress: bool = True,
    num_cpus: float = 1.0,
    workers: int | None = None,
) -> list[Any]:
    """``[fn(*a) for a in args]``, each call a Ray task of ``num_cpus`` CPUs; a local cluster
    gets ``workers`` CPUs (default: all cores), i.e. that many tasks at a time."""
    from tqdm import tqdm

    with cluster(address, workers) as ray:
        task = ray.remote(num_cpus=num_cpus)(importable(fn))
        refs = [task.remote(*a) for a in args]
        pending = list(refs)
        with tqdm(total=len(refs), desc=f"{desc} (ray)", disable=not progress) as bar:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                bar.update(len(done))
        return ray.get(refs)
