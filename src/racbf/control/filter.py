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

Where no input meets every row (the slack QP leaves some pair or road row violated), no input
keeps the certificate, and the ℓ1 solution trades the rows against each other. A row of a car
approaching from behind or beside, whose h grows with the ego's speed (L_{g_i}h has a positive
acceleration part), then pulls the acceleration up past the driver's braking: on a simulated
highway scene the ego, closing at 8 m/s on a car that brakes in front, braked at −2 m/s² on
average while u_des braked at −8.4 m/s², because of the even-split row of a car overtaking in
the next lane (the road edge kept it from swerving), and ran into the car in front.
``keep_braking`` (default) makes the filter brake at least as hard as u_des there:
a = max(min(a_QP, a_des), a_min), and ω is the same QP's solution on that line (its box with a
fixed). Where every row can be met, nothing changes.

The ℓ1 solution of an infeasible QP is not the least-violating input. With ρ ≫ ‖u − u_des‖², a
row no input meets adds the constant pull (ρ/2) a_k to the QP's target
(:mod:`racbf.control.fast_qp`), so u goes to the box corner that maximises Σ_k a_k·u over the
violated rows: their gradients are summed whatever each row's violation, a neighbour with kink
and chord rows counts three or four times, and a road row counts no more than a pair row. The
worst case (eq. 6), whose rows assume every neighbour drives at it with the whole of 𝒰_j, is
infeasible most of the time in dense traffic, and its slack QP swung the wheel to ±ω_max, over
a road edge where the pair rows' gradients pointed there.

Two remedies are implemented as options, both off by default because on the 87 shared NGSIM
Peachtree / US-101 and Waymo windows (``racbf evaluate --methods worst_case``, no model) each
made the worst case worse than the slack QP, whose own figures there are 1 collision in the 86
windows that do not start in collision (other at fault), none at fault by RA-CBF, 0.47 % of
the time off road (mean per window).

``road_first``: for an agent whose rows cannot all be met and whose
slack-QP input violates a road row by more than r* + ``violation_tolerance`` (r*: the least
worst road-row violation over the box), the QP is solved again with the road rows held to
that bound (relaxed by it, weighted so their ℓ1 penalty is exact): road room is never traded
for a pair row; the pair rows keep the slack QP's ℓ1 trade-off among themselves. On the shared
windows it changed no collision and took two windows' time off road from 6.9 to 0 % and 17.8
to 13.9 %, but a Waymo window (``b36a6d0bc9e525bc@0``, braking into a left curve) from 0 to
58 %: the least worst road row is not the least off road, so off road rose to 0.97 %.

