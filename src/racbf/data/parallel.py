"""Running one function over many items on Ray, the way every racbf command does it.

Ray: an existing cluster at ``address``, else a local one with ``workers`` CPUs, started once
per process (no dashboard, workers' output not echoed) and kept for later calls. Each item is
one task of one CPU; at most ``workers`` are in flight, so a long list never floods the object
store, and the tasks still running are cancelled when the caller stops early (an error,
Ctrl-C). ``func`` and the items must be picklable (a module-level function, plain data).

An ``address`` ``HOST:PORT`` (or ``ray://HOST:PORT``) must accept a connection within
:data:`CONNECT_TIMEOUT_S`, else the run stops with one line naming it (Ray itself retries for
minutes). ``ray.init`` replaces the process's SIGTERM handler with its own (exit status 15, no
word); the caller's is put back when it returns, and a SIGTERM that Ray's caught meanwhile is
handed to the caller's. One that lands while Ray waits in its compiled code is seen only when
that wait returns (tens of seconds for a port that accepts but never answers).

A local cluster ends with the process that started it (its driver), even one killed with
SIGKILL, which runs no clean-up: left to itself, Ray ends the GCS and raylet at once but lets a
busy worker finish its task and its agents wait a minute for the dead GCS. So (on Linux) the
driver starts a small reaper, this module run as a script (standard library only), that kills
the cluster's processes as soon as the driver has ended: the driver's new descendants until
``ray.init`` has returned (the GCS, the raylet), then their descendants too, which the
reaper lists every :data:`TRACK_S` while the driver lives (the raylet's agents and workers,
which outlive it), and every process whose environment carries :data:`DRIVER_ENV` (a worker
started since the last listing; an agent's ``setproctitle`` may blank its environment, hence
the listing).
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Generator, Sequence
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")

DRIVER_ENV = "RACBF_RAY_DRIVER"  # "<pid> <start time>" of the driver of a local cluster
POLL_S = 0.2  # how often the reaper checks the driver, s
TRACK_S = 1.0  # how often it lists the descendants of the cluster's processes, s
SETTLE_POLLS = 5  # after the driver's end, reap until this many scans in a row find nothing
CONNECT_TIMEOUT_S = 5.0  # how long a --ray-address may take to accept a connection, s
_reaper: subprocess.Popen | None = None  # held: its stdin closes when this process ends


def start_ray(workers: int, address: str | None = None) -> Any:
    """The ``ray`` module, connected (see the module docstring)."""
    try:
        import ray
    except ImportError as err:
        from racbf.errors import RacbfError

        raise RacbfError("parallel runs need the package 'ray' (pip install 'racbf[ray]')") from err
    if not ray.is_initialized():
        _no_failure_signal_handler(ray)
        if address is None:
            with _reaped_cluster(), _own_sigterm_handler():
                ray.init(
                    num_cpus=workers,
                    include_dashboard=False,
                    log_to_driver=False,
                    logging_level=logging.ERROR,
                )
        else:
            check_reachable(address)
            with _own_sigterm_handler():
                ray.init(address=address, log_to_driver=False, logging_level=logging.ERROR)
    return ray


def _no_failure_signal_handler(ray: Any) -> None:
    """Keep Ray's C++ failure-signal handler out of this process (the driver; its workers
    keep theirs): it also takes SIGTERM, logs a stack dump and can abort the driver (exit −6)
    while the caller's handler is ending the run. Ray reads the flag when ``ray.init`` starts
    the driver's core worker."""
    constants = getattr(getattr(ray, "_private", None), "ray_constants", None)
    if constants is not None and hasattr(constants, "RAY_DISABLE_FAILURE_SIGNAL_HANDLER"):
        constants.RAY_DISABLE_FAILURE_SIGNAL_HANDLER = True


