"""``racbf view FILE.rrd``: open a Rerun recording (``--record``) in the Rerun viewer."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Annotated

import typer

from racbf.errors import RacbfError


def register(app: typer.Typer) -> None:
    app.command("view")(view)


def view(
    file: Annotated[Path, typer.Argument(help="A recording written by --record FILE.rrd.")],
) -> None:
    """Open a recording of --record in the Rerun viewer.

    Spawns the viewer of the installed rerun-sdk (`rerun FILE.rrd`); it needs a
    display.
    """
    from racbf.viz.rerun_log import check_recording

    check_recording(file)
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise RacbfError(
            f"{file}: no display to open the viewer on (DISPLAY and WAYLAND_DISPLAY unset); "
            f"run `rerun {file}` where there is one"
        )
    code = subprocess.call([sys.executable, "-m", "rerun", str(file)])
    if code != 0:
        raise RacbfError(f"{file}: the Rerun viewer exited with status {code}")
