"""γ bounded by each agent's even share of the pair's CBF budget (``gamma_bound: even_share``):
the clip, its Σγ ≥ 0, the loss, training and its held-out counts, the annotation, the
filter and the export manifest, each against a computation written out here."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

import racbf
from racbf.barrier import barrier_terms
from racbf.constraints import VIOLATION_TOLERANCE, bounded_gamma, even_share
from racbf.data import pairs
from racbf.errors import RacbfError
from racbf.gamma import FeatureSpec
from racbf.learn.annotate import SceneGamma, annotate
from racbf.learn.config import TrainConfig
from racbf.learn.dataset import scene_samples
from racbf.learn.features import pair_features
from racbf.learn.loss import LossConfig, responsibility_loss
from racbf.learn.model import ModelConfig, feature_names
from racbf.learn.shards import MANIFEST, samples_current
from racbf.learn.torch_gamma import TorchGammaModel
from racbf.learn.train import fit
from tests.learn.scenes import traffic_scene

BOUNDED = ModelConfig(encoder="none", gamma_bound="even_share")


def clip(value: float, share: float) -> float:
    """γ clipped to [−|s|, |s|], written out."""
    return max(-abs(share), min(abs(share), value))


def test_the_clip_holds_gamma_within_the_even_share_both_ways():
    gamma = np.array([0.5, -0.5, 0.01, -0.3, 0.2])
    share = np.array([0.03, 0.03, 0.03, -0.1, -0.5])
    want = [clip(g, s) for g, s in zip(gamma, share, strict=True)]
    np.testing.assert_array_equal(bounded_gamma(gamma, share), want)
    got = bounded_gamma(torch.as_tensor(gamma), torch.as_tensor(share))
    assert isinstance(got, torch.Tensor)
    np.testing.assert_array_equal(got.numpy(), want)


def test_the_clip_keeps_every_nonnegative_sum_nonnegative():
    rng = np.random.default_rng(0)
    g_i, share = rng.normal(0, 1, 100_000), rng.normal(0, 0.3, 100_000)
    g_j = -g_i + np.abs(rng.normal(0, 0.2, 100_000)) * (rng.random(100_000) < 0.5)
    assert (g_i + g_j >= 0).all() and (g_i + g_j == 0).any()
    total = bounded_gamma(g_i, share) + bounded_gamma(g_j, share)
    assert (total >= 0).all()
    assert (np.abs(bounded_gamma(g_i, share)) <= np.abs(share)).all()


def test_the_loss_bounds_every_term_but_the_norm():
    cfg = LossConfig(lambda0=0.3, constraint_slope=0.1, sum_slope=0.01, lambda3=0.2)
    gen = torch.Generator().manual_seed(5)
    g_i, g_j, c_i, c_j = (torch.randn(13, generator=gen, dtype=torch.float64) for _ in range(4))
    share = 0.2 * torch.randn(13, generator=gen, dtype=torch.float64)

    def h(z: float, slope: float) -> float:
        return z if z > 0 else slope * z

    n = 13
    b_i = [clip(g, s) for g, s in zip(g_i.tolist(), share.tolist(), strict=True)]
    b_j = [clip(g, s) for g, s in zip(g_j.tolist(), share.tolist(), strict=True)]
    raw = g_i.tolist() + g_j.tolist()
    norm = math.sqrt(sum(g * g for g in raw) / (2 * n))
    cons = sum(h(b_i[k] - c_i[k].item(), 0.1) + h(b_j[k] - c_j[k].item(), 0.1) for k in range(n))
    sums = sum(h(-(b_i[k] + b_j[k]), 0.01) for k in range(n))
    like = -sum(b_i[k] + b_j[k] for k in range(n))
    want = cfg.lambda0 * norm + (cons + 10.0 * sums + cfg.lambda3 * like) / n
    got = responsibility_loss(g_i, g_j, c_i, c_j, cfg, share=share)
    assert got.total.item() == pytest.approx(want, rel=1e-12)
    assert got.norm.item() == pytest.approx(norm, rel=1e-12)
    clipped = sum(abs(g) > abs(s) for g, s in zip(raw, share.tolist() * 2, strict=True))
    assert clipped > 0  # the draw exercises the clip
    unbounded = responsibility_loss(g_i, g_j, c_i, c_j, cfg).total.item()
    assert unbounded != pytest.approx(want, rel=1e-6)


@pytest.fixture(scope="module")
def bounded_run(tmp_path_factory):
    """A run with ``gamma_bound: even_share`` and a likelihood weight large enough that γ
    climbs past the even share of many pairs: (run, scenes, rows, metrics)."""
    run = tmp_path_factory.mktemp("bounded") / "run"
    scenes = [traffic_scene(k, agents=4, steps=10) for k in range(3)]
    rows = [pairs(s) for s in scenes]
    config = TrainConfig(
        model=BOUNDED,
        loss=LossConfig(lambda3=0.5),
        epochs=3,
        steps_per_batch=4,
        step_stride=1,
    )
    metrics = fit(scenes, rows, run, config, progress=False)
    return run, scenes, rows, metrics


def held_out_gamma(run, scene, rows):
    """(raw γ_i, γ_j, c_i, c_j, share) of the pairs ``rows`` of ``scene``, float32 samples
    and the run's network, no bound applied."""
    model = TorchGammaModel.from_run(run)
    samples = scene_samples(scene, 0, rows, BOUNDED)
    r = torch.as_tensor(rows)
    f_i, f_j = pair_features(scene, r[:, 0], r[:, 1], r[:, 2], BOUNDED)
    g_i, g_j = model(f_i.numpy(), f_j.numpy())
    return g_i, g_j, samples.c_i.numpy(), samples.c_j.numpy(), samples.share.numpy()


