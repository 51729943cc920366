"""Atomic outputs: nothing half-written when the block fails."""

import pytest

from racbf.atomic import files_into, output_dir, write_text


def _listing(path):
    return sorted(p.name for p in path.parent.iterdir())


def test_write_text_replaces_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "a.txt"
    write_text(target, "one")
    assert target.read_text() == "one"
    write_text(target, "two")
    assert target.read_text() == "two"
    assert _listing(target) == ["a.txt"]


def test_output_dir_replaces_the_whole_directory(tmp_path):
    out = tmp_path / "out"
    with output_dir(out) as tmp:
        (tmp / "x").write_text("1")
    with output_dir(out) as tmp:
        (tmp / "y").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == ["y"]
    with pytest.raises(RuntimeError), output_dir(out) as tmp:
        (tmp / "z").write_text("3")
        raise RuntimeError("fail")
    assert sorted(p.name for p in out.iterdir()) == ["y"]
    assert _listing(out) == ["out"]


def test_files_into_adds_files_and_keeps_the_others(tmp_path):
    out = tmp_path / "out"
    with files_into(out) as tmp:  # a new directory: one rename
        (tmp / "a").write_text("1")
        (tmp / "b").write_text("1")
    with files_into(out) as tmp:
        (tmp / "b").write_text("2")
        (tmp / "c").write_text("2")
    assert {p.name: p.read_text() for p in out.iterdir()} == {"a": "1", "b": "2", "c": "2"}
    with pytest.raises(RuntimeError), files_into(out) as tmp:
        (tmp / "a").write_text("3")
        raise RuntimeError("fail")
    assert (out / "a").read_text() == "1"
    assert _listing(out) == ["out"]


def test_files_into_a_failed_new_directory_leaves_nothing(tmp_path):
    out = tmp_path / "new"
    with pytest.raises(RuntimeError), files_into(out) as tmp:
        (tmp / "a").write_text("1")
        raise RuntimeError("fail")
    assert list(tmp_path.iterdir()) == []
