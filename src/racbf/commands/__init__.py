"""Command groups of the ``racbf`` CLI; each module has ``register(app: typer.Typer)``."""

from racbf.commands import info

COMMAND_MODULES = [info]
