"""``racbf demo``: the end-to-end pipeline on the embedded simulated traffic."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from racbf.cli.options import (
    ConfigOption,
    OverwriteOption,
    RecordOption,
    check_record,
    load_or_default,
    override,
)


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)


def demo(
    out: Annotated[Path, typer.Option("--out", help="Output folder D.")] = Path("racbf-demo"),
    quick: Annotated[bool, typer.Option("--quick", help="Fewer scenarios and epochs.")] = False,
    workers: Annotated[
        int | None, typer.Option("--workers", help="Parallel rollouts (Ray).", show_default="2")
    ] = None,
    seed: Annotated[
        int | None, typer.Option("--seed", help="Scenario and training seed.", show_default="0")
    ] = None,
    scenarios: Annotated[
        int | None, typer.Option("--scenarios", help="Override the scenario count.")
    ] = None,
    epochs: Annotated[
        int | None, typer.Option("--epochs", help="Override the training epochs.")
    ] = None,
    record: RecordOption = None,
    config: ConfigOption = None,
    overwrite: OverwriteOption = False,
) -> None:
    """Run the whole pipeline on embedded simulated traffic.

    Simulated traffic → data → trained γ → closed loop → forensics → surfaces
    → D/report.html (and D/config.yaml; with --record, a Rerun recording of
    the closed loop and the forensics).
    """
    from racbf.errors import RacbfError
    from racbf.pipelines.demo import DemoConfig, run_demo

    if quick and config is not None:
        raise RacbfError(f"{config}: --quick is a preset; put its sizes in the config instead")
    base = DemoConfig.quick() if quick else load_or_default(DemoConfig, config)
    cfg = override(base, "options", workers=workers, seed=seed, scenarios=scenarios, epochs=epochs)
    check_record(record, out, overwrite, [])
    run_demo(out, cfg, overwrite=overwrite, record=record)
