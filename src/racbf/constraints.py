"""CBF conditions on agent i's input: centralized (eq. 4), worst case (eq. 6), RA-CBF (eq. 8).

Every constraint is affine in u_i: ``L_{g_i}h · u_i + offset ≥ 0``; the ``*_offset`` functions give
the constant part so a QP filter can use them directly. α(h) = α·h throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from racbf.arrays import is_tensor

if TYPE_CHECKING:  # imported where a tensor is made: the filter runs without torch
    import torch

    from racbf.barrier import BarrierTerms


@dataclass(frozen=True)
class InputBounds:
    """Box 𝒰 of inputs (a in m/s², ω in rad/s); the authors' bounds by default."""

    accel: tuple[float, float] = (-9.0, 9.0)
    yaw_rate: tuple[float, float] = (-math.pi / 4, math.pi / 4)

    def lower(self, like: torch.Tensor) -> torch.Tensor:
        """``[2]`` lower corner with ``like``'s dtype and device."""
        import torch

        return torch.tensor((self.accel[0], self.yaw_rate[0]), dtype=like.dtype, device=like.device)

    def upper(self, like: torch.Tensor) -> torch.Tensor:
        """``[2]`` upper corner with ``like``'s dtype and device."""
        import torch

        return torch.tensor((self.accel[1], self.yaw_rate[1]), dtype=like.dtype, device=like.device)


def _input_term(lg_h: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    return (lg_h * u).sum(-1)


#: a constraint value counts as violated below −this (m/s, units of ḣ). The fitted inputs of a
#: stopped agent are zero to about 1e-10, so where a bounded γ sits at its bound (agent k's
#: constraint is then L_{g_k}h·u_k alone) the sign of that round-off would otherwise decide;
#: the float32 samples of training and the held-out figures round it away in any case.
VIOLATION_TOLERANCE = 1e-9


def even_share(terms: BarrierTerms, alpha: float = 0.5) -> torch.Tensor:
    """½(α h + L_f h): each agent's even share of the pair's CBF budget (eq. 8, N = 2). ``[...]``."""
    return 0.5 * (alpha * terms.h + terms.lf_h)


def bounded_gamma(gamma: Any, share: Any) -> Any:
    """γ_k clipped to [−|s|, |s|], s = ½(α h + L_f h) (:func:`even_share`) of the same pair.

    With |γ_k| ≤ |s| agent k's part of the budget, s − γ_k, lies between 0 and 2s: no agent
    is asked for more than the whole budget, nor given more than all of it. A pair of two
    stopped agents (L_f h = 0, s = ½ α h, a few hundredths) then gets a share of that small
    budget, not an absolute γ learned on moving pairs. The clip is odd and monotone, so
    γ_i + γ_j ≥ 0 stays ≥ 0 (γ_i ≥ −γ_j gives clip(γ_i) ≥ −clip(γ_j)) and Theorem 1 holds.
    Torch tensors or numpy arrays (broadcast), computed by their own library.
    """
    limit = abs(share)
    if is_tensor(gamma) or is_tensor(limit):
        import torch

        return torch.minimum(torch.maximum(torch.as_tensor(gamma), -limit), limit)
    return np.minimum(np.maximum(gamma, -limit), limit)


def ra_cbf_offset(
    terms: BarrierTerms, gamma_i: torch.Tensor | float, alpha: float = 0.5
) -> torch.Tensor:
    """½(α h + L_f h) − γ_i: the part of eq. 8 (N = 2) that does not depend on u_i. ``[...]``."""
    return 0.5 * (alpha * terms.h + terms.lf_h) - gamma_i


def ra_cbf_constraint(
    terms: BarrierTerms, u_i: torch.Tensor, gamma_i: torch.Tensor | float, alpha: float = 0.5
) -> torch.Tensor:
    """RA-CBF constraint of eq. 8 for a pair (N = 2, the paper's Remark 1).

    c_i − γ_i = L_{g_i}h·u_i + ½(α h + L_f h) − γ_i; ≥ 0 means satisfied. γ_i = 0 is the even
    split. ``terms`` fields ``[...]``, ``u_i [..., 2]``, ``gamma_i [...]`` -> ``[...]``.
    """
    return _input_term(terms.lg_i_h, u_i) + ra_cbf_offset(terms, gamma_i, alpha)


def worst_case_offset(
    terms: BarrierTerms, alpha: float = 0.5, other_bounds: InputBounds = InputBounds()
) -> torch.Tensor:
    """α h + L_f h + min_{u_j ∈ 𝒰_j} L_{g_j}h·u_j (the u_i-free part of eq. 6). ``[...]``.

    The minimum of a linear function over a box is taken coordinate-wise at a corner.
    """
    import torch

    lo, hi = other_bounds.lower(terms.h), other_bounds.upper(terms.h)
    adversary = torch.minimum(terms.lg_j_h * lo, terms.lg_j_h * hi).sum(-1)
    return alpha * terms.h + terms.lf_h + adversary


def worst_case_constraint(
    terms: BarrierTerms,
    u_i: torch.Tensor,
    alpha: float = 0.5,
    other_bounds: InputBounds = InputBounds(),
) -> torch.Tensor:
    """Worst-case decentralized CBF condition (eq. 6) for agent i of a pair. ``[...]``."""
    return _input_term(terms.lg_i_h, u_i) + worst_case_offset(terms, alpha, other_bounds)


def centralized_constraint(
    terms: BarrierTerms, u_i: torch.Tensor, u_j: torch.Tensor, alpha: float = 0.5
) -> torch.Tensor:
    """Centralized CBF condition (eq. 4) for a pair: L_f h + L_g h u + α h. ``[...]``."""
    return (
        _input_term(terms.lg_i_h, u_i)
        + _input_term(terms.lg_j_h, u_j)
        + alpha * terms.h
        + terms.lf_h
    )


def ra_cbf_constraint_n(
    lg_i_h: torch.Tensor,
    u_i: torch.Tensor,
    h: torch.Tensor,
    lf_h: torch.Tensor,
    gamma_i: torch.Tensor | float,
    num_agents: int,
    alpha: float = 0.5,
) -> torch.Tensor:
    """General N-agent RA-CBF constraint (eq. 8): L_{g_i}h·u_i + (α h + L_f h)/N − γ(i, x).

    For a barrier h of all N agents' states; ``lg_i_h [..., m_i]``, ``u_i [..., m_i]``,
    ``h, lf_h, gamma_i [...]``. Summing it over i with Σγ ≥ 0 gives eq. 4 (Theorem 2).
    """
    if num_agents < 1:
        raise ValueError(f"num_agents must be >= 1, got {num_agents}")
    return _input_term(lg_i_h, u_i) + (alpha * h + lf_h) / num_agents - gamma_i
