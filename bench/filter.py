"""Benchmark: RA-CBF safety-filter latency per agent-step, and batched agents/s.

    python bench/filter.py [--neighbours 8 32] [--batch 256] [--repeats 300] [--threads 1]

Scenes look like traffic around an ego at the origin (heading +x, 10 m/s): neighbours within
±40 m × ±10 m, speeds 0–15 m/s, headings near the ego's or oncoming, car-sized boxes, float64.
Per agent-step (B = 1) it prints medians, in µs, of the barrier + constraint rows
(:func:`constraint_rows`), the QP alone with the fast solver and with the library baselines
(Clarabel, OSQP at their default tolerance 1e-8), and the whole filter (rows + QP) with the fast
solver and with Clarabel. γ inference is excluded from the filter and timed apart with the
project's own network (state-only MLP and the small-CNN raster encoder, untrained weights).
Batched, it filters ``--batch`` agents × 8 neighbours in one call and prints agents/s.
Road-boundary rows (:func:`racbf.control.road.road_rows`) are timed on a one-lane curve of
48 m radius (its boundary as the closed loop builds it), ego at 17 m/s on the centre line:
the straight flow at its two ends (as before the route's arc was added) against the default
(4 samples, straight and route arcs, the one with more room taken).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from racbf.control import FilterConfig, SafetyFilter, constraint_rows, solve_filter_qp

F64 = torch.float64


def traffic(batch: int, num: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Egos ``[B, 4]`` at the origin and ``[B, N, 4]`` neighbours around them (all used)."""
    g = torch.Generator().manual_seed(seed)
    states = torch.tensor([[0.0, 0.0, 10.0, 0.0]], dtype=F64).repeat(batch, 1)
    nbr = torch.empty(batch, num, 4, dtype=F64)
    nbr[..., 0] = 80.0 * torch.rand(batch, num, generator=g, dtype=F64) - 40.0
    nbr[..., 1] = 20.0 * torch.rand(batch, num, generator=g, dtype=F64) - 10.0
    nbr[..., 2] = 15.0 * torch.rand(batch, num, generator=g, dtype=F64)
    oncoming = torch.rand(batch, num, generator=g) < 0.3
    nbr[..., 3] = 0.2 * torch.randn(batch, num, generator=g, dtype=F64) + torch.pi * oncoming
    ext = torch.tensor([4.5, 1.9], dtype=F64)
    mask = torch.ones(batch, num, dtype=torch.bool)
    u_des = torch.tensor([[2.0, 0.05]], dtype=F64).repeat(batch, 1)
    return states, ext.expand(batch, 2), nbr, ext.expand(batch, num, 2), mask, u_des


def median_us(fn, repeats: int) -> float:
    fn()  # warm-up (numba compilation, caches)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e6 * statistics.median(times)


def per_agent(num: int, repeats: int) -> dict[str, float]:
    """Median µs per agent-step for each stage, ego alone with ``num`` neighbours."""
    states, ext, nbr, nbr_ext, mask, u_des = traffic(1, num)
    cfg = FilterConfig()
    rows = constraint_rows(states, ext, nbr, nbr_ext, mask, cfg)
    out = {
        "barrier + rows": median_us(
            lambda: constraint_rows(states, ext, nbr, nbr_ext, mask, cfg), repeats
        )
    }
    for solver in ("fast", "clarabel", "osqp"):
        out[f"QP {solver}"] = median_us(
            lambda s=solver: solve_filter_qp(u_des, rows.lg, rows.offset, mask, solver=s), repeats
        )
    for solver in ("fast", "clarabel"):
        filt = SafetyFilter(FilterConfig(solver=solver))
        out[f"filter ({solver})"] = median_us(
            lambda f=filt: f(states, ext, nbr, nbr_ext, mask, u_des), repeats
        )
    margin = SafetyFilter(FilterConfig(heading_margin=0.08))
    out["filter (fast, heading_margin)"] = median_us(
        lambda: margin(states, ext, nbr, nbr_ext, mask, u_des), repeats
    )
    # keep_braking: off, and on with a driver braking fully (its second QP wherever a row
    # needs slack)
    plain = SafetyFilter(FilterConfig(keep_braking=False))
    out["filter (fast, keep_braking off)"] = median_us(
        lambda: plain(states, ext, nbr, nbr_ext, mask, u_des), repeats
    )
    braking = u_des.clone()
    braking[:, 0] = cfg.bounds.accel[0]
    default = SafetyFilter(cfg)
    out["filter (fast, u_des braking fully)"] = median_us(
        lambda: default(states, ext, nbr, nbr_ext, mask, braking), repeats
    )
    out["(rows needing slack, braking)"] = float(
        (default(states, ext, nbr, nbr_ext, mask, braking).slack > 1e-6).sum()
    )
    out.update(gamma_stand_in(states, nbr, repeats))
    reach = (rows.lg.abs() * cfg.bounds.upper(rows.offset)).sum(-1)  # symmetric box
    out["(rows crossing the box)"] = float(
        ((rows.offset - reach < 0) & (rows.offset + reach > 0)).sum()
    )
    return out


