"""Pairing ``--source`` with ``--path`` for ``racbf evaluate``."""

from __future__ import annotations

import pytest

from racbf.errors import RacbfError
from racbf.pipelines.evaluate import scenario_sources


def test_sources_pair_with_paths_in_order():
    assert scenario_sources([], []) == [("sim", None)]
    assert scenario_sources(["sim"], []) == [("sim", None)]
    assert scenario_sources(["av2", "commonroad"], ["A", "C"]) == [
        ("av2", "A"),
        ("commonroad", "C"),
    ]


@pytest.mark.parametrize(
    ("sources", "paths", "message"),
    [
        (["sim"], ["P"], "sim takes no --path"),
        (["sim", "av2"], ["P"], "cannot be mixed"),
        (["av2", "commonroad"], ["A"], "one --path per log --source"),
        (["av2"], [], "one --path per log --source"),
    ],
)
def test_bad_pairs_are_one_line_errors(sources, paths, message):
    with pytest.raises(RacbfError, match=message):
        scenario_sources(sources, paths)
