"""The published nuScenes JSON tables (``<dataroot>/<version>/<table>.json``), indexed by token.

What :mod:`racbf.data.sources.nuscenes` needs of a nuScenes database, read with :mod:`json`
alone: every table of :data:`TABLES` (each at most :data:`MAX_TABLE_BYTES`, a JSON list of
records with a ``token``), records found by token (:meth:`NuScenesTables.get`), and the reverse
index the published schema implies: each ``sample_annotation`` gets its ``category_name``
(instance -> category), each ``sample_data`` its ``channel`` (calibrated_sensor -> sensor), each
``sample`` its ``anns`` (annotation tokens in table order) and ``data`` (channel -> key-frame
sample_data token). A reference to a missing record raises ``KeyError``.
"""

from __future__ import annotations

import json
from pathlib import Path

from racbf.errors import RacbfError

TABLES = (
    "category",
    "attribute",
    "visibility",
    "instance",
    "sensor",
    "calibrated_sensor",
    "ego_pose",
    "log",
    "scene",
    "sample",
    "sample_data",
    "sample_annotation",
    "map",
)
MAX_TABLE_BYTES = 4 << 30  # well above the largest published table (v1.0-trainval)


def read_json(file: Path, max_bytes: int, what: str) -> object:
    """The JSON value in ``file`` (UTF-8), refused before reading when over ``max_bytes``."""
    if not file.is_file():
        raise RacbfError(f"{file}: missing {what}")
    size = file.stat().st_size
    if size > max_bytes:
        raise RacbfError(f"{file}: {size} bytes, more than the {max_bytes} a {what} may have")
    try:
        with open(file, "rb") as f:
            return json.loads(f.read().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise RacbfError(f"{file}: not valid JSON ({err})") from err


def read_table(file: Path) -> list[dict]:
    """One table: a JSON list of records (objects), each with a string ``token``."""
    table = read_json(file, MAX_TABLE_BYTES, "nuScenes table")
    if not isinstance(table, list) or not all(
        isinstance(r, dict) and isinstance(r.get("token"), str) for r in table
    ):
        raise RacbfError(f"{file}: not a list of records with a 'token'")
    return table


class NuScenesTables:
    """The tables of one version folder; ``tables[name]`` is the list of records."""

    def __init__(self, table_root: Path):
        if not table_root.is_dir():
            raise RacbfError(f"{table_root}: no such nuScenes version directory")
        self.table_root = table_root
        self.dataroot = table_root.parent
        self.tables = {name: read_table(table_root / f"{name}.json") for name in TABLES}
        self._index = {
            name: {r["token"]: r for r in records} for name, records in self.tables.items()
        }

    def get(self, table: str, token: str) -> dict:
        """The record of ``table`` with ``token`` (``KeyError`` when there is none)."""
        return self._index[table][token]

    def make_reverse_index(self) -> None:
        """Decorate the records with the shortcuts of the module docstring (KeyError, TypeError
        when a reference or field is missing)."""
        for ann in self.tables["sample_annotation"]:
            instance = self.get("instance", ann["instance_token"])
            ann["category_name"] = self.get("category", instance["category_token"])["name"]
        for record in self.tables["sample_data"]:
            sensor = self.get("calibrated_sensor", record["calibrated_sensor_token"])
            record["channel"] = self.get("sensor", sensor["sensor_token"])["channel"]
        for sample in self.tables["sample"]:
            sample["data"], sample["anns"] = {}, []
        for record in self.tables["sample_data"]:
            if record["is_key_frame"]:
                self.get("sample", record["sample_token"])["data"][record["channel"]] = record[
                    "token"
                ]
        for ann in self.tables["sample_annotation"]:
            self.get("sample", ann["sample_token"])["anns"].append(ann["token"])
