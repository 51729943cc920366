"""The responsibility-learning loss (eq. 11 with the maximum-likelihood regulariser, eq. 13).

For a batch of B pairs (x, u) with agents k ∈ {i, j}, c_k = L_{g_k}h·u_k + ½(α h + L_f h)
(eq. 8, N = 2) and learned γ_k:

    ℒ = λ0 ‖γ‖ + λ1 Σ_pairs Σ_k H_ℓ1(γ_k − c_k) + λ2 Σ_pairs H_ℓ2(−(γ_i + γ_j)) − λ3 Σ_pairs Σ_k γ_k

with the hinge H_ℓ(z) = max(z, ℓ z) (ℓ = 0: the paper's [z]₊; ℓ > 0: the "leaky hinge" of the
authors' released code, ℓ1 = 0.1 on the constraint term, ℓ2 = 0.01 on the Σγ term).

Reduction: every Σ over the batch is divided by B (a per-pair mean, so the weights do not depend
on the batch size), and ‖γ‖ is the root mean square of the 2B values, the batch-size-free form of
the Euclidean norm.

Class-balanced pairs (:func:`balance_weights`, ``TrainConfig.balance_power`` β): each pair's
terms are multiplied by the weight w_g of its agent-type pair g, w_g ∝ n_g^−β with n_g the
training pairs of type pair g, scaled so that the mean weight over the training pairs is 1
(Σ_g n_g w_g = N). The batch mean of the weighted terms is then an unbiased estimate of the
loss in which type pair g carries the share n_g^{1−β} / Σ_g' n_g'^{1−β}: β = 0 is the paper's
loss, β = 1 gives every type pair the same share.

Bounded γ (``gamma_bound: even_share``, :func:`racbf.constraints.bounded_gamma`): the
constraint, Σγ and likelihood terms take γ̃_k = clip(γ_k, ±|½(α h + L_f h)|), the γ that is
used; the norm term takes the network's γ_k, so that where the clip holds γ̃ at the bound the
norm still pulls the network's output back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from racbf.config import validate_finite
from racbf.constraints import VIOLATION_TOLERANCE, bounded_gamma


@dataclass(frozen=True)
class LossConfig:
    """Loss weights (paper Sec. V-B: λ1 = 1, λ2 = 10, λ3 = 0.01, α = 0.5; here λ3 = 0.0025).

    λ3 / λ1 sets how far γ is pushed up into the demonstrations' constraint values: at the
    optimum of the hinge, γ_k sits near the λ3/λ1 quantile of c_k given the features, so a
    larger λ3 buys larger shares with more violated held-out constraints. On the shared real
    corpus λ3 = 0.0025 held learned ÷ even-split violation at 1.04–1.05 against 1.14 for the
    paper's 0.01 (README, "Learning γ"); :meth:`racbf.learn.config.TrainConfig.paper` keeps 0.01.

    Attributes:
        lambda0: weight of ‖γ‖ (the paper writes 1; the authors' code leaves the term out).
        lambda1, lambda2, lambda3: constraint, Σγ ≥ 0 and maximum-likelihood weights.
        alpha: α of the class-K function α(h) = α h in c_k.
        constraint_slope: ℓ of the hinge on γ_k − c_k (0: hinge).
        sum_slope: ℓ of the hinge on −Σγ (0: hinge).
    """

    lambda0: float = 0.0
    lambda1: float = 1.0
    lambda2: float = 10.0
    lambda3: float = 0.0025
    alpha: float = 0.5
    constraint_slope: float = 0.0
    sum_slope: float = 0.0

    def __post_init__(self) -> None:
        validate_finite(self)
        weights = (self.lambda0, self.lambda1, self.lambda2, self.lambda3, self.alpha)
        if any(w < 0 for w in weights):
            raise ValueError("loss weights and alpha must be ≥ 0")
        if not (0 <= self.constraint_slope < 1 and 0 <= self.sum_slope < 1):
            raise ValueError("hinge slopes must lie in [0, 1)")


@dataclass(frozen=True)
class LossTerms:
    """The loss and its parts (scalars): ``total``, ``norm``, ``constraint``, ``sum``,
    ``likelihood`` (the λ3 part, −mean Σγ), each before its weight except ``total``."""

    total: torch.Tensor
    norm: torch.Tensor
    constraint: torch.Tensor
    sum: torch.Tensor
    likelihood: torch.Tensor


def hinge(z: torch.Tensor, slope: float) -> torch.Tensor:
    """H_ℓ(z) = max(z, ℓ z): ``[...] -> [...]`` (ℓ = 0 is [z]₊)."""
    return torch.maximum(z, slope * z)


def balance_weights(counts: np.ndarray, power: float) -> np.ndarray:
    """Per-class weights w_g ∝ n_g^−β of classes with ``counts [G]`` samples n_g (β =
    ``power`` ∈ [0, 1]), scaled so that Σ_g n_g w_g = Σ_g n_g (mean weight 1 per sample):
    ``[G]`` float64; a class without samples gets weight 0."""
    counts = np.asarray(counts, dtype=np.float64)
    if counts.ndim != 1 or (counts < 0).any():
        raise ValueError("counts must be a 1-D array of non-negative sample counts")
    if not 0.0 <= power <= 1.0:
        raise ValueError(f"the balance power must lie in [0, 1], got {power}")
    present = counts > 0
    weights = np.zeros_like(counts)
    weights[present] = counts[present] ** -power
    total = float((counts * weights).sum())
    return weights * (counts.sum() / total) if total > 0 else weights


def responsibility_loss(
    gamma_i: torch.Tensor,
    gamma_j: torch.Tensor,
    c_i: torch.Tensor,
    c_j: torch.Tensor,
    config: LossConfig = LossConfig(),
    penalised_sum: torch.Tensor | None = None,
    weight: torch.Tensor | None = None,
    share: torch.Tensor | None = None,
) -> LossTerms:
    """ℒ of the module docstring for ``[B]`` pairs (γ and c of agents i and j).

    ``penalised_sum [B]`` is what the λ2 term penalises below 0 (default γ_i + γ_j); the
    projected pair output passes the raw scores' sum s_i + s_j here, since its γ_i + γ_j is
    never negative and gives the scores no gradient where s_i + s_j < 0. ``weight [B]``
    multiplies each pair's terms before the batch means (:func:`balance_weights`; default 1).
    ``share [B]``, the pairs' ½(α h + L_f h), bounds γ in every term but the norm (module
    docstring); None: unbounded (the paper).
    """
    gamma = torch.cat((gamma_i, gamma_j))
    if share is not None:
        gamma_i, gamma_j = bounded_gamma(gamma_i, share), bounded_gamma(gamma_j, share)
    total_gamma = gamma_i + gamma_j
    penalised_sum = total_gamma if penalised_sum is None else penalised_sum

    def mean(per_pair: torch.Tensor) -> torch.Tensor:
        return per_pair.mean() if weight is None else (weight * per_pair).mean()

    squares = gamma.square() if weight is None else gamma.square() * torch.cat((weight, weight))
    norm = squares.mean().add(1e-12).sqrt()
    constraint = mean(
        hinge(gamma_i - c_i, config.constraint_slope)
        + hinge(gamma_j - c_j, config.constraint_slope)
    )
    sum_term = mean(hinge(-penalised_sum, config.sum_slope))
    likelihood = -mean(total_gamma)
    total = (
        config.lambda0 * norm
        + config.lambda1 * constraint
        + config.lambda2 * sum_term
        + config.lambda3 * likelihood
    )
    return LossTerms(total, norm, constraint, sum_term, likelihood)


def violation_counts(
    gamma_i: torch.Tensor,
    gamma_j: torch.Tensor,
    c_i: torch.Tensor,
    c_j: torch.Tensor,
    worst_i: torch.Tensor,
    worst_j: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """Agent-constraints < 0 among the 2B of a batch (Table 1, row 1), as counts.

    ``learned``: c_k − γ_k < 0 (eq. 8); ``even_split``: c_k < 0 (γ ≡ 0); ``worst_case``: eq. 6
    values ``worst_k`` < 0; ``sum_negative``: pairs with γ_i + γ_j < 0; ``constraints``: 2B.
    A constraint value counts as < 0 below −:data:`racbf.constraints.VIOLATION_TOLERANCE`.

    A NaN value counts as a violation (and a NaN Σγ as negative): a constraint is satisfied
    only when it is known to be ≥ 0, so a diverged γ can never make a rate look better.
    """

    def violated(value: torch.Tensor, tolerance: float = VIOLATION_TOLERANCE) -> torch.Tensor:
        return ~(value >= -tolerance)  # NaN >= x is False

    def count(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return violated(a).sum() + violated(b).sum()

    return {
        "learned": count(c_i - gamma_i, c_j - gamma_j),
        "even_split": count(c_i, c_j),
        "worst_case": count(worst_i, worst_j),
        "sum_negative": violated(gamma_i + gamma_j, 0.0).sum(),
        "constraints": torch.tensor(2 * c_i.shape[0], device=c_i.device),
    }
