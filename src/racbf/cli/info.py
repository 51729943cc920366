"""``racbf version``: print the package version and the devices torch can see."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command("version")
    def version() -> None:
        """Print the racbf version, the torch version and whether CUDA is available."""
        import torch

        import racbf

        cuda = torch.cuda.is_available()
        typer.echo(f"racbf {racbf.__version__}  torch {torch.__version__}  cuda={cuda}")
