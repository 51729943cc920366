"""``racbf export``: a trained γ as ``gamma.onnx`` + ``model.json`` (runs without PyTorch)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from racbf.cli.options import ConfigOption, OverwriteOption, load_or_default


def register(app: typer.Typer) -> None:
    app.command("export")(export)


def export(
    model: Annotated[Path, typer.Option("--model", help="Run directory of `racbf train`.")],
    out: Annotated[
        Path, typer.Option("--out", help="Folder for gamma.onnx, model.json and config.yaml.")
    ],
    config: ConfigOption = None,
    overwrite: OverwriteOption = False,
) -> None:
    """Export a trained γ to ONNX, to run without PyTorch.

    The run must be state-only (encoder: none). Writes OUT/gamma.onnx, OUT/model.json
    (feature spec, filter and barrier configs, sha256 of the weights and of the graph) and
    OUT/config.yaml; load it with racbf.load_gamma_model(OUT)."""
    from racbf.pipelines.export import ExportConfig, export_model

    result = export_model(model, out, load_or_default(ExportConfig, config), overwrite)
    checked = (
        "not checked (onnxruntime missing)"
        if result.max_abs_diff is None
        else f"max |Δγ| {result.max_abs_diff:.2g} vs torch"
    )
    typer.echo(f"{result.features} features, {checked}")
    typer.echo(f"wrote {out / 'gamma.onnx'} (sha256 {result.sha256['gamma.onnx'][:16]}…)")
