"""Benchmark: latency of γ through onnxruntime and through torch, alone and with the filter step.

    python bench/runtime.py [--pairs 8 32] [--repeats 2000] [--threads 1]

A state-only γ network (the default :class:`racbf.learn.config.TrainConfig`: no encoder, state
and lane features, F = 16; seeded random weights, the cost does not depend on them) is saved as
a run folder and exported with :func:`racbf.pipelines.export.export_model` into a temporary
folder. For P pairs it times, per call, ``model(features_i, features_j)`` (numpy ``[P, F]`` in,
``[P]`` out; feature computation excluded) of :class:`racbf.gamma.OnnxGammaModel` and of
:class:`racbf.learn.torch_gamma.TorchGammaModel`, both on ``--threads`` threads, and the whole
ego step: that γ call, then :class:`racbf.control.filter.SafetyFilter` (``learned``, fast
solver) with P neighbours drawn like bench/filter.py's traffic. Prints p50 and p99 in µs.

Then the filter as a component, one ego step of :class:`racbf.SafetyFilter` with P neighbours
and road rows on (a straight road 6 m to the ego's right and 12 m to its left, so the right
edge gives rows): its γ features, γ, pair, kink and road rows and the QP, numpy in and out,
with the settings of the export's ``model.json`` (the evaluation's acceleration cost).
Through onnxruntime this is ``racbf.SafetyFilter.load(export folder)``, which imports no
torch (tests/agents/test_torch_free.py); through torch, the run's network.

Last, the machine's own spread in the same run: p50 and p99 of :func:`fixed_work`, the same
numpy work every call, whose p99 / p50 is what the machine adds to any call's tail.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from filter import traffic

import racbf
from racbf import atomic
from racbf.config import config_to_yaml
from racbf.control.filter import FilterConfig, SafetyFilter
from racbf.gamma import OnnxGammaModel
from racbf.learn.checkpoint import save_state_dict
from racbf.learn.config import TrainConfig
from racbf.learn.model import GammaNet
from racbf.learn.torch_gamma import TorchGammaModel
from racbf.pipelines.export import export_model


def percentiles_us(fn, repeats: int) -> tuple[float, float]:
    """(p50, p99) of ``fn()``'s wall time in µs over ``repeats`` calls (after 20 warm-ups)."""
    for _ in range(20):
        fn()
    times = np.empty(repeats)
    for k in range(repeats):
        start = time.perf_counter()
        fn()
        times[k] = time.perf_counter() - start
    p50, p99 = np.percentile(times, [50, 99]) * 1e6
    return float(p50), float(p99)


def fixed_work() -> np.ndarray:
    """The machine's own spread: the same single-threaded numpy work every call (5 passes of
    tanh over a ``[64, 128]`` array, about as long as an ego step), whose calls differ only by
    what the machine does."""
    x = FIXED_X
    for _ in range(5):
        x = np.tanh(x * 1.5 + 0.1)
    return x


FIXED_X = np.random.default_rng(0).normal(size=(64, 128))


def models(root: Path, threads: int) -> tuple[OnnxGammaModel, TorchGammaModel]:
    """The onnxruntime and torch γ of one seeded run exported under ``root`` (the run folder
    ``root/run``, the export ``root/export``)."""
    config = TrainConfig()
    torch.manual_seed(0)
    run = root / "run"
    run.mkdir()
    save_state_dict(GammaNet(config.model, len(config.raster.channels)), run / "model.pt")
    atomic.write_text(run / "config.yaml", config_to_yaml(config))
    export_model(run, root / "export")
    return OnnxGammaModel(root / "export", threads=threads), TorchGammaModel.from_run(run)


def timings(models: dict[str, object], pairs: int, repeats: int) -> dict[str, tuple]:
    """(p50, p99) µs of each γ model alone and with the filter step, and of the step alone."""
    width = next(iter(models.values())).spec.size  # type: ignore[attr-defined]
    rng = np.random.default_rng(pairs)
    f_i, f_j = (rng.normal(size=(pairs, width)).astype(np.float32) for _ in range(2))
    states, ext, nbr, nbr_ext, mask, u_des = traffic(1, pairs)
    step = SafetyFilter(FilterConfig(mode="learned"))

    def ego_step(model) -> None:
        gamma_i, _ = model(f_i, f_j)
        step(states, ext, nbr, nbr_ext, mask, u_des, torch.from_numpy(gamma_i).unsqueeze(0))

    out = {}
    for name, model in models.items():
        out[f"γ {name}"] = percentiles_us(lambda m=model: m(f_i, f_j), repeats)
        out[f"γ {name} + filter step"] = percentiles_us(lambda m=model: ego_step(m), repeats)
    zeros = torch.zeros(1, pairs, dtype=torch.float64)
    out["filter step alone"] = percentiles_us(
        lambda: step(states, ext, nbr, nbr_ext, mask, u_des, zeros), repeats
    )
    return out


#: the road of the component step: x from −100 to 200 m, y from −6 to 12 m (ego at the origin)
ROAD = [np.array([[-100.0, -6.0], [200.0, -6.0], [200.0, 12.0], [-100.0, 12.0]])]


def component(models: dict[str, object], root: Path, pairs: int, repeats: int) -> dict[str, tuple]:
    """(p50, p99) µs of one :class:`racbf.SafetyFilter` step with road rows, per γ model: the
    filter a user loads (:meth:`racbf.SafetyFilter.load` of the export folder, whose settings
    it takes; the torch model of the run with the same settings)."""
    states, ext, nbr, nbr_ext, _, u_des = (t.numpy() for t in traffic(1, pairs))
    road = racbf.Road.from_polygons(ROAD)
    settings = racbf.SafetyFilter.load(root / "export").config
    out = {}
    for name, model in models.items():
        filt = racbf.SafetyFilter(gamma_model=model, config=settings)  # type: ignore[arg-type]

        def ego_step(f=filt) -> None:
            f.step(states[0], ext[0], nbr[0], nbr_ext[0], u_des[0], road=road)

        out[f"step, road rows, γ {name}"] = percentiles_us(ego_step, repeats)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, nargs="+", default=[8, 32])
    parser.add_argument("--repeats", type=int, default=2000)
    parser.add_argument("--threads", type=int, default=1, help="torch / onnxruntime threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    import onnxruntime

    with tempfile.TemporaryDirectory() as tmp:
        onnx_model, torch_model = models(Path(tmp), args.threads)
        print(
            f"torch {torch.__version__}, onnxruntime {onnxruntime.__version__}, "
            f"{args.threads} thread(s), F = {onnx_model.spec.size}, {args.repeats} calls each"
        )
        both = {"onnxruntime": onnx_model, "torch": torch_model}
        results = {p: timings(both, p, args.repeats) for p in args.pairs}
        for p in args.pairs:
            results[p].update(component(both, Path(tmp), p, args.repeats))
    fixed = percentiles_us(fixed_work, args.repeats)
    header = "".join(f"{f'P = {p} p50':>14s}{'p99':>10s}" for p in args.pairs)
    print(f"\nµs per call\n{'':34s}{header}")
    for name in results[args.pairs[0]]:
        cells = "".join(
            f"{results[p][name][0]:14.1f}{results[p][name][1]:10.1f}" for p in args.pairs
        )
        print(f"{name:34s}{cells}")
    print(
        f"\nthe machine's own spread, fixed numpy work (bench/runtime.py fixed_work): p50 "
        f"{fixed[0]:.0f} µs, p99 {fixed[1]:.0f} µs, p99 / p50 {fixed[1] / fixed[0]:.2f}"
    )


if __name__ == "__main__":
    main()
