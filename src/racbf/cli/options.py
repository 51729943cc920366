"""Options every running command shares: ``--config FILE`` and ``--overwrite``."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

import typer

from racbf.errors import RacbfError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")  # a config dataclass

ConfigOption = Annotated[
    Path | None,
    typer.Option(
        "--config",
        help="YAML file of the command's config (any key left out keeps "
        "its default; the run writes the full config it used to OUT/config.yaml).",
    ),
]
OverwriteOption = Annotated[
    bool, typer.Option("--overwrite", help="Replace a non-empty --out (never an input).")
]

RecordOption = Annotated[
    Path | None,
    typer.Option(
        "--record",
        metavar="FILE.rrd",
        help="Also write a Rerun recording of the run (open it with `racbf view FILE.rrd`; "
        "needs the viewer extra).",
    ),
]


def check_record(record: Path | None, out: Path | None, overwrite: bool, inputs: list[Any]) -> None:
    """Check ``--record FILE`` before the run: rerun-sdk installed, a ``.rrd`` file, not
    inside ``--out``, an existing one only with ``--overwrite``, never an input."""
    if record is None:
        return
    from racbf import atomic
    from racbf.viz.rerun_log import require_rerun

    require_rerun()
    if record.suffix != ".rrd":
        raise RacbfError(f"--record {record}: expected a FILE.rrd")
    if out is not None and record.resolve().is_relative_to(out.resolve()):
        raise RacbfError(f"--record {record}: inside --out {out}; record beside it")
    atomic.check_output_file(record, overwrite=overwrite, inputs=inputs, option="--record")


def load_or_default(cls: type[T], path: Path | None) -> T:
    """The config in ``path`` (see :mod:`racbf.config`), or ``cls()``."""
    from racbf.config import load_config

    return cls() if path is None else load_config(cls, path)


def override(config: T, where: str, **values: Any) -> T:
    """``config`` with the options the user passed (None: not passed); bad values are a
    one-line error naming ``where``."""
    from racbf.config import replace_from_mapping

    chosen = {k: v for k, v in values.items() if v is not None}
    return replace_from_mapping(config, chosen, where) if chosen else config


def positive(value: int, option: str) -> int:
    if value < 1:
        raise RacbfError(f"{option} must be at least 1, got {value}")
    return value
