"""The ``racbf`` command line: thin typer modules that parse, call a pipeline and print."""

from racbf.cli.app import app, main

__all__ = ["app", "main"]
