import numpy as np
import pytest
import torch

from racbf.barrier import BarrierConfig, barrier_terms, pairwise_barrier
from racbf.dynamics import step
from tests.core.reference import barrier as reference_barrier


def _pairs(n, seed=0, dtype=torch.float64, spread=6.0):
    g = torch.Generator().manual_seed(seed)
    scale = torch.tensor([spread, spread, 6.0, 3.2], dtype=dtype)
    xi = torch.randn(n, 4, generator=g, dtype=dtype) * scale
    xj = torch.randn(n, 4, generator=g, dtype=dtype) * scale
    ext = torch.tensor([3.0, 1.0], dtype=dtype)
    ei = torch.rand(n, 2, generator=g, dtype=dtype) * ext + torch.tensor([2.0, 1.0], dtype=dtype)
    ej = torch.rand(n, 2, generator=g, dtype=dtype) * ext + torch.tensor([2.0, 1.0], dtype=dtype)
    return xi, xj, ei, ej


def test_default_config_is_the_papers():
    cfg = BarrierConfig()
    assert (cfg.horizon, cfg.dt, cfg.d_min, cfg.num_samples) == (1.0, 0.01, 0.4, 101)


@pytest.mark.parametrize("saturation", [5.0, 0.0])
def test_h_matches_explicit_rollout(saturation):
    xi, xj, ei, ej = _pairs(40, seed=3, spread=3.0)
    cfg = BarrierConfig(saturation=saturation)
    h = pairwise_barrier(xi, xj, ei, ej, cfg).numpy()
    ref = np.array(
        [
            reference_barrier(
                xi[k].numpy(), xj[k].numpy(), ei[k].numpy(), ej[k].numpy(), saturation=saturation
            )
            for k in range(40)
        ]
    )
    assert (ref < 0).sum() >= 5  # overlapping flows included
    np.testing.assert_allclose(h, ref, atol=1e-9)


def test_soft_min_is_a_lower_bound_of_the_true_minimum():
    xi, xj, ei, ej = _pairs(200, seed=4)
    cfg = BarrierConfig(saturation=0.0)
    h = pairwise_barrier(xi, xj, ei, ej, cfg)
    hard = pairwise_barrier(xi, xj, ei, ej, BarrierConfig(saturation=0.0, softmin_kappa=1e7))
    assert bool((h <= hard + 1e-9).all())
    assert bool((hard - h <= np.log(101) / cfg.softmin_kappa + 1e-9).all())


def test_symmetry():
    xi, xj, ei, ej = _pairs(300, seed=5)
    a = barrier_terms(xi, xj, ei, ej)
    b = barrier_terms(xj, xi, ej, ei)
    torch.testing.assert_close(a.h, b.h, atol=1e-12, rtol=0)
    torch.testing.assert_close(a.grad_i, b.grad_j, atol=1e-9, rtol=0)
    torch.testing.assert_close(a.lg_j_h, a.swapped().lg_i_h)


def test_gradients_match_finite_differences():
    xi, xj, ei, ej = _pairs(400, seed=6)
    terms = barrier_terms(xi, xj, ei, ej)
    eps = 1e-6
    for d in range(4):
        dx = torch.zeros_like(xi)
        dx[:, d] = eps
        fd_i = (pairwise_barrier(xi + dx, xj, ei, ej) - pairwise_barrier(xi - dx, xj, ei, ej)) / (
            2 * eps
        )
        fd_j = (pairwise_barrier(xi, xj + dx, ei, ej) - pairwise_barrier(xi, xj - dx, ei, ej)) / (
            2 * eps
        )
        # kinks (a tie between two closest features) are measure-zero: allow a handful
        assert ((fd_i - terms.grad_i[:, d]).abs() > 1e-5).sum() <= 2
        assert ((fd_j - terms.grad_j[:, d]).abs() > 1e-5).sum() <= 2
    assert terms.grad_i.abs().sum() > 1.0  # not trivially zero


