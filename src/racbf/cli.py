"""The ``racbf`` command line (typer).

Each command group lives in ``racbf/commands/<name>.py`` and exposes ``register(app)``;
heavy imports happen inside the commands so ``racbf --help`` stays fast.
"""

from __future__ import annotations

import sys

import typer

from racbf.errors import RacbfError

app = typer.Typer(
    name="racbf",
    help="Responsibility-aware control barrier functions: data, learning, filtering, forensics.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _register_all() -> None:
    from racbf.commands import COMMAND_MODULES

    for module in COMMAND_MODULES:
        module.register(app)


_register_all()


def main() -> None:
    """Entry point: run the app, turning :class:`RacbfError` into a one-line error."""
    try:
        app(standalone_mode=False)
    except RacbfError as err:
        print(f"racbf: error: {err}", file=sys.stderr)
        sys.exit(1)
    except typer.Exit as err:
        sys.exit(err.exit_code)
    except typer.Abort:
        print("racbf: aborted", file=sys.stderr)
        sys.exit(1)
    except Exception as err:  # click usage errors and the like
        import click

        if isinstance(err, click.ClickException):
            err.show()
            sys.exit(err.exit_code)
        raise


if __name__ == "__main__":
    main()
