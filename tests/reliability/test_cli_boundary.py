"""The CLI's error boundary and output policy, tried as a hostile user would.

Each case runs the real ``racbf`` command in a subprocess and asserts the exit status, that
stderr is one line naming the option or file, and what was (not) written or deleted.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import types
from pathlib import Path

import pytest

CLI = [sys.executable, "-m", "racbf.cli"]


def run(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*CLI, *args], capture_output=True, text=True, timeout=timeout, check=False
    )


def one_line(done: subprocess.CompletedProcess) -> str:
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, done.stderr
    assert "Traceback" not in done.stderr
    return lines[0]


def listing(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


@pytest.mark.parametrize(
    "args, needle",
    [
        (("train", "--data", "D", "--out", "R", "--epochs", "two"), "--epochs"),
        (("train", "--out", "R"), "--data"),
        (("evaluate", "--out", "E", "--bogus"), "--bogus"),
        (("teleport",), "teleport"),
        (("data", "prepare", "--out", "P", "--fit-degree", "-1"), "--fit-degree"),
        (("evaluate", "--out", "E", "--scenarios", "0", "--methods", "none"), "--scenarios"),
        (("evaluate", "--out", "E", "--scenarios", "1000000000", "--methods", "none"), "100000"),
        (("evaluate", "--out", "E", "--scenarios", "1e9", "--methods", "none"), "--scenarios"),
        (
            ("plot", "surface", "--model", "even-split", "--out", "S", "--resolution", "1e-4")
            + ("--half-width", "1000"),
            "raise --resolution or lower --half-width",
        ),
        (("evaluate", "--out", "E", "--methods", ","), "--methods"),
        (("evaluate", "--out", "E", "--methods", "none", "--gifs", "-1"), "gifs"),
        (("data", "prepare", "--out", "P", "-o", "window_s=-3"), "window_s"),
        (("data", "prepare", "--out", "P", "-o", "noequals"), "KEY=VALUE"),
    ],
)
def test_usage_errors_are_one_line_and_write_nothing(tmp_path, args, needle):
    os.chdir(tmp_path)
    done = run(*args)
    assert done.returncode == 1
    assert needle in one_line(done)
    assert list(tmp_path.iterdir()) == []


def test_a_non_empty_out_is_never_deleted(tmp_path):
    out = tmp_path / "E"
    out.mkdir()
    (out / "mine.txt").write_text("the user's file")
    for args in (
        ("evaluate", "--out", str(out), "--methods", "none", "--scenarios", "1"),
        ("demo", "--out", str(out), "--quick"),
        ("data", "prepare", "--out", str(out), "-o", "num_scenes=1"),
        ("plot", "surface", "--model", "even-split", "--out", str(out)),
    ):
        done = run(*args)
        assert done.returncode == 1, done.stderr
        assert "--overwrite" in one_line(done)
        assert listing(out) == {"mine.txt": b"the user's file"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["E"]


def test_overwrite_never_removes_the_model_it_reads(tmp_path):
    model = tmp_path / "run"
    model.mkdir()
    (model / "model.pt").write_bytes(b"not really")
    done = run(
        "evaluate",
        "--out",
        str(model),
        "--model",
        str(model),
        "--methods",
        "none",
        "--scenarios",
        "1",
        "--overwrite",
    )
    assert done.returncode == 1
    assert "input" in one_line(done)
    assert (model / "model.pt").read_bytes() == b"not really"


def test_out_of_the_wrong_kind(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    done = run("evaluate", "--out", str(afile), "--methods", "none", "--scenarios", "1")
    assert done.returncode == 1 and "is a file" in one_line(done)
    done = run("data", "show", "--out", str(tmp_path), "-o", "num_scenes=1")
    assert done.returncode == 1 and ".png" in one_line(done)
    assert afile.read_text() == "x" and sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_out_parent(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        done = run("plot", "surface", "--model", "even-split", "--out", str(ro / "S"))
        assert done.returncode == 1 and str(ro) in one_line(done)
    finally:
        ro.chmod(0o700)


def _tiny_file_limit() -> None:
    import resource

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))


def test_a_full_disk_is_one_line_and_leaves_nothing(tmp_path):
    """A write that fails part-way (here: a 20 kB file-size limit, as a full disk would) is one
    line naming the file, exit 1, and no half-written output."""
    done = subprocess.run(
        [
            *CLI,
            "plot",
            "surface",
            "--model",
            "even-split",
            "--out",
            str(tmp_path / "S"),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        preexec_fn=_tiny_file_limit,
        check=False,
    )
    assert done.returncode == 1, done.stderr
    assert "too large" in one_line(done).lower()
    assert list(tmp_path.iterdir()) == []


def _interrupt(args: list[str], sig: int, wait_for: str, tmp_path: Path) -> tuple[int, str]:
    """Send ``sig`` 1 s after ``wait_for`` appears; (exit status, stderr). A run still going
    120 s later is aborted with its threads' stacks (faulthandler) in the failure message."""
    proc = subprocess.Popen(
        [*CLI, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "PYTHONFAULTHANDLER": "1"},
    )
    deadline = time.time() + 120
    while time.time() < deadline and not list(tmp_path.glob(wait_for)):
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)
        _, err = proc.communicate(timeout=60)
        pytest.fail(f"still running 120 s after the signal:\n{err}")
    return proc.returncode, err


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_runs_exit_non_zero_and_keep_out_as_it_was(tmp_path, sig, code):
    args = ["evaluate", "--out", "E", "--methods", "none", "--scenarios", "40", "--gifs", "0"]
    returncode, err = _interrupt(args, sig, ".E.lock", tmp_path)
    assert returncode == code, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert "interrupted" in lines[-1] or "terminated" in lines[-1]
    assert "Traceback" not in err
    assert not (tmp_path / "E").exists()
    assert [p.name for p in tmp_path.iterdir()] == []  # no lock, staging or .old left