def test_autograd_through_pairwise_barrier_matches_analytic():
    xi, xj, ei, ej = _pairs(100, seed=7)
    a, b = xi.clone().requires_grad_(), xj.clone().requires_grad_()
    pairwise_barrier(a, b, ei, ej).sum().backward()
    terms = barrier_terms(xi, xj, ei, ej)
    torch.testing.assert_close(a.grad, terms.grad_i, atol=1e-9, rtol=0)
    torch.testing.assert_close(b.grad, terms.grad_j, atol=1e-9, rtol=0)


def test_lie_derivatives_predict_the_change_of_h():
    xi, xj, ei, ej = _pairs(300, seed=8, spread=4.0)
    g = torch.Generator().manual_seed(9)
    ui = (torch.rand(300, 2, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([6.0, 1.0])
    uj = (torch.rand(300, 2, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([6.0, 1.0])
    terms = barrier_terms(xi, xj, ei, ej)
    dt = 1e-5  # simulate a short step forward and backward (central difference in time)
    h_plus = pairwise_barrier(step(xi, ui, dt), step(xj, uj, dt), ei, ej)
    h_minus = pairwise_barrier(step(xi, ui, -dt), step(xj, uj, -dt), ei, ej)
    measured = (h_plus - h_minus) / (2 * dt)
    predicted = terms.lf_h + (terms.lg_i_h * ui).sum(-1) + (terms.lg_j_h * uj).sum(-1)
    err = (measured - predicted).abs()
    assert (err < 1e-3).float().mean() > 0.99


def test_batched_shapes_and_broadcasting():
    xi, xj, ei, ej = _pairs(12, seed=10)
    terms = barrier_terms(xi.view(3, 4, 4), xj.view(3, 4, 4), ei[0], ej[0])
    assert terms.h.shape == (3, 4) and terms.grad_i.shape == (3, 4, 4)
    assert terms.lg_i_h.shape == (3, 4, 2)
    flat = barrier_terms(xi, xj, ei[0].expand(12, 2), ej[0].expand(12, 2))
    torch.testing.assert_close(terms.h.reshape(-1), flat.h)


def test_small_chunks_give_the_same_result():
    xi, xj, ei, ej = _pairs(50, seed=11)
    a = barrier_terms(xi, xj, ei, ej)
    b = barrier_terms(xi, xj, ei, ej, BarrierConfig(chunk_size=7))
    torch.testing.assert_close(a.grad_i, b.grad_i, atol=0, rtol=0)


def test_float32_agrees_with_float64():
    xi, xj, ei, ej = _pairs(500, seed=12)
    h64 = pairwise_barrier(xi, xj, ei, ej)
    h32 = pairwise_barrier(xi.float(), xj.float(), ei.float(), ej.float())
    assert h32.dtype == torch.float32
    assert (h32.double() - h64).abs().max() < 1e-3


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
def test_cuda_matches_cpu():
    xi, xj, ei, ej = _pairs(1000, seed=13)
    cpu = barrier_terms(xi, xj, ei, ej)
    gpu = barrier_terms(xi.cuda(), xj.cuda(), ei.cuda(), ej.cuda())
    torch.testing.assert_close(gpu.grad_i.cpu(), cpu.grad_i, atol=1e-9, rtol=0)


@pytest.mark.parametrize(
    "field,value",
    [("state_i", float("nan")), ("state_j", float("inf")), ("extent_i", 0.0), ("extent_j", -1.0)],
)
def test_bad_inputs_raise_a_clear_error(field, value):
    args = dict(zip(("state_i", "state_j", "extent_i", "extent_j"), _pairs(4)))
    args[field] = args[field].clone()
    args[field][1, 0] = value
    with pytest.raises(ValueError, match="NaN or inf|extents"):
        barrier_terms(**args)


def test_wrong_shape_raises():
    xi, xj, ei, ej = _pairs(3)
    with pytest.raises(ValueError, match=r"\[\.\.\., 4\]"):
        pairwise_barrier(xi[:, :3], xj, ei, ej)


def test_compiled_kernel_and_torch_path_agree():
    xi, xj, ei, ej = _pairs(3000, seed=14, spread=4.0)
    kernel = barrier_terms(xi, xj, ei, ej, BarrierConfig(backend="numba"))
    torch_path = barrier_terms(xi, xj, ei, ej, BarrierConfig(backend="torch"))
    for field in ("h", "grad_i", "grad_j", "lf_h"):
        torch.testing.assert_close(
            getattr(kernel, field), getattr(torch_path, field), atol=1e-9, rtol=0
        )
    k32 = barrier_terms(xi.float(), xj.float(), ei.float(), ej.float())
    assert k32.h.dtype == torch.float32


def _structured_traffic(n_per_scene=400, seed=21):
    """Pairs where the kernel's shortcuts matter: aligned lanes (zero-length octagon edges),
    right-angle crossings and head-on passes whose closest approach falls inside, at the start
    or at the end of the horizon, flows that run through an overlap, and headings on exact
    multiples of π/2 (the octagon's quadrant boundaries)."""
    g = np.random.default_rng(seed)
    quarter = np.pi / 2 * g.integers(-4, 5, n_per_scene)
    scenes = []
    for relative_heading in (0.0, np.pi / 2, np.pi, -np.pi / 2):
        xi = np.zeros((n_per_scene, 4))
        xj = np.zeros((n_per_scene, 4))
        xi[:, 3] = quarter
        xj[:, 3] = quarter + relative_heading
        along = g.uniform(-30.0, 30.0, n_per_scene)
        lateral = g.choice([0.0, 1.0, 2.2, 3.5], n_per_scene) * g.choice([-1.0, 1.0], n_per_scene)
        c, s = np.cos(quarter), np.sin(quarter)
        xj[:, 0], xj[:, 1] = c * along - s * lateral, s * along + c * lateral
        xi[:, 2] = g.uniform(0.0, 30.0, n_per_scene)
        xj[:, 2] = g.uniform(0.0, 30.0, n_per_scene)
        scenes.append((xi, xj))
    xi, xj = (np.concatenate(parts) for parts in zip(*scenes))
    ei = np.tile([4.5, 1.9], (len(xi), 1))
    ej = np.where(g.random((len(xi), 1)) < 0.5, [4.5, 1.9], [2.0, 2.0])
    return [torch.from_numpy(a) for a in (xi, xj, ei, ej)]


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"softmin_kappa": 2.0},
        {"softmin_kappa": 200.0, "saturation": 0.0},
        {"horizon": 2.0, "dt": 0.05, "d_min": 0.0},
    ],
)
def test_compiled_kernel_is_exact_on_structured_traffic(options):
    xi, xj, ei, ej = _structured_traffic()
    kernel = barrier_terms(xi, xj, ei, ej, BarrierConfig(backend="numba", **options))
    torch_path = barrier_terms(xi, xj, ei, ej, BarrierConfig(backend="torch", **options))
    for field in ("h", "grad_i", "grad_j", "lf_h"):
        torch.testing.assert_close(
            getattr(kernel, field), getattr(torch_path, field), atol=1e-9, rtol=0
        )
    # the set really has close approaches, overlaps and far pairs
    assert (kernel.h < 0).sum() > 50 and (kernel.h > 4).sum() > 50
    rows = range(0, len(xi), 97)
    cfg = BarrierConfig(**options)
    ref = [
        reference_barrier(
            xi[k].numpy(),
            xj[k].numpy(),
            ei[k].numpy(),
            ej[k].numpy(),
            horizon=cfg.horizon,
            dt=cfg.dt,
            d_min=cfg.d_min,
            kappa=cfg.softmin_kappa,
            saturation=cfg.saturation,
        )
        for k in rows
    ]
    np.testing.assert_allclose(kernel.h[list(rows)].numpy(), ref, atol=1e-9)


def test_rejects_unknown_backend():
    with pytest.raises(ValueError, match="backend"):
        BarrierConfig(backend="jax")
