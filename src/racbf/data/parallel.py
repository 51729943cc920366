"""Running one function over many items on Ray, the way every racbf command does it.

Ray: an existing cluster at ``address``, else a local one with ``workers`` CPUs, started once
per process (no dashboard, workers' output not echoed) and kept for later calls. Each item is
one task of one CPU; at most ``workers`` are in flight, so a long list never floods the object
store, and the tasks still running are cancelled when the caller stops early (an error,
Ctrl-C). ``func`` and the items must be picklable (a module-level function, plain data).
"""

from __future__ import annotations

import contextlib
import logging
from collections import deque
from collections.abc import Callable, Generator, Sequence
from typing import Any, TypeVar

from racbf.errors import RacbfError

T = TypeVar("T")
R = TypeVar("R")


def start_ray(workers: int, address: str | None = None) -> Any:
    """The ``ray`` module, connected (see the module docstring)."""
    try:
        import ray
    except ImportError as err:
        raise RacbfError("parallel runs need the package 'ray' (pip install 'racbf[ray]')") from err
    if not ray.is_initialized():
        if address is None:
            ray.init(
                num_cpus=workers,
                include_dashboard=False,
                log_to_driver=False,
                logging_level=logging.ERROR,
            )
        else:
            ray.init(address=address, log_to_driver=False, logging_level=logging.ERROR)
    return ray


def ray_imap(
    func: Callable[[T], R], items: Sequence[T], workers: int, address: str | None = None
) -> Generator[tuple[int, R], None, None]:
    """``(k, func(items[k]))`` for every item, in the order they finish.

    Close the iterator when stopping early (``contextlib.closing``): that cancels the tasks
    still in flight. An exception of ``func`` is raised here.
    """
    ray = start_ray(workers, address)
    task = ray.remote(num_cpus=1)(func)
    queue = deque(enumerate(items))
    pending: dict[Any, int] = {}
    try:
        while queue or pending:
            while queue and len(pending) < max(workers, 1):
                k, item = queue.popleft()
                pending[task.remote(item)] = k
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                k = pending.pop(ref)
                yield k, ray.get(ref)
    finally:
        for ref in pending:
            with contextlib.suppress(Exception):  # never hide the error that stopped us
                ray.cancel(ref, force=True)


def ray_map(
    func: Callable[[T], R],
    items: Sequence[T],
    workers: int,
    address: str | None = None,
    on_result: Callable[[int, R], None] | None = None,
) -> list[R]:
    """``[func(item) for item in items]`` on Ray; ``on_result(k, result)`` as each finishes."""
    results: list[Any] = [None] * len(items)
    with contextlib.closing(ray_imap(func, items, workers, address)) as finished:
        for k, result in finished:
            results[k] = result
            if on_result is not None:
                on_result(k, result)
    return results