def check_reachable(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Raise :class:`~racbf.errors.RacbfError` naming ``address`` unless its ``HOST:PORT``
    accepts a TCP connection within ``timeout_s``; other addresses (``auto``) are Ray's to find.
    """
    from racbf.errors import RacbfError

    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host:
        if address in ("auto", "local"):
            return
        raise RacbfError(f"--ray-address {address!r}: expected HOST:PORT (or ray://HOST:PORT)")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise RacbfError(f"--ray-address {address!r}: the port must be a number in 1..65535")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as err:
        timed_out = isinstance(err, TimeoutError)
        reason = f"no answer within {timeout_s:g} s" if timed_out else (err.strerror or str(err))
        raise RacbfError(
            f"--ray-address {address}: no Ray cluster answers there ({reason})"
        ) from None


@contextlib.contextmanager
def _own_sigterm_handler() -> Generator[None, None, None]:
    """Keep the process's SIGTERM handler across ``ray.init`` (module docstring): Ray's,
    ``sys.exit(15)``, is undone, and a SIGTERM it caught is raised again for the caller's."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGTERM)
    if previous is None:  # set outside Python: nothing to put back
        yield
        return
    try:
        yield
    except SystemExit as err:
        if err.code != signal.SIGTERM:
            raise
        signal.signal(signal.SIGTERM, previous)
        signal.raise_signal(signal.SIGTERM)  # the caller's handler raises (or the default ends)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def _reaped_cluster() -> Generator[None, None, None]:
    """The processes started inside are killed by a reaper after the driver's end (module
    docstring). Nothing where there is no ``/proc`` to find them by."""
    global _reaper
    marker = process_identity(os.getpid())
    if marker is None or not Path("/proc/self/environ").exists():
        yield
        return
    env = {k: v for k, v in os.environ.items() if k != DRIVER_ENV}
    _reaper = subprocess.Popen(
        [sys.executable, "-I", str(Path(__file__).resolve()), marker],
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # a Ctrl-C to the driver's terminal leaves it to do its job
        env=env,
        text=True,
    )
    previous = os.environ.get(DRIVER_ENV)
    os.environ[DRIVER_ENV] = marker
    try:
        yield
    finally:
        if previous is None:  # the driver's later subprocesses are not the cluster's
            os.environ.pop(DRIVER_ENV, None)
        else:
            os.environ[DRIVER_ENV] = previous
        assert _reaper.stdin is not None
        with contextlib.suppress(OSError):
            _reaper.stdin.write("ready\n")
            _reaper.stdin.flush()


def reap(marker: str) -> int:
    """Wait until the process ``marker`` names (the driver) has ended, listing the cluster's
    processes meanwhile, then kill them and every process whose environment carries
    ``DRIVER_ENV=marker``; returns how many were killed.

    Until the driver writes ``ready`` to stdin (``ray.init`` has returned), the cluster is
    every new descendant of the driver, listed every :data:`POLL_S`; then, the descendants of
    those, listed every :data:`TRACK_S`.
    """
    pid = int(marker.split()[0])
    before = descendants([pid])  # the driver's own children, not the cluster's
    listed: dict[int, str] = {}
    stdin, ready, tracked_at = sys.stdin.fileno(), False, 0.0
    while process_identity(pid) == marker:
        if time.monotonic() - tracked_at >= (TRACK_S if ready else POLL_S):
            roots = [p for p, s in listed.items() if process_identity(p) == f"{p} {s}"]
            below = descendants(roots if ready else [pid])
            listed.update({p: s for p, s in below.items() if before.get(p) != s})
            tracked_at = time.monotonic()
        if stdin < 0:
            time.sleep(POLL_S)
        elif select.select([stdin], [], [], POLL_S)[0]:
            chunk = os.read(stdin, 64)
            ready = ready or b"ready" in chunk
            if not chunk:  # closed: by the driver's end
                stdin = -1
    killed, quiet = 0, 0
    while quiet < SETTLE_POLLS:  # a process being started as we scan shows up next time
        targets = [p for p, s in listed.items() if process_identity(p) == f"{p} {s}"]
        targets += [p for p in marked_processes(marker) if p not in targets]
        for p in targets:
            with contextlib.suppress(OSError):
                os.kill(p, 9)  # SIGKILL: the driver is gone, nothing is left to clean up for
                killed += 1
        quiet = 0 if targets else quiet + 1
        time.sleep(POLL_S)
    return killed


def marked_processes(marker: str) -> list[int]:
    """Pids of the live processes (not this one) whose environment has ``DRIVER_ENV=marker``."""
    entry = f"{DRIVER_ENV}={marker}".encode()
    found = []
    for pid in _pids():
        try:
            environ = Path(f"/proc/{pid}/environ").read_bytes()
        except OSError:  # ended meanwhile, or not ours to read
            continue
        if entry in environ.split(b"\0") and process_identity(pid) is not None:
            found.append(pid)
    return found


def descendants(roots: Sequence[int]) -> dict[int, str]:
    """``{pid: start time}`` of the live processes below ``roots``."""
    parent_of: dict[int, tuple[int, str]] = {}
    for pid in _pids():
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] not in ("Z", "X"):
            parent_of[pid] = (int(fields[1]), fields[19])
    found: dict[int, str] = {}
    frontier = list(roots)
    while frontier:
        parent = frontier.pop()
        for pid, (ppid, start) in parent_of.items():
            if ppid == parent and pid not in found:
                found[pid] = start
                frontier.append(pid)
    return found


def _pids() -> list[int]:
    me = os.getpid()
    return [int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit() and int(p.name) != me]


def process_identity(pid: int) -> str | None:
    """``"<pid> <start time>"`` of a live process (Linux ``/proc``); None when it has ended
    (a zombie has: only its exit status is left) or where there is no ``/proc``. The start
    time tells a reused pid from the original process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()  # after "(comm)", which may hold spaces
    if fields[0] in ("Z", "X"):  # the state
        return None
    return f"{pid} {fields[19]}"  # field 22 of proc(5), starttime: clock ticks after boot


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


if __name__ == "__main__":  # the reaper of a local cluster: ``python -I parallel.py MARKER``
    reap(sys.argv[1])