def gamma_stand_in(states: torch.Tensor, nbr: torch.Tensor, repeats: int) -> dict[str, float]:
    """γ for the ego's N pairs with racbf's GammaNet (random weights) on the paper's state
    features (no lane look-up), µs."""
    from racbf.learn.model import GammaNet, ModelConfig, relative_features

    out = {}
    for encoder in ("none", "small_cnn"):
        cfg = ModelConfig(encoder=encoder, lane_features=False)
        net = GammaNet(cfg, in_channels=6).eval()
        raster = torch.zeros(1, 6, 64, 64) if net.uses_rasters else None
        num = nbr.shape[1]
        idx = torch.zeros(num, dtype=torch.long)

        def run(net=net, raster=raster, idx=idx, cfg=cfg):
            with torch.inference_mode():
                feats = relative_features(states[:, None].expand_as(nbr), nbr, cfg)[0].float()
                return net.scores(raster, idx, feats)

        out[f"gamma stand-in ({encoder})"] = median_us(run, repeats)
    return out


def road(repeats: int) -> dict[str, float]:
    """Median µs of the road rows of one ego on a curved lane (module docstring)."""
    import numpy as np

    from racbf.control.road import (
        RoadConfig,
        backup_arcs,
        boundary_segments,
        road_rows,
        segment_joints,
    )
    from racbf.data.route import Route
    from racbf.data.scene import SceneMap

    inner, width = 46.8, 3.2
    a = np.radians(np.linspace(-20.0, 160.0, 721))
    arc = np.stack((np.cos(a), np.sin(a)), -1)
    poly = np.concatenate(((inner + width) * arc, inner * arc[::-1]))
    route = Route((inner + width / 2) * arc, np.full(len(a), 30.0))
    seg = boundary_segments(SceneMap([poly]))
    joints = segment_joints(seg)
    state = np.array([[inner + width / 2, 0.0, 17.0, np.pi / 2]])
    extent = np.array([[4.5, 1.9]])
    before = RoadConfig(follow_route=False, samples=2)
    now = RoadConfig()

    def default() -> None:
        road_rows(state, extent, seg, 2.0, 1.0, now, backup_arcs(route, state, 1.0, now), joints)

    return {
        f"road rows, straight, 2 samples ({len(seg)} segments)": median_us(
            lambda: road_rows(state, extent, seg, 2.0, 1.0, before, None, joints), repeats
        ),
        "road rows, default (2 arcs, 4 samples)": median_us(default, repeats),
    }


def batched(batch: int, repeats: int) -> dict[str, float]:
    """Agents/s for ``batch`` agents × 8 neighbours in one call (and its stages)."""
    states, ext, nbr, nbr_ext, mask, u_des = traffic(batch, 8, seed=1)
    cfg = FilterConfig()
    rows = constraint_rows(states, ext, nbr, nbr_ext, mask, cfg)
    out = {}
    stages = {
        "barrier + rows": lambda: constraint_rows(states, ext, nbr, nbr_ext, mask, cfg),
        "QP fast": lambda: solve_filter_qp(u_des, rows.lg, rows.offset, mask),
        "QP clarabel": lambda: solve_filter_qp(
            u_des, rows.lg, rows.offset, mask, solver="clarabel"
        ),
        "filter (fast)": lambda: SafetyFilter(cfg)(states, ext, nbr, nbr_ext, mask, u_des),
        "filter (clarabel)": lambda: SafetyFilter(FilterConfig(solver="clarabel"))(
            states, ext, nbr, nbr_ext, mask, u_des
        ),
    }
    for name, fn in stages.items():
        out[name] = batch / (1e-6 * median_us(fn, repeats))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--neighbours", type=int, nargs="+", default=[8, 32])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), float64, "
        f"median of {args.repeats}"
    )
    results = {n: per_agent(n, args.repeats) for n in args.neighbours}
    print("\nper agent-step, µs (goal: filter ≤ 500 µs, γ apart)")
    print(f"{'stage':32s}" + "".join(f"{f'N = {n}':>12s}" for n in args.neighbours))
    for stage in results[args.neighbours[0]]:
        print(f"{stage:32s}" + "".join(f"{results[n][stage]:12.0f}" for n in args.neighbours))
    for n in args.neighbours:
        r = results[n]
        print(
            f"N = {n}: barrier + rows are {100 * r['barrier + rows'] / r['filter (fast)']:.0f}% "
            f"of the fast filter; fast QP {r['QP clarabel'] / r['QP fast']:.1f}x faster than "
            f"Clarabel; filter {r['filter (clarabel)'] / r['filter (fast)']:.1f}x"
        )
    print("\nroad-boundary rows of one ego, µs")
    for stage, value in road(args.repeats).items():
        print(f"{stage:48s}{value:12.0f}")
    reps = max(3, args.repeats // 30)
    print(f"\nbatched: {args.batch} agents × 8 neighbours in one call, agents/s (median of {reps})")
    for stage, rate in batched(args.batch, reps).items():
        print(f"{stage:32s}{rate:12.0f}")


if __name__ == "__main__":
    main()
