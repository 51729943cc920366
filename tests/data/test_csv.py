"""INTERACTION csv source: known tracks and every kind of bad input."""

from __future__ import annotations

import numpy as np
import pytest

from racbf.data import load_scenes
from racbf.errors import RacbfError

HEADER = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"


def track_rows(track: int, frames: range, x0: float, speed: float, kind: str = "car") -> list[str]:
    """A straight track along heading 0.3 at ``speed``."""
    c, s = np.cos(0.3), np.sin(0.3)
    out = []
    for f in frames:
        d = speed * f * 0.1
        out.append(
            f"{track},{f},{f * 100},{kind},{x0 + d * c:.4f},{5.0 + d * s:.4f},"
            f"{speed * c:.3f},{speed * s:.3f},0.3,4.5,1.8"
        )
    return out


def write(folder, rows, name="vehicle_tracks_000.csv", header=HEADER):
    folder.mkdir(parents=True, exist_ok=True)
    file = folder / name
    file.write_text("\n".join([header, *rows]) + "\n")
    return file


def good_rows() -> list[str]:
    return (
        track_rows(1, range(1, 120), 100.0, 8.0)
        + track_rows(2, range(30, 200), 110.0, 3.0, "truck")
        + track_rows(3, range(1, 50), 90.0, 1.2, "pedestrian/bicycle")
    )


def test_tracks_become_scenes(tmp_path):
    write(tmp_path, good_rows())
    write(tmp_path, track_rows(7, range(1, 40), 0.0, 5.0), "vehicle_tracks_001.csv")
    scenes = load_scenes("csv", str(tmp_path), scene_length_s=10.0, window_s=0)
    assert [s.scene_id for s in scenes] == [
        "vehicle_tracks_000_0",
        "vehicle_tracks_000_1",
        "vehicle_tracks_001",
    ]
    first = scenes[0]
    assert first.dt == pytest.approx(0.1) and first.num_steps == 100
    assert first.agent_ids == ["1", "2", "3"]
    assert first.agent_types == ["vehicle", "vehicle", "other"]
    k = first.agent_ids.index("1")
    assert np.allclose(first.states[k, first.valid[k], 2], 8.0, atol=1e-6)
    assert np.allclose(first.states[k, first.valid[k], 3], 0.3, atol=1e-9)
    assert tuple(first.extents[k]) == (4.5, 1.8)
    assert first.valid[first.agent_ids.index("2")].sum() == 100 - 29
    (whole,) = load_scenes(
        "csv", str(tmp_path / "vehicle_tracks_000.csv"), scene_length_s=None, window_s=0
    )
    assert whole.num_steps == 199 and whole.map is None


def replace_row(rows, k, column, value):
    cells = rows[k].split(",")
    cells[HEADER.split(",").index(column)] = value
    rows[k] = ",".join(cells)
    return rows


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda r: replace_row(r, 4, "x", "abc"), r"row 6, column 'x': not a number \('abc'\)"),
        (lambda r: replace_row(r, 9, "y", ""), r"row 11, column 'y': not a number"),
        (lambda r: replace_row(r, 2, "psi_rad", "nan"), r"row 4, column 'psi_rad': not finite"),
        (lambda r: replace_row(r, 3, "vx", "inf"), r"row 5, column 'vx': not finite"),
        (
            lambda r: replace_row(r, 5, "frame_id", "6.5"),
            r"row 7, column 'frame_id': not an integer",
        ),
        (
            lambda r: replace_row(r, 7, "length", "-4.5"),
            r"row 9, column 'length': must be positive",
        ),
        (lambda r: replace_row(r, 7, "width", "0"), r"row 9, column 'width': must be positive"),
        (lambda r: r[:5] + [r[4]] + r[5:], r"row 7, column 'frame_id': duplicate frame in track 1"),
        (lambda r: r[:5] + [r[6], r[5]] + r[7:], r"row 8, column 'frame_id': time goes backwards"),
        (
            lambda r: replace_row(r, 6, "timestamp_ms", "100"),
            r"row 8, column 'timestamp_ms': time goes backwards",
        ),
        (lambda r: replace_row(r, 130, "timestamp_ms", "3050"), r"row 132, column 'timestamp_ms'"),
        (lambda r: r[:3] + ["1,4,400,car,1,2"] + r[3:], r"row 5, column 'vx': not a number"),
        (lambda r: r[:3] + [r[3] + ",7"] + r[4:], r"not a valid CSV file \(.*line 5, saw 12"),
    ],
)
def test_bad_rows_name_file_row_and_column(tmp_path, edit, message):
    file = write(tmp_path, edit(good_rows()))
    with pytest.raises(RacbfError, match=message) as err:
        load_scenes("csv", str(file), window_s=0)
    assert str(err.value).startswith(str(file)) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("header", "message"),
    [
        (HEADER.replace(",vy", ""), r"missing column\(s\) vy"),
        (HEADER + ",speed", r"unexpected column\(s\) speed"),
    ],
)
def test_bad_header(tmp_path, header, message):
    rows = [r + ",1" if "speed" in header else r.rsplit(",", 1)[0] for r in good_rows()]
    file = write(tmp_path, rows, header=header)
    with pytest.raises(RacbfError, match=message):
        load_scenes("csv", str(file), window_s=0)


def test_empty_binary_and_missing_files(tmp_path):
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(RacbfError, match="empty file"):
        load_scenes("csv", str(empty), window_s=0)
    header_only = write(tmp_path, [], "header.csv")
    with pytest.raises(RacbfError, match="no data rows"):
        load_scenes("csv", str(header_only), window_s=0)
    binary = tmp_path / "binary.csv"
    binary.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(RacbfError, match="binary file"):
        load_scenes("csv", str(binary), window_s=0)
    latin = tmp_path / "latin.csv"
    latin.write_bytes(HEADER.encode() + b"\n1,1,100,caf\xe9,1,2,0,0,0,4,2\n")
    with pytest.raises(RacbfError, match="not a valid CSV file"):
        load_scenes("csv", str(latin), window_s=0)
    with pytest.raises(RacbfError, match="no such file"):
        load_scenes("csv", str(tmp_path / "nope"), window_s=0)
    with pytest.raises(RacbfError, match="no vehicle_tracks"):
        load_scenes(
            "csv", str(tmp_path / "sub" if (tmp_path / "sub").mkdir() is None else ""), window_s=0
        )


def test_unknown_source_and_option(tmp_path):
    with pytest.raises(RacbfError, match="unknown data source 'kitti'; known sources: av2, "):
        load_scenes("kitti", str(tmp_path))
    write(tmp_path, good_rows())
    with pytest.raises(RacbfError, match="unexpected keyword argument .colour.*options: "):
        load_scenes("csv", str(tmp_path), colour="red", window_s=0)
