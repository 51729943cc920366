"""A local Ray cluster dies with its driver, even a SIGKILLed one (:mod:`racbf.data.parallel`).

The driver is a real ``ray_map`` run in a subprocess whose two tasks sleep for a minute. Its
descendants (raylet, GCS, agents, workers) are found by walking ``/proc`` parent links before
the kill, independently of the mechanism that reaps them; after the SIGKILL none may be left
alive a few seconds later.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from importlib.util import find_spec
from pathlib import Path

import pytest

pytestmark = [
    pytest.mark.skipif(find_spec("ray") is None, reason="ray is not installed (extra [ray])"),
    pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc"),
]
DRIVER = (
    "import time\n"
    "from racbf.data.parallel import ray_map\n"
    "def nap(s):\n"
    "    time.sleep(s)\n"
    "ray_map(nap, [60.0, 60.0], workers=2)\n"
)
START_S = 45.0  # a cold Ray start on a busy 2-core machine takes up to ~30 s
GONE_S = 5.0


def stat(pid: int) -> tuple[int, str, str] | None:
    """(parent pid, state, start time) of a process, None when it has ended."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()
    return int(fields[1]), fields[0], fields[19]


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def descendants(root: int) -> dict[int, str]:
    """{pid: start time} of the live processes below ``root``."""
    parents = {}
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit() and (s := stat(int(proc.name))) is not None and s[1] != "Z":
            parents[int(proc.name)] = s
    found, frontier = {}, [root]
    while frontier:
        parent = frontier.pop()
        for pid, (ppid, _, start) in parents.items():
            if ppid == parent and pid not in found:
                found[pid] = start
                frontier.append(pid)
    return found


def alive(pid: int, start: str) -> bool:
    s = stat(pid)
    return s is not None and s[1] not in ("Z", "X") and s[2] == start


def test_cluster_of_a_killed_driver_is_gone_within_seconds():
    driver = subprocess.Popen([sys.executable, "-c", DRIVER])
    below: dict[int, str] = {}
    try:
        deadline = time.monotonic() + START_S
        while time.monotonic() < deadline:
            below = descendants(driver.pid)
            busy = [p for p in below if cmdline(p).startswith("ray::nap")]
            if len(busy) == 2:
                break
            assert driver.poll() is None, "the driver ended before its tasks ran"
            time.sleep(0.2)
        else:
            pytest.fail(f"no two running ray::nap workers after {START_S} s")
        names = " ".join(cmdline(p).split(" ")[0].rsplit("/", 1)[-1] for p in below)
        assert "raylet" in names and "gcs_server" in names, names
        time.sleep(0.5)
        below = descendants(driver.pid)  # everything started by now
        driver.send_signal(signal.SIGKILL)
        driver.wait()
        killed_at = time.monotonic()
        while time.monotonic() - killed_at < GONE_S:
            left = {p: s for p, s in below.items() if alive(p, s)}
            if not left:
                break
            time.sleep(0.2)
        assert not left, (
            f"still alive {time.monotonic() - killed_at:.1f} s after the driver's SIGKILL: {[cmdline(p)[:60] for p in left]}"
        )
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
        for pid, start in below.items():  # a failed run leaks nothing into the suite
            if alive(pid, start):
                os.kill(pid, signal.SIGKILL)