``least_violation`` goes further and replaces the slack QP's input of an infeasible agent by
the least-violating one, group by group: the road rows held to r* + tolerance, then the pair
rows braking does not lower (L_{g_i}h's acceleration part ≤ 0: cars ahead and beside) to
their least worst violation, then the others (cars behind); then the input closest to u_des
with every row relaxed by its group's bound, or full braking with the driver's steering
(a_min, ω_des), or the slack QP's own input, where either is as good. The bounds are found by
bisection on the shift of the rows, each step one feasibility check by the same exact QP
solver. On the shared windows it made the worst case worse: collisions 1.16 → 4.65 % of the
86 windows, RA-CBF ego at fault 0 → 3.49 % (three new collisions in windows the unfiltered
nominal drove clean, two of them ego at fault), off road 0.47 → 1.10 %. Braking at −9 m/s²
with a car close behind, whose row is put last, is what the judge then blames on the ego.

``neighbour_slack`` changes the slack QP itself (:func:`racbf.control.qp.neighbour_rows`):
every row divided by its gradient's norm in the cost's metric (its value a distance in input
space, m/s² for the acceleration cost) and by its neighbour's number of rows, so each neighbour's
violation distance counts once. It too is off: on the same windows (the slack QP there, at this
version: 1 collision in 86, other at fault; off road 0.68 %) it collided in 6 (5 ego at fault),
off road 1.48 %; one slack per neighbour (the max over its rows, solved by Clarabel) in 7 (all
ego at fault), off road 2.03 %; the normalisation alone in 6 (5 ego at fault), off road
6.70 %; the row count's de-duplication alone in 2 (1 ego at fault), off road 0.42 %.
Normalised, a flat row (one the ego's input barely moves) pulls the ℓ1 input as hard as a
steep one; in the highway scene of
tests/control/test_neighbour_slack.py it stays on the road but accelerates at +8.6 m/s² for
the car overtaking behind, into the car ahead (keep_braking caps it at a_des).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from racbf.arrays import like, numpy64, numpy_bool
from racbf.barrier import BarrierConfig
from racbf.barrier_kernel import kernel_array
from racbf.config import validate_finite
from racbf.constraints import InputBounds
from racbf.control.filter_kernel import masked, total_violation
from racbf.control.qp import DEFAULT_SLACK_PENALTY, SOLVERS, neighbour_rows, solve_arrays
from racbf.control.road import RoadConfig, RoadRows
from racbf.control.rows import (
    AffineRows,
    ConstraintRows,
    RowTable,
    as_rows,
    check_inputs,
    constraint_rows,
    kink_rows,
    row_table,
    slot_values,
    stacked_rows,
)
from racbf.finite import all_finite
from racbf.gamma import GAMMA_BOUNDS

if TYPE_CHECKING:  # tensors are taken and given back, torch itself is not needed
    import torch

MODES = ("none", "worst_case", "even_split", "learned")
# a row "needs slack" above this violation (its units: those of ḣ); far above the rounding of
# rows met with equality, far below any violation that matters
INFEASIBLE = 1e-6
COSTS = ("input", "acceleration")
__all__ = [  # the row functions live in racbf.control.rows; importable from here as before
    "COSTS",
    "MODES",
    "AffineRows",
    "ConstraintRows",
    "FilterConfig",
    "FilterResult",
    "Neighbours",
    "SafetyFilter",
    "constraint_rows",
    "kink_rows",
    "scene_neighbours",
]


@dataclass(frozen=True)
class FilterConfig:
    """Safety-filter settings (paper defaults: α = 0.5, the authors' input box).

    Attributes:
        mode: one of :data:`MODES`.
        alpha: α of the linear class-K function α(h) = α h.
        gamma_bound: how mode ``learned`` bounds γ in each row (:data:`racbf.gamma.GAMMA_BOUNDS`):
            ``"none"`` (the paper), ``"even_share"`` γ clipped to ±|½(α h + L_f h)| of the row
            (:func:`racbf.constraints.bounded_gamma`). The γ model's own
            (:attr:`racbf.gamma.FeatureSpec.gamma_bound`): the filters that load a model set it.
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
        keep_braking: where no input meets every row, brake at least as hard as u_des
            (module docstring); False = the slack QP's input as it is.
        chord_neighbours: every neighbour turning faster than ``chord_min_rate`` (rad/s) also
            gets the row of its chord flow (:mod:`racbf.agents.prediction`; the yaw rate read
            from its headings, clipped to ``other_bounds``), added by the caller that has the
            neighbours' history (:class:`racbf.agents.filtered.FilteredEgo`).
        least_violation: the modes whose infeasible agents get the least-violating input
            instead of the slack QP's (module docstring); none by default.
        road_first: the modes whose infeasible agents keep the road rows at their least worst
            violation (module docstring); none by default.
        violation_tolerance: how much worse (in units of ḣ, m/s) than the least worst
            violation an input may be and still count as least-violating.
        neighbour_slack: the modes whose slack QP penalises each neighbour's violation
            distance in the cost's metric once (:func:`racbf.control.qp.neighbour_rows`: every
            row divided by its gradient's norm and by its neighbour's number of rows; each road
            row its own group) instead of the rows' raw violations; none by default.
    """

    mode: str = "even_split"
    alpha: float = 0.5
    gamma_bound: str = "none"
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
    keep_braking: bool = True
    chord_neighbours: bool = True
    chord_min_rate: float = 0.05
    least_violation: tuple[str, ...] = ()
    road_first: tuple[str, ...] = ()
    violation_tolerance: float = 0.05
    neighbour_slack: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        validate_finite(self)
        if self.mode not in MODES:
            raise ValueError(f"unknown filter mode {self.mode!r}; choose one of {MODES}")
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}; choose one of {SOLVERS}")
        if self.gamma_bound not in GAMMA_BOUNDS:
            raise ValueError(f"gamma_bound must be one of {GAMMA_BOUNDS}, got {self.gamma_bound!r}")
        if not self.alpha > 0 or not self.slack_penalty > 0:
            raise ValueError("alpha and slack_penalty must be > 0")
        if not self.heading_margin >= 0 or min(self.input_weights) <= 0:
            raise ValueError("heading_margin must be >= 0 and input_weights > 0")
        if self.cost not in COSTS:
            raise ValueError(f"unknown cost {self.cost!r}; choose one of {COSTS}")
        if not (self.lateral_weight > 0 and self.speed_floor > 0):
            raise ValueError("lateral_weight and speed_floor must be > 0")
        if not self.chord_min_rate >= 0:
            raise ValueError("chord_min_rate must be >= 0")
        options = set(self.least_violation) | set(self.road_first) | set(self.neighbour_slack)
        unknown = sorted(options - set(MODES))
        if unknown or not self.violation_tolerance > 0:
            raise ValueError(
                f"least_violation, road_first, neighbour_slack: unknown modes {unknown}; "
                "violation_tolerance must be > 0"
            )

    def weights(self, states: np.ndarray | torch.Tensor) -> tuple[float, float] | np.ndarray:
        """Diagonal W of the QP cost for ``states [B, 4]``: a pair, or ``[B, 2]`` per agent."""
        return _weights(self, numpy64(states[:, 2]))

    def with_bounds(self, bounds: InputBounds) -> FilterConfig:
        """``replace(self, bounds=bounds)`` without validating every field again, for a box
        ``bounds`` inside this config's own (the brake floor of a step raising its acceleration
        bound): a copy, this config untouched."""
        out = copy.copy(self)
        object.__setattr__(out, "bounds", bounds)
        return out


@dataclass(frozen=True)
class FilterResult:
    """Output of :class:`SafetyFilter` for B agents and N neighbour slots.

    Every array field is a numpy array, or a tensor when the filter was given tensors.

    Attributes:
        u: ``[B, 2]`` filtered inputs.
        slack: ``[B, N]`` constraint violation at u (0 where masked or satisfied).
        intervention: ``[B]`` ‖u − u_des‖.
        constraint: ``[B, N]`` lg·u + offset at u (+inf where masked, so ``.min(-1)`` is the
            tightest constraint); for mode ``none`` the even-split values.
        converged: ``[B]`` bool solver status.
        rows: the :class:`ConstraintRows` at the actual heading (built when first read).
        road_slack: ``[B]`` total violation of the road-boundary rows at u (None without them).
        extra_slack: ``[B]`` total violation of the ``extra`` rows at u (None without them).
    """

    u: Any
    slack: Any
    intervention: Any
    constraint: Any
    converged: Any
    road_slack: Any = None
    extra_slack: Any = None
    #: (the step's row table, [B, N], reference array) of :attr:`rows` (its first group)
    actual: tuple[RowTable, tuple[int, ...], Any] | None = field(
        default=None, repr=False, compare=False
    )

    @cached_property
    def rows(self) -> ConstraintRows:
        if self.actual is None:
            raise ValueError("this FilterResult holds no rows")
        table, shape, reference = self.actual
        return as_rows(table.groups()[0], shape, reference)


class SafetyFilter:
    """``SafetyFilter(config)(states, extents, nbr_states, nbr_extents, mask, u_des, gamma)``."""

    def __init__(self, config: FilterConfig = FilterConfig()) -> None:
        self.config = config

    def __call__(
        self,
        states: np.ndarray | torch.Tensor,
        extents: np.ndarray | torch.Tensor,
        nbr_states: np.ndarray | torch.Tensor,
        nbr_extents: np.ndarray | torch.Tensor,
        mask: np.ndarray | torch.Tensor,
        u_des: np.ndarray | torch.Tensor,
        gamma: np.ndarray | torch.Tensor | None = None,
        road: RoadRows | None = None,
        extra: Sequence[AffineRows] = (),
    ) -> FilterResult:
        """Filter ``u_des [B, 2]``; shapes as in :func:`constraint_rows`, numpy arrays or torch
        tensors (the result comes in the inputs' kind: tensors of ``u_des``'s dtype and device
        for tensors).

        Besides the pair rows of the neighbours, the QP takes affine rows on u: ``road``, the
        road-boundary rows (``[B, M]``, :func:`racbf.control.road.road_rows`), enters as
        :class:`AffineRows` of weight ``config.road.priority``, followed by the ``extra`` rows
        (each :class:`AffineRows` at its own weight, e.g. a caller's own constraints); both are
        one mechanism, and ``road_first``, ``least_violation`` and ``neighbour_slack`` treat
        every such row as they treat road rows.

        With kink rows or ``heading_margin`` > 0, ``slack`` and ``constraint`` are the worst over
        each neighbour's rows; ``rows`` are those at the actual heading. Every row of the step
        comes from one barrier-kernel call and the QP gets numpy arrays
        (:mod:`racbf.control.rows`).
        """
        cfg = self.config
        arrays = check_inputs(states, extents, nbr_states, nbr_extents, mask, cfg, gamma)
        x, m = arrays[0], arrays[4]
        table = row_table(*arrays[:5], cfg, arrays[5])
        u_np = numpy64(u_des)
        batch = m.shape[0]
        affine = [] if road is None else [road_affine(road, cfg.road.priority)]
        affine += [checked_rows(rows, batch) for rows in extra]
        # the slot layout lg [B, N, R, 2], offset and used [B, N, R]; the QP's rows after it
        slot_rows, (all_lg, all_offset, all_used), row_weight, finite = stacked_rows(
            table, m.shape, affine
        )
        lg, offset, used = slot_rows
        if cfg.mode != "none" and not (finite and all_finite(kernel_array(u_np, np.float64))):
            raise ValueError("u_des, lg or offset contains NaN or inf in an unmasked row")
        pairs = m.shape[1] * lg.shape[2]  # rows [0, pairs) are pair rows, the rest affine rows

        def slot() -> np.ndarray:  # neighbour_slack's groups: a slot's rows, each affine row
            return np.concatenate(
                (
                    np.repeat(np.arange(m.shape[1]), lg.shape[2]),
                    m.shape[1] + np.arange(all_lg.shape[1] - pairs),
                )
            )

        rows = (all_lg, all_offset, all_used)
        u, converged = solve_rows(cfg, x[:, 2], u_np, rows, row_weight, pairs, slot)
        slack, constraint, intervention = slot_values(lg, offset, used, m, u, u_np)
        violation = [_total_violation(r, u) for r in affine]
        road_slack = None if road is None else violation[0]
        extra_slack = sum(violation[len(affine) - len(extra) :], np.zeros(batch))
        like_u = u_des
        return FilterResult(
            u=like(u, like_u),
            slack=like(slack, like_u),
            intervention=like(intervention, like_u),
            constraint=like(constraint, states),
            converged=like(np.asarray(converged), like_u),
            actual=(table, m.shape, states),
            road_slack=None if road_slack is None else like(road_slack, like_u),
            extra_slack=like(extra_slack, like_u) if extra else None,
        )


def solve_rows(
    config: FilterConfig,
    speed: np.ndarray,
    u_des: np.ndarray,
    rows: Rows,
    row_weight: np.ndarray,
    pairs: int,
    slot: Callable[[], np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """The filter's input over finite rows (:func:`racbf.control.rows.stacked_rows`): the slack QP, then
    ``road_first``, ``keep_braking`` and ``least_violation`` as the config asks (module
    docstring); u_des clipped to the box for mode ``none``.

    Args:
        speed: ``[B]`` the agents' speeds, m/s (the cost's weights).
        u_des: ``[B, 2]`` desired inputs (a m/s², ω rad/s).
        rows: lg ``[B, M, 2]``, offset, used ``[B, M]``, each row multiplied by its weight.
        row_weight: ``[M]`` those weights; the first ``pairs`` rows are pair rows (weight 1),
            the others affine rows (road rows, a caller's own).
        slot: gives ``[M]`` the group of each row (called for ``neighbour_slack`` only).
    Returns:
        u ``[B, 2]`` and the solver's converged flags ``[B]``.
    """
    cfg = config
    if cfg.mode == "none":
        return np.clip(u_des, *_box(cfg.bounds)), np.ones(u_des.shape[0], dtype=bool)
    all_lg, all_offset, all_used = rows
    hold = cfg.mode in cfg.road_first and cfg.mode not in cfg.least_violation
    if hold:  # the held rows are written into the QP's rows: the caller's stay as they are
        all_lg, all_offset = all_lg.copy(), all_offset.copy()
    weights = _weights(cfg, speed)
    qp_lg, qp_offset = all_lg, all_offset
    if cfg.mode in cfg.neighbour_slack:  # group = neighbour slot; each other row its own
        qp_lg, qp_offset = neighbour_rows(all_lg, all_offset, all_used, slot(), weights)
        qp_lg[:, pairs:] *= row_weight[pairs:, None]  # the normalisation undid it
        qp_offset[:, pairs:] *= row_weight[pairs:]
    u, slack, converged = solve_arrays(
        u_des,
        qp_lg,
        qp_offset,
        all_used,
        bounds=cfg.bounds,
        slack_penalty=cfg.slack_penalty,
        solver=cfg.solver,
        input_weights=weights,
    )
    if hold and pairs < all_lg.shape[1]:
        _hold_road(u, slack, u_des, (all_lg, all_offset, all_used), pairs, row_weight, weights, cfg)
    if cfg.keep_braking:
        _keep_braking(u, slack, u_des, qp_lg, qp_offset, all_used, weights, cfg)
    if cfg.mode in cfg.least_violation:
        _least_violating(
            u,
            slack,
            u_des,
            (all_lg / row_weight[:, None], all_offset / row_weight, all_used),
            pairs,
            weights,
            cfg,
        )
    return u, converged


def _total_violation(rows: AffineRows, u: np.ndarray) -> np.ndarray:
    """``[B]`` the summed violation max(0, −(lg·u + offset)) of the used rows at ``u [B, 2]``."""
    return total_violation(
        kernel_array(rows.lg, np.float64),
        kernel_array(rows.offset, np.float64),
        kernel_array(rows.mask, np.bool_),
        kernel_array(u, np.float64),
    )


def road_affine(road: RoadRows, priority: float) -> AffineRows:
    """The road-boundary rows as :class:`AffineRows` of weight ``priority`` (float64 numpy;
    the padding as it is: no consumer of AffineRows reads it)."""
    return AffineRows(numpy64(road.lg), numpy64(road.offset), numpy_bool(road.mask), None, priority)


def checked_rows(rows: AffineRows, batch: int) -> AffineRows:
    """``rows`` as float64 numpy with the padding zeroed, checked: lg ``[B, M, 2]``, offset
    and mask ``[B, M]`` bool, finite where used, weight > 0 (ValueError otherwise)."""
    mask = numpy_bool(rows.mask)
    lg, offset = numpy64(rows.lg), numpy64(rows.offset)
    width = mask.shape[1] if mask.ndim == 2 else -1
    if (
        mask.shape != (batch, width)
        or mask.dtype != np.bool_
        or lg.shape != (batch, width, 2)
        or offset.shape != (batch, width)
    ):
        raise ValueError(f"extra rows must be lg [B={batch}, M, 2], offset and bool mask [B, M]")
    if not (np.isfinite(rows.weight) and rows.weight > 0):
        raise ValueError(f"extra rows' weight must be > 0, got {rows.weight}")
    lg, offset = _masked(lg, mask), _masked(offset, mask)
    if not (np.isfinite(lg).all() and np.isfinite(offset).all()):
        raise ValueError("extra rows hold NaN or inf in a used row")
    return AffineRows(lg, offset, mask, rows.owner, float(rows.weight))


def _keep_braking(
    u: np.ndarray,
    slack: np.ndarray,
    u_des: np.ndarray,
    lg: np.ndarray,
    offset: np.ndarray,
    used: np.ndarray,
    weights: tuple[float, float] | np.ndarray,
    config: FilterConfig,
) -> None:
    """Where some row needs slack at ``u`` and ``u_des`` brakes harder, fix a to a_des and
    re-solve ω (in place; module docstring). Shapes: u, u_des ``[B, 2]``, slack, offset, used
    ``[B, M]``, lg ``[B, M, 2]``."""
    brakes = u_des[:, 0] < u[:, 0]
    if not brakes.any():
        return
    redo = np.flatnonzero((slack > INFEASIBLE).any(-1) & brakes)
    if redo.size == 0:
        return
    w = np.broadcast_to(np.asarray(weights, dtype=np.float64), u.shape)
    # each agent's own 1-D problem in ω (its box with a fixed), all in one batched solve
    accel = np.maximum(u_des[redo, 0], config.bounds.accel[0])
    yaw = config.bounds.yaw_rate
    lower = np.stack((accel, np.full(redo.size, yaw[0])), -1)
    upper = np.stack((accel, np.full(redo.size, yaw[1])), -1)
    u[redo] = solve_arrays(
        u_des[redo],
        lg[redo],
        offset[redo],
        used[redo],
        slack_penalty=config.slack_penalty,
        solver=config.solver,
        input_weights=w[redo],
        box=(lower, upper),
    )[0]


Rows = tuple[np.ndarray, np.ndarray, np.ndarray]
"""lg ``[B, M, 2]``, offset ``[B, M]``, used ``[B, M]`` of B agents' M rows."""
_BISECTIONS = 30  # halvings of the violation bracket: 1e-9 of it
# ρ of the least-violating input's QPs: each is feasible or decides feasibility, and ρ must
# exceed every multiplier for the ℓ1 penalty to be exact (ρ = 1e4 fell short by 1e-3 m/s on
# flat rows of tests/control/test_least_violation.py)
_EXACT_PENALTY = 1e8
_HOLD_WEIGHT = 1e4  # road rows held to their least worst violation weigh this much more


def _hold_road(
    u: np.ndarray,
    slack: np.ndarray,
    u_des: np.ndarray,
    rows: Rows,
    pairs: int,
    row_weight: np.ndarray,
    weights: tuple[float, float] | np.ndarray,
    config: FilterConfig,
) -> None:
    """Where some row needs slack and the slack QP's input violates a road row by more than
    the least worst road violation r* (+ ``violation_tolerance``), re-solve with the road rows
    held to that bound (module docstring; in place: u, slack and the road rows of those agents,
    which later steps then keep). Shapes as in :func:`_least_violating`; ``row_weight [M]``
    the weight each row entered the QP with (1 for the pair rows)."""
    lg, offset, used = rows
    redo = np.flatnonzero((slack > INFEASIBLE).any(-1) & used[:, pairs:].any(-1))
    if redo.size == 0:
        return
    road = np.zeros((redo.size, lg.shape[1]), dtype=bool)
    road[:, pairs:] = used[redo, pairs:]
    w = np.broadcast_to(np.asarray(weights, dtype=np.float64), u.shape)[redo]
    # the road rows' violations, unscaled
    road_lg, road_offset = lg[redo] / row_weight[:, None], offset[redo] / row_weight
    least = _least_worst(
        u_des[redo], (road_lg, road_offset, road), ~road, np.zeros(road.shape), w, config
    )
    cap = least + config.violation_tolerance
    worse = _violation(road_lg, road_offset, road, u[redo]).max(-1) > cap + INFEASIBLE
    if not worse.any():
        return
    b = redo[worse]
    held = road[worse]
    # the held rows: lg·u + offset + cap ≥ 0, weighted so their ℓ1 penalty is exact
    lg[b] = np.where(held[..., None], _HOLD_WEIGHT * road_lg[worse], lg[b])
    offset[b] = np.where(held, _HOLD_WEIGHT * (road_offset[worse] + cap[worse, None]), offset[b])
    u[b], slack[b], _ = solve_arrays(
        u_des[b],
        lg[b],
        offset[b],
        used[b],
        bounds=config.bounds,
        slack_penalty=config.slack_penalty,
        solver=config.solver,
        input_weights=np.broadcast_to(np.asarray(weights, dtype=np.float64), u.shape)[b],
    )


def _least_violating(
    u: np.ndarray,
    slack: np.ndarray,
    u_des: np.ndarray,
    rows: Rows,
    pairs: int,
    weights: tuple[float, float] | np.ndarray,
    config: FilterConfig,
) -> None:
    """Where some row needs slack at the slack QP's input, the least-violating input: road
    rows first, then the pair rows braking does not lower, then the others (module docstring;
    in place). Shapes: u, u_des ``[B, 2]``, slack ``[B, M]``;
    the first ``pairs`` of the M rows are pair rows, the others road rows."""
    redo = np.flatnonzero((slack > INFEASIBLE).any(-1))
    if redo.size == 0:
        return
    lg, offset, used = (r[redo] for r in rows)
    ud = u_des[redo]
    w = np.broadcast_to(np.asarray(weights, dtype=np.float64), u.shape)[redo]
    road = np.zeros(used.shape, dtype=bool)
    road[:, pairs:] = True
    road &= used
    behind = used & ~road & (lg[..., 0] > 0.0)  # braking only lowers these rows
    shift = np.zeros(used.shape)
    done = np.zeros(used.shape, dtype=bool)
    for group in (road, used & ~road & ~behind, behind):
        cap = _least_worst(ud, (lg, offset, group), ~done, shift, w, config)
        shift = np.where(group, cap[:, None] + config.violation_tolerance, shift)
        done |= group
    relaxed = solve_arrays(ud, lg, offset + shift, used, **_solver_options(config, w))[0]
    yaw = config.bounds.yaw_rate
    brake = np.stack((np.full(redo.size, config.bounds.accel[0]), np.clip(ud[:, 1], *yaw)), -1)
    caps = shift + INFEASIBLE
    chosen = relaxed
    for candidate in (u[redo], brake):  # the later, the safer: it wins where it is as good
        good = np.asarray(_violation(lg, offset, used, candidate) <= caps).all(-1, keepdims=True)
        chosen = np.where(good, candidate, chosen)
    u[redo] = chosen


def _violation(lg: np.ndarray, offset: np.ndarray, used: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``[B, M]`` max(0, −(lg·u + offset)) of the used rows (0 elsewhere) at ``u [B, 2]``."""
    return np.where(used, np.maximum(-(np.einsum("bkx,bx->bk", lg, u) + offset), 0.0), 0.0)


def _solver_options(config: FilterConfig, weights: np.ndarray) -> dict:
    return {
        "bounds": config.bounds,
        "slack_penalty": max(config.slack_penalty, _EXACT_PENALTY),
        "solver": config.solver,
        "input_weights": weights,
    }


def _least_worst(
    u_des: np.ndarray,
    rows: Rows,
    ignored: np.ndarray,
    shift: np.ndarray,
    weights: np.ndarray,
    config: FilterConfig,
) -> np.ndarray:
    """``[B]`` the least z ≥ 0 for which an input in the box meets every row of ``rows``'s
    mask relaxed by z (lg·u + offset + z ≥ 0) and the rows neither there nor ``ignored``
    relaxed by ``shift [B, M]`` (those must be feasible together): bisection, each step one
    exact slack QP (feasible iff it needs no slack)."""
    lg, offset, target = rows
    if not target.any():
        return np.zeros(u_des.shape[0])
    fixed = ~target & ~ignored
    options = _solver_options(config, weights)
    start = solve_arrays(u_des, lg, offset + shift, fixed, **options)[0]  # meets the fixed rows
    low = np.zeros(u_des.shape[0])
    high = _violation(lg, offset, target, start).max(-1)  # feasible at start
    for _ in range(_BISECTIONS):
        mid = 0.5 * (low + high)
        relaxed = np.where(target, offset + mid[:, None], offset + shift)
        needed = solve_arrays(u_des, lg, relaxed, target | fixed, **options)[1]
        feasible = (needed <= INFEASIBLE).all(-1)
        high, low = np.where(feasible, mid, high), np.where(feasible, low, mid)
    return high


def _masked(values: Any, mask: np.ndarray) -> np.ndarray:
    """float64 values with the padding rows zeroed (their values may be anything)."""
    return masked(kernel_array(numpy64(values), np.float64), kernel_array(mask, np.bool_))


def _box(bounds: InputBounds) -> tuple[np.ndarray, np.ndarray]:
    return (
        np.array((bounds.accel[0], bounds.yaw_rate[0])),
        np.array((bounds.accel[1], bounds.yaw_rate[1])),
    )


def _weights(config: FilterConfig, speed: np.ndarray) -> tuple[float, float] | np.ndarray:
    """:meth:`FilterConfig.weights` from the speeds ``[B]``."""
    if config.cost == "input":
        return config.input_weights
    if speed.shape == (1,):  # one agent: the same operations on its speed alone
        one = max(abs(float(speed[0])), config.speed_floor)
        return np.array([[1.0, config.lateral_weight * (one * one)]])
    floor = np.maximum(np.abs(speed), config.speed_floor)
    return np.stack((np.ones_like(floor), config.lateral_weight * floor**2), -1)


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
    import torch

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