def test_a_signal_landing_inside_llvmlite_is_sent_again_not_lost():
    """numba's compiler calls Python back from C (llvmlite), where a raised exception is
    dropped: a Ctrl-C or SIGTERM landing there is sent again 0.2 s later; elsewhere it raises
    at once (KeyboardInterrupt, Terminated)."""
    from racbf.cli.app import Terminated, _on_sigterm

    def here():
        return sys._getframe()

    inside = types.FunctionType(
        here.__code__.replace(co_filename="/x/llvmlite/ffi.py"), {"sys": sys}
    )()
    got: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum))
    try:
        _on_sigterm(signal.SIGINT, inside)  # no exception: re-sent instead
        deadline = time.time() + 5
        while not got and time.time() < deadline:
            time.sleep(0.05)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert got == [signal.SIGINT]
    with pytest.raises(KeyboardInterrupt):
        _on_sigterm(signal.SIGINT, sys._getframe())
    with pytest.raises(Terminated):
        _on_sigterm(signal.SIGTERM, sys._getframe())


def test_concurrent_prepares_into_one_out_cannot_both_succeed(tmp_path):
    out = tmp_path / "P"
    args = [*CLI, "data", "prepare", "--out", str(out), "-o", "num_scenes=2", "-o", "duration_s=3"]
    procs = [
        subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    results = [p.communicate(timeout=300) + (p.returncode,) for p in procs]
    codes = sorted(r[2] for r in results)
    assert codes == [0, 1], results
    loser = next(r for r in results if r[2] == 1)
    assert "another racbf run" in loser[1] or "not empty" in loser[1]
    assert (out / "summary.json").exists()


@pytest.mark.parametrize(
    "sig, code, word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")]
)
def test_a_signal_on_train_exits_non_zero_and_keeps_the_run_resumable(tmp_path, sig, code, word):
    """The signal is acted on at the next step boundary (a handler raising inside
    TensorBoard's writer queue left Lightning's logger shutdown blocked for minutes)."""
    done = run(
        "data", "prepare", "--out", str(tmp_path / "P"), "-o", "num_scenes=2", "-o", "duration_s=4"
    )
    assert done.returncode == 0, done.stderr
    (tmp_path / "c.yaml").write_text("model: {encoder: none}\nepochs: 500\n")
    args = ["train", "--data", "P", "--out", "R", "--config", "c.yaml", "--no-progress"]
    returncode, err = _interrupt(args, sig, "R/checkpoints/*", tmp_path)
    assert returncode == code, err
    assert "Traceback" not in err
    assert f"racbf train {word}" in err.splitlines()[-1] and "--resume" in err
    assert (tmp_path / "R" / "config.yaml").exists() and not (tmp_path / "R" / "model.pt").exists()


