"""The RA-CBF safety filter (paper eq. 9 with Q_i = ‖u_i − u_des‖², Sec. V-C).

Each controlled agent i keeps the input closest to its desired one that meets one constraint per
neighbour j, all affine in u_i (pairwise barrier, N = 2):

    learned:     L_{g_i}h·u_i + ½(α h + L_f h) − γ_i ≥ 0        (eq. 8, γ from a model)
    even_split:  the same with γ_i = 0
    worst_case:  L_{g_i}h·u_i + α h + L_f h + min_{u_j ∈ 𝒰_j} L_{g_j}h·u_j ≥ 0   (eq. 6)
    none:        no constraint; u = u_des clipped to 𝒰

with slack so the QP is always feasible (:mod:`racbf.control.qp`). Everything is batched over
B agents × N neighbours padded with a mask; the ego alone is B = 1.

h is not differentiable in θ_i where two box faces are parallel (relative heading θ_j − θ_i a
multiple of π/2, e.g. car following): there h = min(h₊, h₋) of two smooth branches (turning either
way brings one corner closer, a concave kink) and the gradient the barrier returns belongs to one
side only. A filter trusting it steers across the kink every step (ω chatters ±ω_max) while h
falls. The nonsmooth-CBF condition (Glotfelter, Cortés & Egerstedt 2017: for h = min of smooth
branches the condition must hold for the gradient of every active branch) is imposed for every
branch *reachable within one control step*: when the nearest kink heading θ_k is within
``kink_margin`` of θ_i (take ≥ ω_max·dt, the headings reachable in one step), each neighbour gets
two more rows, built from the one-sided gradients ∇h₊, ∇h₋ just either side of θ_k, with L_f h =
∇h·f at the current state and h the smaller of h(x) and the branch extrapolated to θ_i (so a
row never assumes more room than h has). Away from kinks nothing changes.

``heading_margin`` > 0 is a cruder alternative kept for comparison: each neighbour's constraint is
also imposed at θ_i ± margin (h, L_f h and the gradient all at the shifted heading).

The cost (eq. 9's Q_i) is either the paper's ``"input"`` norm ‖u − u_des‖²_W or, by default in
the closed-loop evaluation, ``"acceleration"``: the squared deviation of the car's acceleration
vector in its own frame, longitudinal a and lateral v·ω (both m/s², so no weight is needed to make
the units agree),

    Q = (a − a_des)² + w_lat · (max(|v|, v_floor) · (ω − ω_des))²,

with ``lateral_weight`` w_lat (1 = both directions of acceleration cost alike) and
``speed_floor`` v_floor > 0 so a car at rest still pays for yaw-rate changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch

from racbf.barrier import BarrierConfig, BarrierTerms, barrier_terms
from racbf.config import validate_finite
from racbf.constraints import InputBounds, ra_cbf_offset, worst_case_offset
from racbf.control.qp import DEFAULT_SLACK_PENALTY, SOLVERS, solve_filter_qp
from racbf.control.road import RoadConfig, RoadRows
from racbf.dynamics import drift

MODES = ("none", "worst_case", "even_split", "learned")
COSTS = ("input", "acceleration")
# the one-sided gradients are taken this far (rad) either side of a kink heading
_ONE_SIDED = 1e-6


@dataclass(frozen=True)
class FilterConfig:
    """Safety-filter settings (paper defaults: α = 0.5, the authors' input box).

    Attributes:
        mode: one of :data:`MODES`.
        alpha: α of the linear class-K function α(h) = α h.
        bounds: 𝒰_i, the box of the filtered agent's inputs.
        other_bounds: 𝒰_j assumed for the neighbour by ``worst_case`` (eq. 6).
        slack_penalty: ρ of the ℓ1 slack penalty (see :mod:`racbf.control.qp`).
        barrier: parameters of h.
        solver: ``"fast"`` (exact, batched), ``"clarabel"`` or ``"osqp"``.
        cost: ``"input"`` (‖u − u_des‖²_W with ``input_weights``, the paper's for W = I) or
            ``"acceleration"`` (longitudinal vs lateral acceleration, module docstring).
        input_weights: (w_a, w_ω) of the ``"input"`` cost ((1, 1) = the paper's).
        lateral_weight: w_lat of the ``"acceleration"`` cost (1 = isotropic in m/s²).
        speed_floor: v_floor of the ``"acceleration"`` cost, m/s.
        kink_margin: rad; rows of both one-sided gradients wherever a kink of h in θ_i is this
            close (module docstring); the default is ω_max·dt at the evaluation's 10 Hz
            (π/4 · 0.1 s), also safe for faster loops. Negative = off (the paper's single row).
        heading_margin: rad; > 0 adds the rows at θ_i ± margin (module docstring).
        road: the road-boundary rows (:mod:`racbf.control.road`), built by the caller that has
            the map (:class:`racbf.agents.filtered.FilteredEgo`) and passed as ``road``.
    """

    mode: str = "even_split"
    alpha: float = 0.5
    bounds: InputBounds = field(default_factory=InputBounds)
    other_bounds: InputBounds = field(default_factory=InputBounds)
    slack_penalty: float = DEFAULT_SLACK_PENALTY
    barrier: BarrierConfig = field(default_factory=BarrierConfig)
    solver: str = "fast"
    cost: str = "input"
    input_weights: tuple[float, float] = (1.0, 1.0)
    lateral_weight: float = 1.0
    speed_floor: float = 1.0
    kink_margin: float = math.pi / 4 * 0.1
    heading_margin: float = 0.0
    road: RoadConfig = field(default_factory=RoadConfig)

    def __post_init__(self) -> None:
        validate_finite(self)
        if self.mode not in MODES:
            raise ValueError(f"unknown filter mode {self.mode!r}; choose one of {MODES}")
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}; choose one of {SOLVERS}")
        if not self.alpha > 0 or not self.slack_penalty > 0:
            raise ValueError("alpha and slack_penalty must be > 0")
        if not self.heading_margin >= 0 or min(self.input_weights) <= 0:
            raise ValueError("heading_margin must be >= 0 and input_weights > 0")
        if self.cost not in COSTS:
            raise ValueError(f"unknown cost {self.cost!r}; choose one of {COSTS}")
        if not (self.lateral_weight > 0 and self.speed_floor > 0):
            raise ValueError("lateral_weight and speed_floor must be > 0")

    def weights(self, states: torch.Tensor) -> tuple[float, float] | np.ndarray:
        """Diagonal W of the QP cost for ``states [B, 4]``: a pair, or ``[B, 2]`` per agent."""
        if self.cost == "input":
            return self.input_weights
        speed = np.maximum(np.abs(states[:, 2].detach().cpu().double().numpy()), self.speed_floor)
        return np.stack((np.ones_like(speed), self.lateral_weight * speed**2), -1)


class ConstraintRows(NamedTuple):
    """Agent i's constraints ``lg · u_i + offset ≥ 0``, one per neighbour.

    Attributes:
        lg: ``[B, N, 2]`` L_{g_i}h.   offset: ``[B, N]`` the u_i-free part for the mode.
        terms: :class:`BarrierTerms` with fields ``[B, N, ...]`` seen from agent i.
    Masked rows hold zeros in every field.
    """

    lg: torch.Tensor
    offset: torch.Tensor
    terms: BarrierTerms


def constraint_rows(
    states: torch.Tensor,
    extents: torch.Tensor,
    nbr_states: torch.Tensor,
    nbr_extents: torch.Tensor,
    mask: torch.Tensor,
    config: FilterConfig,
    gamma: torch.Tensor | None = None,
) -> ConstraintRows:
    """Barrier terms and constraint rows of the mode for B agents against N neighbours each.

    Args:
        states: ``[B, 4]``; extents: ``[B, 2]``; nbr_states: ``[B, N, 4]``; nbr_extents:
            ``[B, N, 2]``; mask: ``[B, N]`` bool (False = padding; its values are never read).
        config: the mode (``none`` gets the even-split rows, for diagnostics), α, bounds.
        gamma: ``[B, N]`` γ_i for mode ``learned`` (required there, refused elsewhere).
    Returns:
        :class:`ConstraintRows`.
    """
    _check_shapes(states, extents, nbr_states, nbr_extents, mask)
    if (gamma is None) == (config.mode == "learned"):
        raise ValueError("gamma [B, N] is required for mode 'learned' and only there")
    terms = _masked_terms(states, extents, nbr_states, nbr_extents, mask, config.barrier)
    return _rows_of(terms, mask, config, gamma)


def _rows_of(
    terms: BarrierTerms, mask: torch.Tensor, config: FilterConfig, gamma: torch.Tensor | None
) -> ConstraintRows:
    """The mode's rows from barrier terms ``[B, N]`` (masked rows zeroed)."""
    if config.mode == "worst_case":
        offset = worst_case_offset(terms, config.alpha, config.other_bounds)
    else:
        share = torch.zeros_like(terms.h) if gamma is None else gamma.to(terms.h)
        if tuple(share.shape) != tuple(mask.shape):
            raise ValueError(f"gamma must be [B, N] = {tuple(mask.shape)}")
        offset = ra_cbf_offset(terms, torch.where(mask, share, 0.0), config.alpha)
    return ConstraintRows(lg=terms.lg_i_h, offset=torch.where(mask, offset, 0.0), terms=terms)


def kink_rows(
    states: torch.Tensor,
    extents: torch.Tensor,
    nbr_states: torch.Tensor,
    nbr_extents: torch.Tensor,
    mask: torch.Tensor,
    config: FilterConfig,
    gamma: torch.Tensor | None = None,
    terms: BarrierTerms | None = None,
) -> tuple[list[ConstraintRows], torch.Tensor]:
    """Rows of both one-sided branches of h at the nearest kink in θ_i (module docstring).

    Args: as :func:`constraint_rows`; ``terms`` the barrier terms at the actual states (computed
        when None).
    Returns:
        (rows₊, rows₋) as :class:`ConstraintRows` ``[B, N]``, and ``near [B, N]`` bool: the
        pairs whose kink lies within ``kink_margin`` (the other pairs' extra rows are unused).
    """
    if terms is None:
        terms = _masked_terms(states, extents, nbr_states, nbr_extents, mask, config.barrier)
    quarter = 0.5 * math.pi
    psi = nbr_states[..., 3] - states[:, None, 3]  # [B, N]
    delta = psi - torch.round(psi / quarter) * quarter  # θ_k − θ_i, in [−π/4, π/4]
    near = mask & (delta.abs() <= config.kink_margin)
    pairs = near.nonzero(as_tuple=True)
    rows = []
    for side in (1.0, -1.0):
        shifted = states[pairs[0]].clone()
        shifted[:, 3] = shifted[:, 3] + delta[pairs] + side * _ONE_SIDED
        branch = barrier_terms(
            shifted, nbr_states[pairs], extents[pairs[0]], nbr_extents[pairs], config.barrier
        )
        # the branch extrapolated back to θ_i (first order), never above h(x) itself
        h_back = branch.h - branch.grad_i[:, 3] * (delta[pairs] + side * _ONE_SIDED)
        h = torch.minimum(terms.h[pairs], h_back)
        lf = (branch.grad_i * drift(states[pairs[0]])).sum(-1) + (
            branch.grad_j * drift(nbr_states[pairs])
        ).sum(-1)
        flat = BarrierTerms(h, branch.grad_i, branch.grad_j, lf, branch.lg_i_h, branch.lg_j_h)
        full = BarrierTerms(
            *(
                _scatter(value, near)
                for value in (flat.h, flat.grad_i, flat.grad_j, flat.lf_h, flat.lg_i_h, flat.lg_j_h)
            )
        )
        rows.append(_rows_of(full, near, config, gamma))
    return rows, near


def _masked_terms(
    states: torch.Tensor,
    extents: torch.Tensor,
    nbr_states: torch.Tensor,
    nbr_extents: torch.Tensor,
    mask: torch.Tensor,
    config: BarrierConfig,
) -> BarrierTerms:
    """Barrier terms ``[B, N]`` of the used pairs only; zeros where the mask is False."""
    if bool(mask.all()):  # no padding: broadcast, nothing to gather or scatter
        return barrier_terms(
            states.unsqueeze(1), nbr_states, extents.unsqueeze(1), nbr_extents, config
        )
    b_idx, n_idx = mask.nonzero(as_tuple=True)
    flat = barrier_terms(
        states[b_idx], nbr_states[b_idx, n_idx], extents[b_idx], nbr_extents[b_idx, n_idx], config
    )
    return BarrierTerms(
        *(
            _scatter(value, mask)
            for value in (flat.h, flat.grad_i, flat.grad_j, flat.lf_h, flat.lg_i_h, flat.lg_j_h)
        )
    )


def _scatter(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Place per-pair values ``[P, ...]`` at the True entries of ``mask [B, N]``; zeros elsewhere."""
    out = values.new_zeros(*mask.shape, *values.shape[1:])
    out[mask] = values
    return out


def _check_shapes(
    states: torch.Tensor,
    extents: torch.Tensor,
    nbr_states: torch.Tensor,
    nbr_extents: torch.Tensor,
    mask: torch.Tensor,
) -> None:
    batch, num = tuple(mask.shape) if mask.ndim == 2 else (-1, -1)
    expected = {
        "states": (states, (batch, 4)),
        "extents": (extents, (batch, 2)),
        "nbr_states": (nbr_states, (batch, num, 4)),
        "nbr_extents": (nbr_extents, (batch, num, 2)),
    }
    if mask.ndim != 2 or mask.dtype != torch.bool:
        raise ValueError(f"mask must be a bool [B, N] tensor, got {tuple(mask.shape)}")
    for name, (tensor, shape) in expected.items():
        if tuple(tensor.shape) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {tuple(tensor.shape)}")


@dataclass(frozen=True)
class FilterResult:
    """Output of :class:`SafetyFilter` for B agents and N neighbour slots.

    Attributes:
        u: ``[B, 2]`` filtered inputs.
        slack: ``[B, N]`` constraint violation at u (0 where masked or satisfied).
        intervention: ``[B]`` ‖u − u_des‖.
        constraint: ``[B, N]`` lg·u + offset at u (+inf where masked, so ``.min(-1)`` is the
            tightest constraint); for mode ``none`` the even-split values.
        converged: ``[B]`` bool solver status.
        rows: the :class:`ConstraintRows` used.
        road_slack: ``[B]`` total violation of the road-boundary rows at u (0 without them).
    """

    u: torch.Tensor
    slack: torch.Tensor
    intervention: torch.Tensor
    constraint: torch.Tensor
    converged: torch.Tensor
    rows: ConstraintRows
    road_slack: torch.Tensor | None = None


class SafetyFilter:
    """``SafetyFilter(config)(states, extents, nbr_states, nbr_extents, mask, u_des, gamma)``."""

    def __init__(self, config: FilterConfig = FilterConfig()) -> None:
        self.config = config

    def __call__(
        self,
        states: torch.Tensor,
        extents: torch.Tensor,
        nbr_states: torch.Tensor,
        nbr_extents: torch.Tensor,
        mask: torch.Tensor,
        u_des: torch.Tensor,
        gamma: torch.Tensor | None = None,
        road: RoadRows | None = None,
    ) -> FilterResult:
        """Filter ``u_des [B, 2]``; shapes as in :func:`constraint_rows`; ``road`` adds the
        road-boundary rows (``[B, M]``, :func:`racbf.control.road.road_rows`) to the same QP.

        With kink rows or ``heading_margin`` > 0, ``slack`` and ``constraint`` are the worst over
        each neighbour's rows; ``rows`` are those at the actual heading.
        """
        cfg = self.config
        rows = constraint_rows(states, extents, nbr_states, nbr_extents, mask, cfg, gamma)
        lgs, offsets, masks = [rows.lg], [rows.offset], [mask]
        if cfg.kink_margin >= 0 and cfg.mode != "none":
            branches, near = kink_rows(
                states, extents, nbr_states, nbr_extents, mask, cfg, gamma, rows.terms
            )
            lgs += [r.lg for r in branches]
            offsets += [r.offset for r in branches]
            masks += [near, near]
        if cfg.heading_margin > 0:
            turn = torch.zeros_like(states)
            turn[:, 3] = cfg.heading_margin
            for sign in (1.0, -1.0):
                extra = constraint_rows(
                    states + sign * turn, extents, nbr_states, nbr_extents, mask, cfg, gamma
                )
                lgs.append(extra.lg)
                offsets.append(extra.offset)
                masks.append(mask)
        lg = torch.stack(lgs, 2)  # [B, N, R, 2]: R rows per neighbour
        offset = torch.stack(offsets, 2)
        used = torch.stack(masks, 2)
        if cfg.mode == "none":
            lower, upper = cfg.bounds.lower(u_des), cfg.bounds.upper(u_des)
            u = torch.minimum(torch.maximum(u_des, lower), upper)
            converged = torch.ones(u.shape[0], dtype=torch.bool, device=u.device)
        else:
            all_lg = lg.reshape(lg.shape[0], -1, 2)
            all_offset = offset.reshape(offset.shape[0], -1)
            all_used = used.reshape(used.shape[0], -1)
            if road is not None:  # scaled rows: the same set, a smaller slack penalty
                weight = cfg.road.priority
                all_lg = torch.cat((all_lg, weight * road.lg.to(all_lg)), 1)
                all_offset = torch.cat((all_offset, weight * road.offset.to(all_offset)), 1)
                all_used = torch.cat((all_used, road.mask), 1)
            sol = solve_filter_qp(
                u_des,
                all_lg,
                all_offset,
                all_used,
                bounds=cfg.bounds,
                slack_penalty=cfg.slack_penalty,
                solver=cfg.solver,
                input_weights=cfg.weights(states),
            )
            u, converged = sol.u, sol.converged
        value = (lg * u.to(lg)[:, None, None, :]).sum(-1) + offset
        value = torch.where(used, value, torch.inf).min(-1).values
        constraint = torch.where(mask, value, torch.inf)
        slack = torch.where(mask, torch.clamp(-value, min=0.0), 0.0)
        road_slack = None
        if road is not None:
            road_value = (road.lg.to(u) * u[:, None, :]).sum(-1) + road.offset.to(u)
            road_slack = torch.where(road.mask, torch.clamp(-road_value, min=0.0), 0.0).sum(-1)
        return FilterResult(
            u=u,
            slack=slack.to(u),
            intervention=torch.linalg.vector_norm(u - u_des, dim=-1),
            constraint=constraint,
            converged=converged,
            rows=rows,
            road_slack=road_slack,
        )


class Neighbours(NamedTuple):
    """Every agent's neighbours in a scene of A agents (slot order = other agents' order).

    Attributes: states ``[A, A−1, 4]``, extents ``[A, A−1, 2]``, mask ``[A, A−1]``, index
    ``[A, A−1]`` (the neighbour's row in the scene).
    """

    states: torch.Tensor
    extents: torch.Tensor
    mask: torch.Tensor
    # a field named like tuple.index, which it shadows by design (attribute access gives it)
    index: torch.Tensor  # type: ignore[assignment]


def scene_neighbours(
    states: torch.Tensor,
    extents: torch.Tensor,
    present: torch.Tensor | None = None,
    max_distance: float | None = None,
) -> Neighbours:
    """All other agents as neighbours of each agent, for filtering a whole scene in one call.

    Args:
        states: ``[A, 4]``; extents: ``[A, 2]``; present: ``[A]`` bool (absent agents are masked
            as neighbours); max_distance: also mask neighbours whose centres are farther, m.
    """
    num = states.shape[0]
    others = torch.arange(num, device=states.device).expand(num, num)
    keep = ~torch.eye(num, dtype=torch.bool, device=states.device)
    index = others[keep].reshape(num, num - 1)
    mask = torch.ones_like(index, dtype=torch.bool)
    if present is not None:
        mask = mask & present[index] & present.unsqueeze(-1)
    if max_distance is not None:
        gap = torch.linalg.vector_norm(states[index, :2] - states[:, None, :2], dim=-1)
        mask = mask & (gap <= max_distance)
    return Neighbours(states=states[index], extents=extents[index], mask=mask, index=index)
