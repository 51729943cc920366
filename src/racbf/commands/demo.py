"""``racbf demo``: the end-to-end pipeline on the embedded simulated traffic."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("demo")
    def demo(
        out: Path = typer.Option(Path("racbf-demo"), "--out", help="output directory D"),
        quick: bool = typer.Option(False, "--quick", help="fewer scenarios and epochs"),
        workers: int = typer.Option(2, "--workers", help="parallel rollouts (Ray)"),
        seed: int = typer.Option(0, "--seed"),
        scenarios: int = typer.Option(None, "--scenarios", help="override the scenario count"),
        epochs: int = typer.Option(None, "--epochs", help="override the training epochs"),
    ) -> None:
        """Simulated traffic → data → trained γ → closed loop → forensics → surfaces →
        D/report.html."""
        from dataclasses import replace

        from racbf.demo import DemoConfig, run_demo

        config = DemoConfig.quick() if quick else DemoConfig()
        overrides = {k: v for k, v in (("scenarios", scenarios), ("epochs", epochs)) if v}
        config = replace(config, workers=workers, seed=seed, **overrides)
        run_demo(out, config)
