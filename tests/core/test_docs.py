"""Every ```python block of README.md and docs/*.md runs as written.

Each block is executed on its own, in a fresh namespace, from an empty working folder that has
``../shared`` beside it (the repository's layout), so the blocks' relative data paths resolve.
A block preceded by ``<!-- needs: shared-data -->`` reads the shared data and skips without it;
one preceded by ``<!-- needs: export -->`` finds a ``racbf export`` folder named ``export`` in
its working folder (a seeded random state-only γ, exported by the real pipeline).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.conftest import SHARED_DATA

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCK = re.compile(
    r"^(?P<marker><!-- needs: (?P<needs>[\w-]+) -->\n)?```python\n(?P<code>.*?)^```$",
    re.MULTILINE | re.DOTALL,
)
NEEDS = {"shared-data", "export"}


def python_blocks(page: Path) -> list[tuple[str, str | None]]:
    """(code, what it needs or None) of each ```python block of ``page``, in order."""
    return [(m["code"], m["needs"]) for m in BLOCK.finditer(page.read_text(encoding="utf-8"))]


BLOCKS = [
    pytest.param(code, needs, id=f"{page.relative_to(ROOT)}-{k}")
    for page in PAGES
    for k, (code, needs) in enumerate(python_blocks(page))
]


def test_the_pages_have_blocks_and_known_markers():
    found = {page.name: python_blocks(page) for page in PAGES}
    assert len(found["README.md"]) >= 2  # the barrier and the filter quick starts
    assert {needs for blocks in found.values() for _, needs in blocks} <= NEEDS | {None}


def test_marked_and_unmarked_blocks_are_both_found():
    page = "text\n<!-- needs: shared-data -->\n```python\nx = 1\n```\n\n```python\ny = 2\n```\n"
    blocks = [(m["code"], m["needs"]) for m in BLOCK.finditer(page)]
    assert blocks == [("x = 1\n", "shared-data"), ("y = 2\n", None)]


@pytest.mark.parametrize(("code", "needs"), BLOCKS)
def test_block_runs(code, needs, tmp_path, monkeypatch):
    if needs == "shared-data" and not SHARED_DATA.is_dir():
        pytest.skip(f"shared data not found at {SHARED_DATA}")
    work = tmp_path / "work"
    work.mkdir()
    if SHARED_DATA.is_dir():
        (tmp_path / "shared").symlink_to(SHARED_DATA.parent, target_is_directory=True)
    if needs == "export":
        from racbf.learn.config import TrainConfig
        from racbf.pipelines.export import export_model
        from tests.learn.test_export import seeded_run

        export_model(seeded_run(tmp_path / "run", TrainConfig()), work / "export")
    monkeypatch.chdir(work)
    # the page's own code, run as a reader would paste it
    exec(compile(code, "<docs block>", "exec"), {"__name__": "__docs__"})  # noqa: S102


def test_the_readme_keeps_the_set_up_commands_ci_runs():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    setup = re.search(r"^```bash\n(.*?)^```$", readme, re.MULTILINE | re.DOTALL)
    assert setup is not None
    commands = [line.split("#")[0].strip() for line in setup[1].splitlines()]
    assert commands == ['pip install -e ".[all]"', "python3 -m pytest -q"]
