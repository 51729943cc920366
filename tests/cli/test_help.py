"""The help of every command opens with one short sentence, as ``racbf --help`` lists it."""

from __future__ import annotations

import inspect
import os
import subprocess
import sys

import typer

from racbf.cli.app import app

CLI = [sys.executable, "-c", "from racbf.cli import main; main()"]
LIMIT = 80  # characters of the first help line (typer lists the first paragraph)


def registered(group, prefix: tuple[str, ...] = ()):
    """(words, click command) of every command and group below ``group``."""
    for name, command in group.commands.items():
        yield (*prefix, name), command
        if hasattr(command, "commands"):
            yield from registered(command, (*prefix, name))


def first_paragraph(help_text: str | None) -> str:
    return inspect.cleandoc(help_text or "").split("\n\n")[0]


def test_every_command_opens_with_one_line_of_at_most_80_characters():
    commands = dict(registered(typer.main.get_command(app)))
    expected = {
        ("data", "prepare"),
        ("data", "show"),
        ("train",),
        ("responsibility",),
        ("evaluate",),
        ("forensics",),
        ("plot", "surface"),
        ("demo",),
        ("version",),
    }
    assert expected <= set(commands)
    for words, command in commands.items():
        first = first_paragraph(command.help)
        assert first, f"racbf {' '.join(words)} has no help"
        assert "\n" not in first, f"racbf {' '.join(words)}: first paragraph spans lines"
        assert len(first) <= LIMIT, f"racbf {' '.join(words)}: {len(first)} chars"


def test_the_listings_at_80_columns_keep_each_sentence_on_one_line():
    root = typer.main.get_command(app)
    groups = {(): root} | {w: c for w, c in registered(root) if hasattr(c, "commands")}
    env = {**os.environ, "COLUMNS": "80", "TERM": "dumb"}
    for words, group in groups.items():
        done = subprocess.run(
            [*CLI, *words, "--help"],
            check=False,
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
        assert done.returncode == 0, done.stderr
        lines = done.stdout.splitlines()
        assert max(len(line) for line in lines) <= 80
        for name, command in group.commands.items():
            sentence = first_paragraph(command.help)
            row = [line for line in lines if f" {name} " in line and sentence in line]
            assert row, f"racbf {' '.join((*words, name))}: {sentence!r} wrapped"
