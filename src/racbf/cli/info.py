"""``racbf version``: print the package and torch versions and whether CUDA works."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    @app.command("version")
    def version() -> None:
        """Print the racbf and torch versions and whether CUDA works.

        One line: racbf X  torch Y  cuda=True|False (``torch none`` where PyTorch is not
        installed: the filter and an exported γ run without it).
        """
        import racbf

        try:
            import torch
        except ImportError:
            typer.echo(f"racbf {racbf.__version__}  torch none  cuda=False")
            return
        cuda = torch.cuda.is_available()
        typer.echo(f"racbf {racbf.__version__}  torch {torch.__version__}  cuda={cuda}")
