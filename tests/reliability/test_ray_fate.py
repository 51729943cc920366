"""A local Ray cluster dies with its driver, even a SIGKILLed one (:mod:`racbf.data.parallel`);
a ``--ray-address`` where no cluster answers is one line within seconds, and a SIGTERM while
connecting is the usual one.

The driver is a real ``ray_map`` run in a subprocess whose two tasks sleep for a minute. Its
descendants (raylet, GCS, agents, workers) are found by walking ``/proc`` parent links before
the kill, independently of the mechanism that reaps them; after the SIGKILL none may be left
alive a few seconds later.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from importlib.util import find_spec
from pathlib import Path

import pytest

from racbf.data.parallel import CONNECT_TIMEOUT_S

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


CLI = [sys.executable, "-m", "racbf.cli"]
EVALUATE = ["evaluate", "--methods", "none", "--scenarios", "2", "--gifs", "0", "--workers", "2"]


def _closed_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@contextlib.contextmanager
def _unanswering_port() -> Iterator[int]:
    """A port whose connections hang: a listener that never accepts, its queue kept full."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(0)
    held = []
    try:
        while True:
            client = socket.socket()
            client.settimeout(0.5)
            try:
                client.connect(server.getsockname())
            except OSError:
                client.close()
                break
            held.append(client)
        yield server.getsockname()[1]
    finally:
        for client in held:
            client.close()
        server.close()


def _connecting_to(port: int) -> bool:
    """Whether a TCP connection to ``port`` waits for its answer (SYN sent)."""
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[3] == "02" and int(fields[2].rsplit(":", 1)[1], 16) == port:
            return True
    return False


def test_a_ray_address_with_nothing_there_is_one_line_naming_it(tmp_path):
    address = f"127.0.0.1:{_closed_port()}"
    done = subprocess.run(
        [*CLI, *EVALUATE, "--out", str(tmp_path / "E"), "--ray-address", address],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 1, done.stderr
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert f"--ray-address {address}: no Ray cluster answers there" in lines[0]
    assert list(tmp_path.iterdir()) == []


def test_a_ray_address_that_never_answers_is_given_up(tmp_path):
    with _unanswering_port() as port:
        done = subprocess.run(
            [*CLI, *EVALUATE, "--out", str(tmp_path / "E"), "--ray-address", f"127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 1 and len(lines) == 1, done.stderr
    assert lines[0] == (
        f"racbf: error: --ray-address 127.0.0.1:{port}: no Ray cluster answers there "
        f"(no answer within {CONNECT_TIMEOUT_S:g} s)"
    )
    assert list(tmp_path.iterdir()) == []


def test_sigterm_while_connecting_to_ray_is_the_usual_line_and_143(tmp_path):
    with _unanswering_port() as port:
        proc = subprocess.Popen(
            [*CLI, *EVALUATE, "--out", str(tmp_path / "E"), "--ray-address", f"127.0.0.1:{port}"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            deadline = time.monotonic() + START_S * 4
            while not _connecting_to(port) and proc.poll() is None:
                assert time.monotonic() < deadline, "the run never connected"
                time.sleep(0.05)
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    lines = [line for line in err.splitlines() if line.strip()]
    assert proc.returncode == 143, err
    assert lines == [
        "racbf: racbf evaluate terminated (SIGTERM); --out was left as it was before the run"
    ]
    assert list(tmp_path.iterdir()) == []


def test_sigterm_inside_ray_init_is_the_usual_line_and_143(tmp_path):
    """A port that accepts and then says nothing keeps ``ray.init`` waiting inside Ray (its
    token check off, as for a cluster started with ``RAY_AUTH_MODE=disabled``), where Ray's
    own SIGTERM handler (exit 15, no word) is in place: the run still ends with the usual
    line and 143, once Ray's wait returns."""
    server = socket.socket()
    server.bind(("", 0))  # Ray connects to 127.0.0.1 by the host's own address
    server.listen(8)
    port = server.getsockname()[1]
    env = {**os.environ, "RAY_AUTH_MODE": "disabled"}
    proc = subprocess.Popen(
        [*CLI, *EVALUATE, "--out", str(tmp_path / "E"), "--ray-address", f"127.0.0.1:{port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    accepted = []
    try:
        server.settimeout(START_S * 4)
        accepted.append(server.accept()[0])  # the check that the port answers
        server.settimeout(30)
        accepted.append(server.accept()[0])  # Ray's own connection
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for conn in accepted:
            conn.close()
        server.close()
    lines = [line for line in err.splitlines() if line.strip()]
    assert proc.returncode == 143, err
    assert "Traceback" not in err
    assert lines[-1] == (
        "racbf: racbf evaluate terminated (SIGTERM); --out was left as it was before the run"
    )
    assert list(tmp_path.iterdir()) == []


def test_sigterm_during_a_local_ray_run_is_the_usual_line_and_143(tmp_path):
    """``ray.init`` puts in its own SIGTERM handler (exit 15, no word); the CLI's is back once
    it returns, so a SIGTERM while the rollouts run on Ray ends as any other run's."""
    args = [*CLI, "evaluate", "--methods", "none", "--scenarios", "60", "--gifs", "0"]
    proc = subprocess.Popen(
        [*args, "--workers", "2", "--out", str(tmp_path / "E")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    below: dict[int, str] = {}
    try:
        deadline = time.monotonic() + START_S * 2
        while not any("gcs_server" in cmdline(p) for p in below):
            assert proc.poll() is None and time.monotonic() < deadline, "no Ray cluster started"
            time.sleep(0.2)
            below = descendants(proc.pid)
        time.sleep(5.0)  # ray.init has returned by now (a cold start takes ~2 s more)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid, start in below.items():
            if alive(pid, start):
                os.kill(pid, signal.SIGKILL)
    lines = [line for line in err.splitlines() if line.strip()]
    assert proc.returncode == 143, err
    assert lines[-1] == (
        "racbf: racbf evaluate terminated (SIGTERM); --out was left as it was before the run"
    )
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "address, needle",
    [("head-node", "expected HOST:PORT"), ("h:0", "1..65535"), ("ray://h:x", "1..65535")],
)
def test_a_malformed_ray_address_is_named(address, needle):
    from racbf.data.parallel import check_reachable
    from racbf.errors import RacbfError

    with pytest.raises(RacbfError, match=needle) as err:
        check_reachable(address)
    assert str(err.value).startswith(f"--ray-address {address!r}")