def test_held_out_figures_count_the_bounded_gamma(bounded_run):
    run, scenes, rows, metrics = bounded_run
    held = metrics["validation_recordings"]
    k = [s.scene_id for s in scenes].index(held[0].split(":", 1)[1])
    g_i, g_j, c_i, c_j, share = held_out_gamma(run, scenes[k], rows[k])
    s = share.astype(np.float64)
    b_i = np.array([clip(g, v) for g, v in zip(g_i, s, strict=True)])
    b_j = np.array([clip(g, v) for g, v in zip(g_j, s, strict=True)])
    assert (np.abs(g_i) > np.abs(s)).any() or (np.abs(g_j) > np.abs(s)).any()
    tol = VIOLATION_TOLERANCE
    learned = (c_i - b_i.astype(np.float32) < -tol).sum() + (
        c_j - b_j.astype(np.float32) < -tol
    ).sum()
    unbounded = (c_i - g_i.astype(np.float32) < 0).sum() + (c_j - g_j.astype(np.float32) < 0).sum()
    assert learned != unbounded  # the bound changes the count on these pairs
    rates = metrics["validation_constraint_violation"]
    assert rates["learned"] == pytest.approx(learned / (2 * len(rows[k])))
    assert metrics["validation_constraints"] == 2 * len(rows[k])


def test_the_annotation_writes_the_gamma_in_force(bounded_run):
    run, scenes, rows, _ = bounded_run
    g_i, g_j, _, _, share = held_out_gamma(run, scenes[0], rows[0])
    table = annotate(SceneGamma(TorchGammaModel.from_run(run)), scenes[0], rows[0])
    s = share.astype(np.float64)
    want_i = np.array([clip(g, v) for g, v in zip(g_i, s, strict=True)])
    np.testing.assert_allclose(table["gamma_i"], want_i, atol=1e-6)
    np.testing.assert_allclose(
        table["gamma_j"], [clip(g, v) for g, v in zip(g_j, s, strict=True)], atol=1e-6
    )
    np.testing.assert_allclose(table["constraint_i"], table["even_split_i"] - want_i, atol=1e-6)


