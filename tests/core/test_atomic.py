"""The output policy: nothing half-written, nothing of the user's deleted, one writer at a time."""

import json
import math
import socket
import subprocess
import sys

import numpy as np
import pytest

from racbf.atomic import (
    STAGING_MARKER,
    check_output,
    check_output_file,
    json_safe,
    output_dir,
    remove_stale_siblings,
    set_aside,
    write_json,
    write_text,
)
from racbf.errors import RacbfError


def _listing(path):
    return sorted(p.name for p in path.parent.iterdir())


def test_write_text_replaces_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "a.txt"
    write_text(target, "one")
    assert target.read_text() == "one"
    write_text(target, "two")
    assert target.read_text() == "two"
    assert _listing(target) == ["a.txt"]


def test_a_new_output_dir_appears_only_on_success(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(RuntimeError), output_dir(out) as tmp:
        (tmp / "z").write_text("3")
        raise RuntimeError("fail")
    assert list(tmp_path.iterdir()) == []
    with output_dir(out) as tmp:
        (tmp / "x").write_text("1")
    assert sorted(p.name for p in out.iterdir()) == ["x"]
    assert _listing(out) == ["out"]  # no lock, staging or .old sibling left


def test_a_non_empty_output_is_refused_before_the_block_runs(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "users_file.txt").write_text("keep me")
    ran = []
    with pytest.raises(RacbfError, match="exists and is not empty.*--overwrite"), output_dir(out):
        ran.append(True)
    assert ran == [] and (out / "users_file.txt").read_text() == "keep me"
    assert _listing(out) == ["out"]


def test_an_empty_folder_is_accepted_and_overwrite_replaces(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    with output_dir(out) as tmp:
        (tmp / "a").write_text("1")
    with output_dir(out, overwrite=True) as tmp:
        (tmp / "b").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == ["b"]
    with pytest.raises(RuntimeError), output_dir(out, overwrite=True) as tmp:
        raise RuntimeError("fail")
    assert sorted(p.name for p in out.iterdir()) == ["b"]  # a failed overwrite keeps the old


def test_overwrite_never_deletes_an_input(tmp_path):
    model = tmp_path / "run"
    model.mkdir()
    (model / "model.pt").write_bytes(b"weights")
    with pytest.raises(RacbfError, match="input"):
        check_output(model, overwrite=True, inputs=[model])
    with pytest.raises(RacbfError, match="input"):  # a folder that holds an input
        check_output(tmp_path, overwrite=True, inputs=[model / "model.pt"])
    assert (model / "model.pt").read_bytes() == b"weights"
    check_output(model / "eval", overwrite=True, inputs=[model])  # inside an input is fine


def test_a_file_where_a_folder_belongs_is_refused(tmp_path):
    target = tmp_path / "f"
    target.write_text("x")
    with pytest.raises(RacbfError, match="is a file"):
        check_output(target)
    with pytest.raises(RacbfError, match="is a folder"), write_text_into(tmp_path):
        pass


def write_text_into(folder):
    from racbf.atomic import output_file

    return output_file(folder)


HOLDER = (
    "import sys; from racbf.atomic import lock\n"
    "with lock(sys.argv[1]):\n    print('ready', flush=True)\n    sys.stdin.read()\n"
)


def _holder(out):
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(out)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "ready"
    return proc


def test_a_second_writer_fails_while_the_first_holds_the_lock(tmp_path):
    out = tmp_path / "out"
    holder = _holder(out)
    try:
        with pytest.raises(RacbfError, match="another racbf run"), output_dir(out):
            pass
    finally:
        holder.communicate("", timeout=30)
    assert not out.exists()
    with output_dir(out) as tmp:  # the lock is gone with its holder
        (tmp / "a").write_text("1")


def test_the_lock_dies_with_a_killed_process(tmp_path):
    out = tmp_path / "out"
    holder = _holder(out)
    holder.kill()
    holder.wait(30)
    with output_dir(out) as tmp:
        (tmp / "a").write_text("1")
    assert (out / "a").read_text() == "1"


def test_json_never_holds_nan(tmp_path):
    obj = {"a": math.nan, "b": [np.float32(1.5), np.inf], "c": np.arange(2), 3: (np.int64(4),)}
    assert json_safe(obj) == {"a": None, "b": [1.5, None], "c": [0, 1], "3": [4]}
    write_json(tmp_path / "x.json", obj)
    assert json.loads((tmp_path / "x.json").read_text())["a"] is None


KILLED_WRITER = (
    "import os, pathlib, signal, sys\n"
    "from racbf.atomic import output_dir\n"
    "rename, renamed = pathlib.Path.rename, []\n"
    "def dying_rename(self, target):\n"
    "    renamed.append(target)\n"
    "    if len(renamed) == 2:  # the old output set aside, the new one not yet in place\n"
    "        os.kill(os.getpid(), signal.SIGKILL)\n"
    "    return rename(self, target)\n"
    "pathlib.Path.rename = dying_rename\n"
    "with output_dir(sys.argv[1], overwrite=True) as tmp:\n"
    "    (tmp / 'half.npz').write_bytes(b'half')\n"
)


def _users_folder(path):
    path.mkdir()
    (path / "thesis.tex").write_text("the user's")
    return path


def test_a_killed_runs_staging_is_cleaned_by_the_next_run(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("replaced")
    killed = subprocess.run([sys.executable, "-c", KILLED_WRITER, str(out)], check=False)
    assert killed.returncode == -9
    left = sorted(p.name for p in tmp_path.iterdir())
    assert sorted(n.rsplit(".", 1)[1] for n in left) == ["lock", "old", "partial"]  # out aside
    with output_dir(out) as tmp:
        (tmp / "a").write_text("1")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_users_folder_named_like_a_staging_folder_is_never_removed(tmp_path):
    out = tmp_path / "out"
    kept = [
        _users_folder(tmp_path / ".out.deadbeef.partial"),  # no marker
        _users_folder(tmp_path / ".out.cafe0000.old"),
        _users_folder(tmp_path / ".other.deadbeef.partial"),  # another output's
    ]
    forged = _users_folder(tmp_path / ".out.0123456789abcdef.partial")
    host = socket.gethostname()
    marker = {"token": "0123456789abcdef", "pid": 1, "host": host}  # pid 1 is alive
    (forged / STAGING_MARKER).write_text(json.dumps(marker))
    mismatched = _users_folder(tmp_path / ".out.1111111111111111.old")
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    pid = int(dead.stdout)  # a process that has ended, but the token is not this folder's
    (mismatched / STAGING_MARKER).write_text(
        json.dumps({"token": "2" * 16, "pid": pid, "host": host})
    )
    elsewhere = _users_folder(tmp_path / ".out.3333333333333333.partial")
    marker = {"token": "3" * 16, "pid": pid, "host": host + "-another"}
    (elsewhere / STAGING_MARKER).write_text(json.dumps(marker))
    kept += [forged, mismatched, elsewhere]
    with output_dir(out) as tmp:
        (tmp / "a").write_text("1")
    for folder in kept:
        assert (folder / "thesis.tex").read_text() == "the user's", folder
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([p.name for p in kept] + ["out"])


def test_overwrite_through_a_link_replaces_the_target_and_leaves_nothing(tmp_path):
    target = tmp_path / "disk" / "results"
    target.mkdir(parents=True)
    (target / "old.txt").write_text("replaced")
    link = tmp_path / "here" / "out"
    link.parent.mkdir()
    link.symlink_to(target)
    with output_dir(link, overwrite=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert link.is_symlink() and link.resolve() == target.resolve()
    assert sorted(p.name for p in target.iterdir()) == ["new.txt"]
    assert sorted(p.name for p in link.parent.iterdir()) == ["out"]
    assert sorted(p.name for p in target.parent.iterdir()) == ["results"]


def test_a_link_to_nothing_is_refused(tmp_path):
    link = tmp_path / "out"
    link.symlink_to(tmp_path / "missing")
    with pytest.raises(RacbfError, match="symbolic link .*does not exist"), output_dir(link):
        pass
    with pytest.raises(RacbfError, match="symbolic link"):
        check_output_file(link, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_an_output_file_is_refused_when_it_exists_or_is_an_input(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "model.pt").write_bytes(b"weights")
    log = tmp_path / "log.csv"
    log.write_text("x")
    (tmp_path / "link.csv").symlink_to(run / "model.pt")
    with pytest.raises(RacbfError, match="exists .*--overwrite"):
        check_output_file(log)
    for out in (log, run / "model.pt", tmp_path / "link.csv", run / "new.csv"):
        if out.exists():
            with pytest.raises(RacbfError, match="input"):
                check_output_file(out, overwrite=True, inputs=[run, log])
    assert check_output_file(run / "new.csv", overwrite=True, inputs=[run, log]) == run / "new.csv"
    assert check_output_file(tmp_path / "link.csv", overwrite=True) == (run / "model.pt").resolve()
    with pytest.raises(RacbfError, match="not a regular file"):
        check_output_file("/dev/null", overwrite=True)
    assert (run / "model.pt").read_bytes() == b"weights" and log.read_text() == "x"


def test_set_aside_restores_on_failure_and_removes_on_success(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "model.pt").write_text("old")
    with pytest.raises(RuntimeError), set_aside(out):
        assert not out.exists()
        out.mkdir()
        (out / "model.pt").write_text("half")
        raise RuntimeError
    assert (out / "model.pt").read_text() == "old" and _listing(out) == ["run"]
    with set_aside(out):
        out.mkdir()
        (out / "model.pt").write_text("new")
    assert (out / "model.pt").read_text() == "new" and _listing(out) == ["run"]


def test_a_killed_set_aside_is_marked_and_cleaned_only_once_its_run_ended(tmp_path):
    """A process killed while its old output is set aside leaves a marked ``.old`` folder: the
    next run removes it; a user's folder of that name stays."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "model.pt").write_text("old")
    code = (
        "import os, sys; from racbf.atomic import set_aside\n"
        f"with set_aside({str(out)!r}):\n    os.kill(os.getpid(), 9)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=False, timeout=120)
    (left,) = [p for p in tmp_path.iterdir() if p.name.endswith(".old")]
    assert (left / STAGING_MARKER).is_file() and (left / "run" / "model.pt").read_text() == "old"
    user = tmp_path / ".run.0123456789abcdef.old"
    user.mkdir()
    (user / "notes.txt").write_text("mine")
    remove_stale_siblings(out)
    assert not left.exists() and (user / "notes.txt").read_text() == "mine"
