"""The barrier kernel gives the same bits whatever the process compiled before it.

Each child compiles the kernel into its own empty numba cache: one right after start-up, one
after a short closed-loop rollout has compiled the simulator's, the nominal driver's and the
filter's kernels first. Both print the sha256 of the raw rows of the same 20,000 random pairs
(a batch that runs the threaded loop, and 400 of them, the serial one). Built with fast-math
flags, the kernel gave the two children different last bits in 157 of the 20,000 pairs.
"""

from __future__ import annotations

import os
import subprocess
import sys

CHILD = r"""
import hashlib, sys
import numpy as np
if sys.argv[1] == "after-rollout":
    from racbf.agents.filtered import FilteredEgo
    from racbf.control import FilterConfig
    from racbf.sim.rollout import rollout
    from racbf.sim.scenarios import make_scenario_set
    rollout(make_scenario_set(1, 0, duration_s=0.5)[0], FilteredEgo(FilterConfig(), None))
from racbf.barrier_kernel import barrier_terms_packed
r = np.random.default_rng(0)
n = 20000
xi = np.c_[r.uniform(-5, 5, (n, 2)), r.uniform(0, 20, n), r.uniform(-3, 3, n)]
xj = np.c_[r.uniform(-5, 5, (n, 2)), r.uniform(0, 20, n), r.uniform(-3, 3, n)]
ei = np.c_[r.uniform(3, 6, n), r.uniform(1.5, 2.2, n)]
ej = ei[::-1].copy()
for rows in (400, n):
    out = barrier_terms_packed(xi[:rows], xj[:rows], ei[:rows], ej[:rows], 100, 0.01, 0.4, 20.0, 5.0)
    print(hashlib.sha256(out.tobytes()).hexdigest())
"""


def test_barrier_kernel_bits_do_not_depend_on_earlier_compilations(tmp_path):
    children = []
    for name in ("first", "after-rollout"):
        env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / name)}
        children.append(
            subprocess.Popen(
                [sys.executable, "-c", CHILD, name],
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
        )
    digests = []
    for child in children:
        out, err = child.communicate(timeout=600)
        assert child.returncode == 0, err[-2000:]
        digests.append(out.split())
    assert len(digests[0]) == 2
    assert digests[0] == digests[1]