class ConstantGamma:
    """A γ model of one's own (racbf.GammaModel): γ_i = ``value`` for every pair, on the
    default 16 feature columns, bounded as ``bound`` says."""

    def __init__(self, value: float, bound: str):
        self.value = value
        names = feature_names(ModelConfig())
        self._spec = FeatureSpec(names, 10.0, 10.0, gamma_bound=bound)

    @property
    def spec(self) -> FeatureSpec:
        return self._spec

    def __call__(self, features_i, features_j):
        count = len(features_i)
        return np.full(count, self.value), np.full(count, -self.value)


CAR = np.array([4.5, 1.9])
EGO = np.array([0.0, 0.0, 0.3, 0.0])
# stopped a metre ahead in the lane (a queue), and a car moving away in the next lane
OTHERS = np.array([[5.5, 0.2, 0.0, 0.0], [10.0, 3.5, 12.0, 0.0]])


def test_the_filter_uses_the_gamma_in_force_of_a_bounded_model():
    model = ConstantGamma(0.4, "even_share")
    assert isinstance(model, racbf.GammaModel)
    f = racbf.SafetyFilter(mode="learned", gamma_model=model, kink_margin=-1.0)
    assert f.config.gamma_bound == "even_share"  # the model's own
    u_des = np.array([1.0, 0.0])
    out = f.step(EGO, CAR, OTHERS, np.tile(CAR, (2, 1)), u_des)
    t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64))
    terms = barrier_terms(t(EGO).expand(2, 4), t(OTHERS), t(CAR).expand(2, 2), t(CAR).expand(2, 2))
    share = (0.5 * (0.5 * terms.h + terms.lf_h)).numpy()
    want = np.array([clip(0.4, s) for s in share])
    assert (np.abs(share) < 0.4).any()  # the bound binds on one pair at least
    np.testing.assert_allclose(out.gamma, want, atol=1e-9)
    value = (terms.lg_i_h.numpy() * out.u).sum(-1) + share - want
    np.testing.assert_allclose(out.constraint, value, atol=1e-9)
    # the same model unbounded: the raw γ
    free = racbf.SafetyFilter(
        mode="learned", gamma_model=ConstantGamma(0.4, "none"), kink_margin=-1.0
    ).step(EGO, CAR, OTHERS, np.tile(CAR, (2, 1)), u_des)
    np.testing.assert_allclose(free.gamma, [0.4, 0.4])
    with pytest.raises(ValueError, match="the γ model's own"):
        racbf.SafetyFilter(mode="learned", gamma_model=model, gamma_bound="none")


def test_the_export_manifest_carries_the_bound(bounded_run, tmp_path):
    from racbf.pipelines.export import export_model

    run = bounded_run[0]
    export_model(run, tmp_path / "export")
    manifest = json.loads((tmp_path / "export" / "model.json").read_text())
    assert manifest["features"]["gamma_bound"] == "even_share"
    assert manifest["filter"]["gamma_bound"] == "even_share"
    f = racbf.SafetyFilter.load(tmp_path / "export")
    assert f.config.gamma_bound == "even_share"
    assert racbf.SafetyFilter.load(run).config.gamma_bound == "even_share"


def test_feature_specs_read_the_bound_and_default_to_none():
    spec = FeatureSpec(("a", "b"), 10.0, 10.0, gamma_bound="even_share")
    assert FeatureSpec.from_json(spec.to_json(), "x") == spec
    old = {k: v for k, v in spec.to_json().items() if k != "gamma_bound"}
    assert FeatureSpec.from_json(old, "x").gamma_bound == "none"
    with pytest.raises(RacbfError, match="gamma_bound"):
        FeatureSpec.from_json({**old, "gamma_bound": "half"}, "m.json")
    with pytest.raises(ValueError, match="gamma_bound"):
        ModelConfig(gamma_bound="half")


def test_the_every_user_preset_bounds_gamma_and_the_default_does_not():
    assert TrainConfig.every_user().model.gamma_bound == "even_share"
    assert TrainConfig().model.gamma_bound == "none"
    assert TrainConfig.paper().model.gamma_bound == "none"


