"""Command groups of the ``racbf`` CLI; each module has ``register(app: typer.Typer)``."""

from racbf.commands import data, demo, evaluate, forensics, info, learn

COMMAND_MODULES = [info, data, learn, evaluate, forensics, demo]
