"""The backup-flow barrier h of the paper (eq. 15) and its Lie derivatives.

Under the idle backup controller k_B = 0 (the paper's choice) the flow is closed-form:
p(τ) = p + v τ [cos θ, sin θ] with v, θ constant. With τ_k = k·dt, k = 0..K, K = round(T/dt),

    d_k   = sd(box_i(τ_k), box_j(τ_k)) − d̲                      (signed box distance)
    h_raw = −(1/κ) log Σ_k exp(−κ d_k)                           (soft-min, a lower bound of min_k d_k)
    h     = S tanh(h_raw / (2S))   (S > 0; S = 0 disables the saturation)

Since both headings are constant along the flow, the Minkowski sum of the two boxes is one fixed
octagon per pair (see :mod:`racbf.geometry`) and every sample is the signed distance of the point
q(τ) = (p_i − p_j) + τ (v_i e_i − v_j e_j), which moves on a line: each edge coordinate is affine in
τ. Gradients are analytic (Danskin's theorem through the soft-min), so no autograd graph is built.

:class:`BarrierConfig` and the compiled kernel (:mod:`racbf.barrier_kernel`, what the numpy
filter calls) need no torch; the tensor functions here import it when called.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from racbf.config import validate_finite
from racbf.dynamics import drift
from racbf.geometry import (
    Contact,
    Octagon,
    minkowski_octagon,
    signed_distance_from_edge_coordinates,
)

if TYPE_CHECKING:  # the torch path imports it when it runs: the numpy filter needs no torch
    import torch


@dataclass(frozen=True)
class BarrierConfig:
    """Parameters of h (paper Sec. V-A: T = 1 s, 100 Hz samples, d̲ = 0.4 m).

    Attributes:
        horizon: T, s.
        dt: sample spacing, s.
        d_min: d̲, m.
        softmin_kappa: κ of the log-sum-exp soft-min.
        saturation: S of h = S tanh(h_raw / 2S), as in the authors' released configuration; 0 = off.
        chunk_size: pairs processed at once by the torch path (memory stays linear in pairs).
        backend: ``"auto"`` (the compiled numba kernel for CPU tensors, torch elsewhere),
            ``"torch"`` or ``"numba"``. Both compute the same values; the torch path also runs on
            CUDA, and :func:`pairwise_barrier` uses it whenever autograd is needed.
    """

    horizon: float = 1.0
    dt: float = 0.01
    d_min: float = 0.4
    softmin_kappa: float = 20.0
    saturation: float = 5.0
    chunk_size: int = 16384
    backend: str = "auto"

    def __post_init__(self) -> None:
        validate_finite(self)
        if self.chunk_size < 1:
            raise ValueError(f"chunk_size must be ≥ 1, got {self.chunk_size}")
        if self.backend not in ("auto", "torch", "numba"):
            raise ValueError(f"backend must be 'auto', 'torch' or 'numba', got {self.backend!r}")
        if self.horizon <= 0 or self.dt <= 0 or self.softmin_kappa <= 0 or self.saturation < 0:
            raise ValueError("horizon, dt and softmin_kappa must be > 0 and saturation >= 0")

    @property
    def num_samples(self) -> int:
        """K + 1 with K = round(T / dt) (101 by default)."""
        return round(self.horizon / self.dt) + 1

    def sample_times(self, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """τ_k = k·dt, ``[K + 1]``."""
        import torch

        return torch.arange(self.num_samples, dtype=dtype, device=device) * self.dt


@dataclass(frozen=True)
class BarrierTerms:
    """h and its derivatives for a batch of pairs (i, j); every field has leading dims ``[...]``.

    Attributes:
        h: ``[...]``.
        grad_i: ∂h/∂x_i ``[..., 4]``.
        grad_j: ∂h/∂x_j ``[..., 4]``.
        lf_h: L_f h = ∂h/∂x_i f(x_i) + ∂h/∂x_j f(x_j) ``[...]``.
        lg_i_h: L_{g_i}h = ∂h/∂x_i g(x_i) ``[..., 2]``.
        lg_j_h: L_{g_j}h = ∂h/∂x_j g(x_j) ``[..., 2]``.
    """

    h: torch.Tensor
    grad_i: torch.Tensor
    grad_j: torch.Tensor
    lf_h: torch.Tensor
    lg_i_h: torch.Tensor
    lg_j_h: torch.Tensor

    def swapped(self) -> BarrierTerms:
        """The same terms seen from agent j (h is symmetric in the pair)."""
        return BarrierTerms(self.h, self.grad_j, self.grad_i, self.lf_h, self.lg_j_h, self.lg_i_h)


def _flatten_inputs(
    state_i: torch.Tensor, state_j: torch.Tensor, extent_i: torch.Tensor, extent_j: torch.Tensor
) -> tuple[torch.Size, list[torch.Tensor]]:
    """Check types and shapes, broadcast and flatten to ``[P, 4]`` / ``[P, 2]``.

    Values are checked by :func:`_check_values`, on whichever array the path computes with.
    """
    import torch

    tensors = {"state_i": state_i, "state_j": state_j, "extent_i": extent_i, "extent_j": extent_j}
    for name, tensor in tensors.items():
        if not isinstance(tensor, torch.Tensor) or not tensor.is_floating_point():
            raise ValueError(f"{name} must be a floating-point torch tensor")
        last = 4 if name.startswith("state") else 2
        if tensor.ndim == 0 or tensor.shape[-1] != last:
            raise ValueError(f"{name} must have shape [..., {last}], got {tuple(tensor.shape)}")
    if len({t.dtype for t in tensors.values()}) > 1:
        raise ValueError("state and extent tensors must share one dtype")
    batch = torch.broadcast_shapes(*(t.shape[:-1] for t in tensors.values()))
    flat = [t.expand(*batch, t.shape[-1]).reshape(-1, t.shape[-1]) for t in tensors.values()]
    return batch, flat


def _check_values(xi, xj, ei, ej, isfinite=None) -> None:
    """Raise ValueError for NaN/inf states or extents and non-positive extents.

    Works on torch tensors (``isfinite`` None: torch.isfinite) and (with ``isfinite=np.isfinite``)
    on numpy arrays alike.
    """
    if isfinite is None:
        import torch

        isfinite = torch.isfinite
    if not (bool(isfinite(xi).all()) and bool(isfinite(xj).all())):
        raise ValueError("state_i or state_j contains NaN or inf")
    if not (bool(isfinite(ei).all()) and bool(isfinite(ej).all())):
        raise ValueError("extent_i or extent_j contains NaN or inf")
    if not (bool((ei > 0).all()) and bool((ej > 0).all())):
        raise ValueError("box extents (length, width) must be > 0")


def _octagon_with_sample_axis(octagon: Octagon) -> Octagon:
    """Insert the sample axis: fields ``[P, 8, ...] -> [P, 1, 8, ...]``."""
    return Octagon(
        *(
            field.unsqueeze(1)
            for field in (
                octagon.start,
                octagon.tangent,
                octagon.normal,
                octagon.support,
                octagon.length,
                octagon.start_i,
                octagon.start_j,
            )
        )
    )


def _flow_distances(
    xi: torch.Tensor, xj: torch.Tensor, ei: torch.Tensor, ej: torch.Tensor, tau: torch.Tensor
) -> Contact:
    """Box signed distances along the idle backup flow for ``[P]`` pairs, fields ``[P, K, ...]``."""
    import torch

    heading_i, heading_j = xi[:, 3], xj[:, 3]
    octagon = minkowski_octagon(heading_i, heading_j, ei, ej)
    dir_i = torch.stack((torch.cos(heading_i), torch.sin(heading_i)), -1)
    dir_j = torch.stack((torch.cos(heading_j), torch.sin(heading_j)), -1)
    q0 = xi[:, :2] - xj[:, :2]
    rate = xi[:, 2:3] * dir_i - xj[:, 2:3] * dir_j  # dq/dτ
    rel0 = q0.unsqueeze(1) - octagon.start  # [P, 8, 2]
    offset0 = (rel0 * octagon.normal).sum(-1)
    along0 = (rel0 * octagon.tangent).sum(-1)
    offset_rate = (rate.unsqueeze(1) * octagon.normal).sum(-1)
    along_rate = (rate.unsqueeze(1) * octagon.tangent).sum(-1)
    t = tau.view(1, -1, 1)
    offset = torch.addcmul(offset0.unsqueeze(1), t, offset_rate.unsqueeze(1))  # [P, K, 8]
    along = torch.addcmul(along0.unsqueeze(1), t, along_rate.unsqueeze(1))
    return signed_distance_from_edge_coordinates(offset, along, _octagon_with_sample_axis(octagon))


def _soft_min_saturated(
    d: torch.Tensor, config: BarrierConfig
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """h ``[P]``, soft-min weights ``[P, K]`` (= ∂h_raw/∂d_k) and dh/dh_raw ``[P]``."""
    import torch

    kappa = config.softmin_kappa
    h_raw = -torch.logsumexp(-kappa * d, dim=-1) / kappa
    weights = torch.softmax(-kappa * d, dim=-1)
    if config.saturation > 0:
        squashed = torch.tanh(h_raw / (2.0 * config.saturation))
        return config.saturation * squashed, weights, 0.5 * (1.0 - squashed * squashed)
    return h_raw, weights, torch.ones_like(h_raw)


def pairwise_barrier(
    state_i: torch.Tensor,
    state_j: torch.Tensor,
    extent_i: torch.Tensor,
    extent_j: torch.Tensor,
    config: BarrierConfig = BarrierConfig(),
) -> torch.Tensor:
    """h_ij (eq. 15 with soft-min and saturation) for batched pairs.

    Args:
        state_i, state_j: ``[..., 4]`` (x, y, v, θ); extent_i, extent_j: ``[..., 2]`` (length,
            width); all broadcastable, float32 or float64, on any device.
    Returns:
        h ``[...]``. Differentiable by autograd (use :func:`barrier_terms` for analytic gradients).
    Raises:
        ValueError: NaN/inf inputs, non-positive extents, wrong shapes or mixed dtypes.
    """
    import torch

    needs_graph = torch.is_grad_enabled() and any(
        t.requires_grad for t in (state_i, state_j, extent_i, extent_j)
    )
    if not needs_graph and _use_kernel(state_i, config):
        return barrier_terms(state_i, state_j, extent_i, extent_j, config).h
    batch, (xi, xj, ei, ej) = _flatten_inputs(state_i, state_j, extent_i, extent_j)
    _check_values(xi, xj, ei, ej)
    tau = config.sample_times(xi.dtype, xi.device)
    out = []
    for start in range(0, xi.shape[0], config.chunk_size):
        sl = slice(start, start + config.chunk_size)
        d = _flow_distances(xi[sl], xj[sl], ei[sl], ej[sl], tau).sd - config.d_min
        out.append(_soft_min_saturated(d, config)[0])
    h = torch.cat(out) if out else xi.new_zeros(0)
    return h.reshape(batch)


def _terms_chunk(
    xi: torch.Tensor,
    xj: torch.Tensor,
    ei: torch.Tensor,
    ej: torch.Tensor,
    tau: torch.Tensor,
    config: BarrierConfig,
) -> torch.Tensor:
    """[h, grad_i (4), grad_j (4)] for one chunk, ``[P, 9]``."""
    import torch

    contact = _flow_distances(xi, xj, ei, ej, tau)
    h, weights, dh = _soft_min_saturated(contact.sd - config.d_min, config)
    wn = weights.unsqueeze(-1) * contact.normal  # [P, K, 2]
    n_sum = wn.sum(1)  # Σ w_k n_k
    m_sum = (wn * tau.view(1, -1, 1)).sum(1)  # Σ w_k τ_k n_k
    turn_i, turn_j = (weights * d for d in contact.heading_derivatives())
    heading_i, heading_j = xi[:, 3], xj[:, 3]
    ci, si = torch.cos(heading_i), torch.sin(heading_i)
    cj, sj = torch.cos(heading_j), torch.sin(heading_j)
    dv_i = ci * m_sum[:, 0] + si * m_sum[:, 1]
    dth_i = xi[:, 2] * (-si * m_sum[:, 0] + ci * m_sum[:, 1]) + turn_i.sum(1)
    dv_j = -(cj * m_sum[:, 0] + sj * m_sum[:, 1])
    dth_j = -xj[:, 2] * (-sj * m_sum[:, 0] + cj * m_sum[:, 1]) + turn_j.sum(1)
    grads = torch.stack(
        (n_sum[:, 0], n_sum[:, 1], dv_i, dth_i, -n_sum[:, 0], -n_sum[:, 1], dv_j, dth_j), -1
    ) * dh.unsqueeze(-1)
    return torch.cat((h.unsqueeze(-1), grads), -1)


def barrier_terms(
    state_i: torch.Tensor,
    state_j: torch.Tensor,
    extent_i: torch.Tensor,
    extent_j: torch.Tensor,
    config: BarrierConfig = BarrierConfig(),
) -> BarrierTerms:
    """h, ∂h/∂x_i, ∂h/∂x_j and the Lie derivatives L_f h, L_{g_i}h, L_{g_j}h (eqs. 3, 8).

    Shapes as in :func:`pairwise_barrier`; gradients are analytic and computed without autograd.
    For agent j's view of the pair, use :meth:`BarrierTerms.swapped` or swap the arguments.
    """
    import torch

    batch, (xi, xj, ei, ej) = _flatten_inputs(state_i, state_j, extent_i, extent_j)
    if _use_kernel(xi, config):
        return _unpack(_kernel_terms(xi, xj, ei, ej, config), batch)
    _check_values(xi, xj, ei, ej)
    tau = config.sample_times(xi.dtype, xi.device)
    with torch.no_grad():
        parts = [
            _terms_chunk(
                xi[s : s + config.chunk_size],
                xj[s : s + config.chunk_size],
                ei[s : s + config.chunk_size],
                ej[s : s + config.chunk_size],
                tau,
                config,
            )
            for s in range(0, xi.shape[0], config.chunk_size)
        ]
        packed = torch.cat(parts) if parts else xi.new_zeros(0, 9)
        lf_h = (packed[:, 1:5] * drift(xi)).sum(-1) + (packed[:, 5:9] * drift(xj)).sum(-1)
    return _unpack(torch.cat((packed, lf_h.unsqueeze(-1)), -1), batch)


def _unpack(packed: torch.Tensor, batch: torch.Size) -> BarrierTerms:
    """Rows (h, ∂h/∂x_i, ∂h/∂x_j, L_f h) ``[P, 10]`` -> :class:`BarrierTerms` with dims ``batch``."""
    grad_i, grad_j = packed[:, 1:5], packed[:, 5:9]
    return BarrierTerms(
        h=packed[:, 0].reshape(batch),
        grad_i=grad_i.reshape(*batch, 4),
        grad_j=grad_j.reshape(*batch, 4),
        lf_h=packed[:, 9].reshape(batch),
        lg_i_h=grad_i[:, 2:4].reshape(*batch, 2),  # g_i = [[0,0],[0,0],[1,0],[0,1]]
        lg_j_h=grad_j[:, 2:4].reshape(*batch, 2),
    )


def _use_kernel(like: torch.Tensor, config: BarrierConfig) -> bool:
    if config.backend == "torch":
        return False
    if like.device.type != "cpu":
        if config.backend == "numba":
            raise ValueError("the numba backend runs on CPU tensors only")
        return False
    return True


def _kernel_terms(
    xi: torch.Tensor, xj: torch.Tensor, ei: torch.Tensor, ej: torch.Tensor, config: BarrierConfig
) -> torch.Tensor:
    """``[P, 10]`` packed terms from the compiled kernel, in the inputs' dtype."""
    import torch

    from racbf.barrier_kernel import barrier_terms_packed

    xi_np, xj_np, ei_np, ej_np = (t.detach().double().numpy() for t in (xi, xj, ei, ej))
    _check_values(xi_np, xj_np, ei_np, ej_np, isfinite=np.isfinite)
    packed = barrier_terms_packed(
        xi_np,
        xj_np,
        ei_np,
        ej_np,
        config.num_samples - 1,
        config.dt,
        config.d_min,
        config.softmin_kappa,
        config.saturation,
    )
    return torch.from_numpy(packed).to(xi.dtype)