def test_finite_but_absurd_coordinates_are_one_line_and_write_nothing(tmp_path):
    """Coordinates of 1e307-1e308 m are finite, but the fit overflows them: ``racbf data
    prepare`` wrote inf and exited 0. The plausibility bounds refuse them, naming the field."""
    from tests.data.test_csv import good_rows, replace_row, write

    rows = good_rows()
    for k in range(119):  # every row of track 1
        rows = replace_row(
            replace_row(rows, k, "x", f"{1e307 * (1 + k / 100):.6e}"), k, "y", "1e308"
        )
    file = write(tmp_path / "in", rows)
    done = run(
        "data", "prepare", "--source", "csv", "--path", str(file), "--out", str(tmp_path / "P")
    )
    assert done.returncode == 1, done.stderr
    line = one_line(done)
    assert f"{file}: agent 1, step 0: position (1e+307, 1e+308) m" in line, line
    assert "within ±1e+07 m" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in"]


def test_responsibility_replaces_no_file_without_overwrite_and_never_an_input(tmp_path):
    model = tmp_path / "run"
    model.mkdir()
    (model / "model.pt").write_bytes(b"weights")
    log = tmp_path / "log.csv"
    log.write_text("the log")
    (tmp_path / "r.csv").write_text("an earlier table")
    (tmp_path / "link.csv").symlink_to(model / "model.pt")
    before = listing(tmp_path)
    reads = ("responsibility", "--model", str(model), "--source", "csv", "--path", str(log))
    done = run(*reads, "--out", str(tmp_path / "r.csv"))
    assert done.returncode == 1 and "--overwrite" in one_line(done)
    for out in (model / "model.pt", log, tmp_path / "link.csv"):
        done = run(*reads, "--out", str(out), "--overwrite")
        assert done.returncode == 1, done.stderr
        assert "never replaces an input" in one_line(done)
    assert listing(tmp_path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.csv", "log.csv", "r.csv", "run"]


@pytest.mark.parametrize("control", ["\n", "\r", "\x1b[2J", "\u2028"])
def test_a_path_with_a_control_character_is_still_one_line(tmp_path, control):
    bad = tmp_path / f"a{control}b"
    done = run(
        "data", "prepare", "--source", "csv", "--path", str(bad), "--out", str(tmp_path / "P")
    )
    assert done.returncode == 1
    line = one_line(done)
    escaped = control.encode("unicode_escape").decode()
    assert line == f"racbf: error: {tmp_path}/a{escaped}b: no such file or directory"
    assert done.stderr == line + "\n"


@pytest.mark.parametrize("source", ["csv", "av2", "commonroad", "scenarionet"])
def test_a_fifo_or_device_as_input_is_named_for_what_it_is(tmp_path, source):
    fifo = tmp_path / "tracks.csv"
    os.mkfifo(fifo)
    for path in (fifo, Path("/dev/zero")):
        out = tmp_path / "P"
        done = run("data", "prepare", "--source", source, "--path", str(path), "--out", str(out))
        assert done.returncode == 1
        assert one_line(done) == (
            f"racbf: error: {path}: not a regular file or folder (a device, FIFO or socket)"
        )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tracks.csv"]


def test_a_fifo_among_a_folders_track_files_is_not_read(tmp_path):
    os.mkfifo(tmp_path / "vehicle_tracks_000.csv")
    done = run(
        "data", "prepare", "--source", "csv", "--path", str(tmp_path), "--out", str(tmp_path / "P")
    )
    assert done.returncode == 1
    assert "no vehicle_tracks_*.csv or *.csv files" in one_line(done)