def test_samples_of_the_version_before_the_even_share_are_written_anew(tmp_path):
    folder = tmp_path / "samples"
    folder.mkdir()
    (folder / MANIFEST).write_text(json.dumps({"format": "racbf-samples", "version": 1}))
    assert not samples_current(folder)
    (folder / MANIFEST).write_text(json.dumps({"format": "racbf-samples", "version": 2}))
    assert samples_current(folder)
    assert not samples_current(tmp_path / "none")


def test_the_even_share_is_half_the_budget():
    t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64))
    terms = barrier_terms(t(EGO)[None], t(OTHERS[:1]), t(CAR)[None], t(CAR)[None])
    value = 0.5 * (0.5 * terms.h + terms.lf_h)
    assert torch.equal(even_share(terms, 0.5), value)


def test_the_forensics_and_the_surfaces_judge_with_the_gamma_in_force():
    from racbf.forensics.crashes import Crash
    from racbf.forensics.verdict import VerdictConfig, constraint_series
    from racbf.viz.surfaces import SurfaceConfig, responsibility_surface

    scene = traffic_scene(3, agents=2, steps=12)
    steps = np.arange(12)
    crash = Crash(scene.scene_id, 0, 1, 11, 1.1, 0.1, 0.1, 1)
    t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64))
    x, e = t(scene.states), t(scene.extents)
    terms = barrier_terms(x[0], x[1], e[0].expand(12, 2), e[1].expand(12, 2))
    share = (0.5 * (0.5 * terms.h + terms.lf_h)).numpy()
    g = np.full(12, 1.6)
    bound = constraint_series(scene, crash, steps, g, -g, VerdictConfig(gamma_bound="even_share"))
    np.testing.assert_allclose(bound["gamma"][:, 0], [clip(1.6, s) for s in share])
    np.testing.assert_allclose(bound["gamma"][:, 1], [clip(-1.6, s) for s in share])
    assert (np.abs(share) < 1.6).any() and (np.abs(share) > 1.6).any()
    free = constraint_series(scene, crash, steps, g, -g, VerdictConfig())
    np.testing.assert_array_equal(free["gamma"][:, 0], g)
    np.testing.assert_allclose(
        free["constraint"] - bound["constraint"], bound["gamma"] - free["gamma"], atol=1e-12
    )

    def constant(scene, t_idx, i_idx, j_idx):
        return np.full(len(t_idx), 0.9), np.full(len(t_idx), -0.9)

    cfg = SurfaceConfig(speeds=(5.0,), half_width=10.0, resolution=2.0)
    raw = responsibility_surface("two_lane", 5.0, constant, cfg)
    held = responsibility_surface(
        "two_lane", 5.0, constant, cfg, VerdictConfig(gamma_bound="even_share")
    )
    seen = np.isfinite(raw.gamma)
    assert seen.any() and (raw.gamma[seen] == 0.9).all()
    assert (np.abs(held.gamma[seen]) <= 0.9).all() and (held.gamma[seen] < 0.9).any()


def test_a_constraint_counts_as_violated_below_the_tolerance_only():
    from racbf.learn.loss import violation_counts

    # agent k at its bound: its constraint is L_gk h·u_k, the round-off of a stopped input
    value = torch.tensor([-1e-10, -1e-8, 0.0, float("nan")], dtype=torch.float64)
    zero = torch.zeros(4, dtype=torch.float64)
    gamma = torch.tensor([0.03, -0.03, -1e-10, 0.0], dtype=torch.float64)
    counts = violation_counts(gamma, -gamma, value + gamma, value - gamma, value, zero)
    assert int(counts["learned"]) == 2 * 2  # −1e-8 and NaN from each agent
    assert int(counts["worst_case"]) == 2
    assert int(counts["sum_negative"]) == 0  # Σγ = 0 exactly: the sum test has no tolerance
