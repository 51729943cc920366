"""The background warm-up compiles what the library then calls: after ``python -m racbf.pipelines.warmup``
a process that computes barrier terms (few pairs and many), runs a filtered rollout and solves
its QPs adds nothing to numba's cache."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from racbf.pipelines.warmup import background_warmup

USE = """
import torch
from racbf.barrier import barrier_terms
from racbf.agents.filtered import FilteredEgo
from racbf.control.filter import FilterConfig
from racbf.sim.rollout import rollout
from racbf.sim.scenarios import ScenarioSpec, make_scenario_set

for pairs in (3, 600):
    xi = torch.tensor([[0.0, 0.0, 10.0, 0.0]]).repeat(pairs, 1)
    xj = torch.tensor([[15.0, 1.0, 5.0, 0.3]]).repeat(pairs, 1)
    e = torch.tensor([[4.5, 1.9]]).repeat(pairs, 1)
    barrier_terms(xi, xj, e, e)
spec = make_scenario_set(3, 0)[2]
rollout(ScenarioSpec(spec.kind, spec.seed, duration_s=2.0), FilteredEgo(FilterConfig(mode="even_split")))
"""


def _cached(folder: Path) -> set[str]:
    return {p.name for p in folder.rglob("*.nbc")}


def test_the_warmup_compiles_every_kernel_signature_the_library_uses(tmp_path: Path) -> None:
    pytest.importorskip("highway_env")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    subprocess.run(
        [sys.executable, "-m", "racbf.pipelines.warmup"], env=env, check=True, timeout=900
    )
    warmed = _cached(tmp_path)
    for kernel in (
        "barrier_kernel._terms_loop-",
        "barrier_kernel._terms_loop_parallel-",
        "fast_qp._solve_all-",
        "road_kernel.arc_rows-",
        "road_kernel.near_segments-",
    ):
        assert any(name.startswith(kernel) for name in warmed), kernel
    subprocess.run([sys.executable, "-c", USE], env=env, check=True, timeout=900)
    assert _cached(tmp_path) == warmed


def test_a_warmup_still_running_is_stopped_with_its_context() -> None:
    with background_warmup() as child:
        assert child is not None and child.poll() is None  # it takes seconds to import
    assert child.poll() is not None
