"""The safety filter as a component: numpy in, numpy out, one call per control step.

``racbf.SafetyFilter(**overrides)`` is the RA-CBF filter of eq. 9 with the even split (γ = 0)
by default; the keyword overrides are :class:`racbf.control.filter.FilterConfig` fields (e.g.
``mode="worst_case"``, ``alpha=1.0``). :meth:`SafetyFilter.load` gives the learned γ of a
``racbf train`` run or a ``racbf export`` folder (:func:`racbf.load_gamma_model`).

Each step the filter collects the affine rows of its row sources
(:mod:`racbf.agents.row_sources`: by default the pair and kink rows of every neighbour, the
road-boundary rows when a :class:`racbf.agents.road.Road` is given, the chord-neighbour rows
when the neighbours' yaw rates are given) and solves one slack QP over all of them
(:class:`racbf.control.filter.SafetyFilter`, every source's rows passed as its ``extra`` rows
at their own weight, so ``keep_braking`` and the solver are the closed loop's). Like the closed-loop ego
(:class:`racbf.agents.filtered.FilteredEgo`) the acceleration is at least
:func:`racbf.dynamics.brake_floor` (−v/dt): the filter brakes the car to a stop, it does not
reverse it.

γ of a learned model is computed from the step's states alone: the ego is agent i, each
neighbour agent j, all of type ``"vehicle"``, in a one-step scene per ego
(:func:`racbf.learn.features.pair_features`). Lane features come from the road's lanes when
the road was made from a scene with lanes (:meth:`Road.from_scene`). Without lanes, every car
is "in no lane": its found flag is 0, its lane heading is its own heading (relative heading
features sin 0, cos 1), its lateral offset 0, the neighbour's along/across position is its
position in the ego's own frame and the lanes' relative angle is the cars' relative heading.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from racbf.agents.road import Road
from racbf.agents.row_sources import (
    AffineRows,
    ChordRows,
    PairRows,
    RoadRowSource,
    RowSource,
    StepContext,
    empty_rows,
)
from racbf.agents.step_kernel import pair_values
from racbf.barrier_kernel import kernel_array
from racbf.constraints import InputBounds, bounded_gamma
from racbf.control.filter import FilterConfig, solve_rows
from racbf.control.rows import owned_values
from racbf.dynamics import brake_floors
from racbf.finite import all_finite, any_fault
from racbf.gamma import GammaModel

#: u counts as changed (``FilterStep.intervened``) where it differs from u_des by more, m/s² or
#: rad/s
INTERVENED = 1e-6
#: the most egos and neighbour slots of one call
MAX_BATCH = 1_000_000
MAX_NEIGHBOURS = 10_000

__all__ = ["FilterStep", "SafetyFilter"]


@dataclass(frozen=True)
class FilterStep:
    """One filter step of an ego against N neighbours (:meth:`SafetyFilter.step`); from
    :meth:`SafetyFilter.step_many` every field has a leading batch dimension B.

    Attributes:
        u: ``[2]`` the filtered input a (m/s²), ω (rad/s).
        slack: the rows' violation at u (units of ḣ): per neighbour its worst row, summed,
            plus every other row's; 0 where all hold (and for mode ``"none"``).
        gamma: ``[N]`` the ego's share γ_i against each neighbour (0 for the even split).
        h: ``[N]`` the pairwise barrier h against each neighbour (+inf at a padding slot).
        constraint: ``[N]`` the ego's RA-CBF value lg·u + offset at u against each neighbour,
            the worst of its rows (pair, kink and chord rows; +inf at a padding slot).
        intervened: whether u differs from u_des (by more than :data:`INTERVENED`).
    """

    u: np.ndarray
    slack: np.ndarray | float
    gamma: np.ndarray
    h: np.ndarray
    constraint: np.ndarray
    intervened: np.ndarray | bool


class SafetyFilter:
    """``SafetyFilter(**overrides)``: the filter of :class:`FilterConfig` fields ``overrides``.

    Args:
        row_sources: the :class:`RowSource` s whose rows enter the QP; None = the defaults
            (module docstring). Pass ``[PairRows(), RoadRowSource(), ChordRows(), mine]`` to
            add one's own rows to the built-in ones.
        gamma_model: γ for mode ``"learned"`` (use :meth:`load`).
        dt: the control step, s (the brake floor −v/dt).
        config: a whole :class:`FilterConfig` (``overrides`` then replace its fields).
    """

    def __init__(
        self,
        *,
        row_sources: Sequence[RowSource] | None = None,
        gamma_model: GammaModel | None = None,
        dt: float = 0.1,
        config: FilterConfig | None = None,
        **overrides: object,
    ) -> None:
        known = {f.name for f in fields(FilterConfig)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(f"unknown filter settings {unknown}; FilterConfig has {sorted(known)}")
        self.config = replace(config or FilterConfig(), **overrides)  # type: ignore[arg-type]
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a number > 0 (s), got {dt}")
        self.dt = float(dt)
        if (gamma_model is None) == (self.config.mode == "learned"):
            raise ValueError(
                "mode 'learned' needs a γ model (SafetyFilter.load(folder)) and only it takes one"
            )
        if gamma_model is not None:  # the model's own bound of γ (FeatureSpec.gamma_bound)
            bound = gamma_model.spec.gamma_bound
            if "gamma_bound" in overrides and overrides["gamma_bound"] != bound:
                raise ValueError(
                    f"gamma_bound is the γ model's own ({bound!r}), not {overrides['gamma_bound']!r}"
                )
            self.config = replace(self.config, gamma_bound=bound)
        self.gamma_model = gamma_model
        self._features = None if gamma_model is None else _FeatureMaker(gamma_model)
        self.row_sources: tuple[RowSource, ...] | None = (
            None if row_sources is None else tuple(row_sources)
        )
        for source in self.row_sources or ():
            if not callable(source):
                raise TypeError(f"row source {source!r} is not callable (context -> AffineRows)")

    @classmethod
    def load(cls, path: str | Path, **overrides: object) -> SafetyFilter:
        """The learned filter of a ``racbf train`` run or ``racbf export`` folder ``path``: its
        γ (:func:`racbf.load_gamma_model`) and the filter settings it is meant for
        (:func:`racbf.learn.deploy.load_filter_config`: an export's ``model.json`` ``filter``,
        a run's α and barrier); ``overrides`` replace :class:`FilterConfig` fields of those
        (the mode stays ``learned``)."""
        from racbf.learn.deploy import load_filter_config, load_gamma_model

        overrides["mode"] = "learned"
        model = load_gamma_model(path)
        return cls(gamma_model=model, config=load_filter_config(path), **overrides)  # type: ignore[arg-type]

    def with_settings(self, *, dt: float | None = None, **overrides: object) -> SafetyFilter:
        """A copy with :class:`FilterConfig` fields ``overrides`` and the control step ``dt``
        (s) replaced; the same row sources and γ."""
        return SafetyFilter(
            row_sources=self.row_sources,
            gamma_model=self.gamma_model,
            dt=self.dt if dt is None else dt,
            config=self.config,
            **overrides,
        )

    def sources(self, context: StepContext) -> tuple[RowSource, ...]:
        """The row sources of a step: the given ones, or the defaults (module docstring)."""
        if self.row_sources is not None:
            return self.row_sources
        chosen: list[RowSource] = [PairRows()]
        if context.road is not None:
            chosen.append(RoadRowSource())
        if context.others_yaw_rate is not None and self.config.chord_neighbours:
            chosen.append(ChordRows())
        return tuple(chosen)

    def step(
        self,
        ego_state: np.ndarray,
        ego_extent: np.ndarray,
        others_state: np.ndarray,
        others_extent: np.ndarray,
        u_des: np.ndarray,
        *,
        others_yaw_rate: np.ndarray | None = None,
        road: Road | None = None,
    ) -> FilterStep:
        """Filter ``u_des [2]`` (a m/s², ω rad/s) of the ego ``ego_state [4]`` (x, y m, v m/s,
        θ rad), ``ego_extent [2]`` (length, width m) against ``others_state [N, 4]``,
        ``others_extent [N, 2]`` (N ≥ 0); ``others_yaw_rate [N]`` rad/s adds the chord rows of
        turning neighbours, ``road`` the road-boundary rows. ValueError for a wrong shape or a
        non-finite value."""
        inputs = (ego_state, ego_extent, others_state, others_extent, u_des, others_yaw_rate)
        ego, extent, others, sizes, desired, rates = _valid_step(inputs) or _checked_step(inputs)
        num = others.shape[0]
        _check_road(road)
        # checked as one ego with every slot used: step_many's checks would find the same
        u, slack, gamma, h, constraint = self._filter(
            ego[None],
            extent[None],
            others[None],
            sizes[None],
            np.ones((1, num), dtype=bool),
            desired[None],
            rates,
            road,
        )
        return FilterStep(
            u=u[0],
            slack=float(slack[0]),
            gamma=gamma[0],
            h=h[0],
            constraint=constraint[0],
            intervened=bool(
                abs(u[0, 0] - desired[0]) > INTERVENED or abs(u[0, 1] - desired[1]) > INTERVENED
            ),
        )

    def step_many(
        self,
        ego_state: np.ndarray,
        ego_extent: np.ndarray,
        others_state: np.ndarray,
        others_extent: np.ndarray,
        u_des: np.ndarray,
        *,
        mask: np.ndarray | None = None,
        others_yaw_rate: np.ndarray | None = None,
        road: Road | None = None,
    ) -> FilterStep:
        """:meth:`step` for B egos: ``ego_state [B, 4]``, ``ego_extent [B, 2]``,
        ``others_state [B, N, 4]``, ``others_extent [B, N, 2]``, ``u_des [B, 2]``, ``mask
        [B, N]`` bool (False = padding, its values never read; None = all True),
        ``others_yaw_rate [B, N]``; one ``road`` for all. Returns a :class:`FilterStep` whose
        fields lead with B."""
        ego = np.asarray(ego_state, dtype=np.float64)
        batch = ego.shape[0] if ego.ndim == 2 else -1
        if not 0 < batch <= MAX_BATCH:
            raise ValueError(f"ego_state must have shape [B, 4], 1 <= B <= {MAX_BATCH}")
        others = np.asarray(others_state, dtype=np.float64)
        num = others.shape[1] if others.ndim == 3 else -1
        if not 0 <= num <= MAX_NEIGHBOURS:
            raise ValueError(f"others_state must have shape [B, N, 4], N <= {MAX_NEIGHBOURS}")
        if mask is None:
            used = np.ones((batch, num), dtype=bool)
        else:
            used = np.asarray(mask)
            if used.shape != (batch, num) or used.dtype != np.bool_:
                raise ValueError(f"mask must be a bool array of shape {[batch, num]}")
        ego = _array("ego_state", ego, (batch, 4))
        extent = _array("ego_extent", ego_extent, (batch, 2))
        if (extent <= 0).any():
            raise ValueError("ego_extent (length, width) must be > 0")
        others = _array("others_state", others, (batch, num, 4), used)
        sizes = _array("others_extent", others_extent, (batch, num, 2), used)
        if (sizes[used] <= 0).any():
            raise ValueError("others_extent (length, width) must be > 0")
        sizes = np.where(used[..., None], sizes, 1.0)
        desired = _array("u_des", u_des, (batch, 2))
        rates = None
        if others_yaw_rate is not None:
            rates = _array("others_yaw_rate", others_yaw_rate, (batch, num), used)
        _check_road(road)
        u, slack, gamma, h, constraint = self._filter(
            ego, extent, others, sizes, used, desired, rates, road
        )
        return FilterStep(
            u=u,
            slack=slack,
            gamma=gamma,
            h=h,
            constraint=constraint,
            intervened=np.abs(u - desired).max(-1) > INTERVENED,
        )

    def _filter(
        self,
        ego: np.ndarray,
        extent: np.ndarray,
        others: np.ndarray,
        sizes: np.ndarray,
        used: np.ndarray,
        desired: np.ndarray,
        rates: np.ndarray | None,
        road: Road | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`step_many` on checked float64 inputs (padding zeroed, its extents 1): u
        ``[B, 2]``, slack ``[B]``, γ, h and constraint ``[B, N]``."""
        batch, num = used.shape
        gamma = np.zeros((batch, num))
        if self._features is not None and used.any():
            gamma = self._features.gamma(ego, others, used, road)
        groups = self._groups(ego)
        if len(groups) == 1:  # every ego in one input box: the arrays as they are
            context = StepContext(
                ego, extent, others, sizes, used, groups[0][1], gamma, rates, road, self.dt
            )
            u, slack, constraint = self._solve(context, desired)
            h, share = _barrier(context, batch, num)
        else:
            u, slack, constraint, h, share = self._solve_groups(
                groups, ego, extent, others, sizes, used, desired, gamma, rates, road
            )
        if self.config.mode == "learned" and self.config.gamma_bound == "even_share":
            gamma = np.where(used, bounded_gamma(gamma, np.where(used, share, 0.0)), 0.0)
        return u, slack, gamma, h, constraint

    def _solve_groups(
        self,
        groups: list[tuple[np.ndarray, FilterConfig]],
        ego: np.ndarray,
        extent: np.ndarray,
        others: np.ndarray,
        sizes: np.ndarray,
        used: np.ndarray,
        desired: np.ndarray,
        gamma: np.ndarray,
        rates: np.ndarray | None,
        road: Road | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """u ``[B, 2]``, slack ``[B]``, constraint, h and the even share ``[B, N]`` of egos in
        several input boxes (:meth:`_groups`), one QP call per box."""
        batch, num = used.shape
        u = np.zeros((batch, 2))
        slack, constraint = np.zeros(batch), np.full((batch, num), np.inf)
        h = np.full((batch, num), np.inf)  # the pairwise barrier (+inf at padding)
        share = np.full((batch, num), np.inf)
        for rows, config in groups:
            context = StepContext(
                ego[rows],
                extent[rows],
                others[rows],
                sizes[rows],
                used[rows],
                config,
                gamma[rows],
                None if rates is None else rates[rows],
                road,
                self.dt,
            )
            u[rows], slack[rows], constraint[rows] = self._solve(context, desired[rows])
            h[rows], share[rows] = _barrier(context, len(rows), num)
        return u, slack, constraint, h, share

    def _groups(self, ego: np.ndarray) -> list[tuple[np.ndarray, FilterConfig]]:
        """The egos ``[B]`` split by their input box: 𝒰 with a ≥ brake_floor(v, dt)."""
        bounds = self.config.bounds
        lo, hi = bounds.accel
        if ego.shape[0] == 1:  # one ego: the same operations on its speed alone
            floor = max(min(-max(float(ego[0, 2]), 0.0) / self.dt, hi), lo)
            if floor <= lo:
                return [(np.zeros(1, dtype=np.int64), self.config)]
            box = InputBounds(accel=(floor, hi), yaw_rate=bounds.yaw_rate)
            return [(np.zeros(1, dtype=np.int64), self.config.with_bounds(box))]
        # every ego's brake floor, clipped to the box's acceleration range
        floors = np.maximum(np.minimum(brake_floors(ego[:, 2], self.dt), hi), lo)
        free = floors <= lo
        if free.all():
            return [(np.arange(ego.shape[0]), self.config)]
        groups = [(np.flatnonzero(free), self.config)] if free.any() else []
        for floor in np.unique(floors[~free]):
            box = InputBounds(accel=(float(floor), hi), yaw_rate=bounds.yaw_rate)
            groups.append((np.flatnonzero(floors == floor), self.config.with_bounds(box)))
        return groups

    def _solve(
        self, context: StepContext, u_des: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """u ``[B, 2]``, slack ``[B]`` and each neighbour's constraint ``[B, N]`` of the QP over
        every source's rows."""
        cfg = context.config
        batch, num = context.mask.shape
        parts = [
            _checked(source(context), batch, num, source) for source in self.sources(context)
        ] or [empty_rows(batch)]
        lg, offset, used, owner, weight = _joined(parts)
        # every row an affine row of its source's weight (each its own slack group): the QP
        # gets weight · row (the rows themselves where every weight is 1)
        qp_lg, qp_offset = lg, offset
        if (weight != 1.0).any():
            qp_lg, qp_offset = lg * weight[:, None], offset * weight
        u, _ = solve_rows(
            cfg,
            context.ego_state[:, 2],
            u_des,
            (qp_lg, qp_offset, used),
            weight,
            0,
            lambda: np.arange(lg.shape[1]),
        )
        constraint, free = owned_values(lg, offset, used, owner, u, num)
        slack = free.sum(-1)
        slack += np.where(np.isfinite(constraint), np.maximum(-constraint, 0.0), 0.0).sum(-1)
        if cfg.mode == "none":
            slack = np.zeros(batch)
        return u, slack, constraint


def _barrier(context: StepContext, batch: int, num: int) -> tuple[np.ndarray, np.ndarray]:
    """h and the even share ½(α h + L_f h) ``[B, N]`` of the context's pairs, +inf at padding:
    the rows of the actual headings, the first group of :attr:`StepContext.pair_table`."""
    table = context.pair_table
    return pair_values(
        kernel_array(table.b, np.int64),
        kernel_array(table.n, np.int64),
        kernel_array(table.packed, np.float64),
        table.sizes[0],
        context.config.alpha,
        (batch, num),
    )


def _joined(
    parts: list[AffineRows],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The sources' rows side by side: lg ``[B, M, 2]``, offset, used, owner ``[B, M]`` (−1 =
    no neighbour's) and each row's weight ``[M]``."""
    widths = [p.mask.shape[1] for p in parts]
    weight = np.repeat(np.array([p.weight for p in parts], dtype=np.float64), widths)
    if len(parts) == 1:
        owner = parts[0].owner
        owner = np.full(parts[0].mask.shape, -1) if owner is None else owner
        return parts[0].lg, parts[0].offset, parts[0].mask, owner, weight
    owner = np.full((parts[0].mask.shape[0], sum(widths)), -1)
    start = 0
    for p, width in zip(parts, widths, strict=True):
        if p.owner is not None:
            owner[:, start : start + width] = p.owner
        start += width
    return (
        np.concatenate([p.lg for p in parts], 1),
        np.concatenate([p.offset for p in parts], 1),
        np.concatenate([p.mask for p in parts], 1),
        owner,
        weight,
    )


class _FeatureMaker:
    """γ of a model for the step's pairs (module docstring)."""

    def __init__(self, model: GammaModel) -> None:
        from racbf.learn.features import type_onehot
        from racbf.learn.spec import (
            INTERACTION_FEATURES,
            LANE_FEATURES,
            TYPE_FEATURES,
            ModelConfig,
            feature_names,
        )

        spec = model.spec
        if spec.uses_rasters:
            raise ValueError(
                f"γ model with encoder {spec.encoder!r} needs rasters of a scene; the filter "
                "takes state-only models (encoder: none)"
            )
        names = set(spec.names)
        self.config = ModelConfig(
            position_scale=spec.position_scale,
            speed_scale=spec.speed_scale,
            lane_features=LANE_FEATURES[0] in names,
            type_features=TYPE_FEATURES[0] in names,
            interaction_features=INTERACTION_FEATURES[0] in names,
        )
        if feature_names(self.config) != spec.names:
            raise ValueError(f"γ model's feature columns {spec.names} are not racbf's")
        self.model = model
        self._vehicle = type_onehot(np, ["vehicle"])  # [1, 3]

    def gamma(
        self, ego: np.ndarray, others: np.ndarray, used: np.ndarray, road: Road | None
    ) -> np.ndarray:
        """γ_i ``[B, N]`` of ego b against neighbour n (0 at padding): the features of
        :func:`racbf.learn.features.pair_features` for the pairs (ego b, neighbour n), every
        agent a ``"vehicle"``."""
        from racbf.learn.features import state_pair_features

        b, n = np.nonzero(used)
        x_i, x_j = ego[b], others[b, n]
        matches = None
        if self.config.lane_features:
            matches = self._lane_matches(x_i, x_j, road)
        types = None
        if self.config.type_features:
            types = (self._vehicle[np.zeros_like(b)],) * 2
        f_i, f_j = state_pair_features(x_i, x_j, self.config, matches, types)
        gamma_i, _ = self.model(f_i, f_j)
        out = np.zeros(used.shape)
        out[b, n] = gamma_i
        return out

    @staticmethod
    def _lane_matches(x_i: np.ndarray, x_j: np.ndarray, road: Road | None) -> tuple[tuple, tuple]:
        """(found, lane heading, lateral offset) ``[P]`` of the pairs' agents i and j: the road's
        lanes, or "in no lane" (module docstring) without them."""
        if road is None or road.lanes.points.shape[0] == 0:
            nowhere = np.zeros(x_i.shape[0])
            return (nowhere, x_i[:, 3].copy(), nowhere), (nowhere, x_j[:, 3].copy(), nowhere)
        poses = np.concatenate((x_i, x_j))
        m = road.lanes.locate(poses[:, :2], poses[:, 3])
        columns = [np.asarray(a, dtype=np.float64) for a in (m.found, m.heading, m.lateral)]
        count = x_i.shape[0]
        return tuple(c[:count] for c in columns), tuple(c[count:] for c in columns)


#: a step's checked inputs: ego [4], its extent [2], the others [N, 4], their extents [N, 2],
#: u_des [2] and the yaw rates [1, N] (or None)
StepInputs = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]


def _valid_step(inputs: tuple[object, ...]) -> StepInputs | None:
    """:meth:`SafetyFilter.step`'s inputs as float64 arrays (the yaw rates ``[1, N]`` or None)
    when every check of :func:`_checked_step` passes, in compiled passes; None when one
    fails (then :func:`_checked_step` says which). ``inputs``: ego_state, ego_extent,
    others_state, others_extent, u_des, others_yaw_rate (or None), as the caller gave them."""
    ego_state, ego_extent, others_state, others_extent, u_des, others_yaw_rate = inputs
    try:
        ego, extent, others, sizes, desired = (
            np.asarray(a, dtype=np.float64)
            for a in (ego_state, ego_extent, others_state, others_extent, u_des)
        )
        rates = None if others_yaw_rate is None else np.asarray(others_yaw_rate, np.float64)
    except (TypeError, ValueError):
        return None
    num = others.shape[0] if others.ndim == 2 else -1
    if not (
        0 <= num <= MAX_NEIGHBOURS
        and ego.shape == (4,)
        and extent.shape == (2,)
        and others.shape == (num, 4)
        and sizes.shape == (num, 2)
        and desired.shape == (2,)
        and (rates is None or rates.shape == (num,))
    ):
        return None
    finite = (ego, extent, others, sizes, desired) + (() if rates is None else (rates,))
    if any_fault(finite, (extent, sizes)):
        return None
    return ego, extent, others, sizes, desired, None if rates is None else rates[None]


def _checked_step(inputs: tuple[object, ...]) -> StepInputs:
    """:meth:`SafetyFilter.step`'s inputs checked one by one: ValueError naming the first that
    has a wrong shape or a non-finite entry, or an extent that is not > 0 (``inputs`` as for
    :func:`_valid_step`)."""
    ego_state, ego_extent, others_state, others_extent, u_des, others_yaw_rate = inputs
    ego = _array("ego_state", ego_state, (4,))
    extent = _array("ego_extent", ego_extent, (2,))
    others = np.asarray(others_state, dtype=np.float64)
    num = others.shape[0] if others.ndim == 2 else -1
    if num > MAX_NEIGHBOURS:
        raise ValueError(f"others_state must have shape [N, 4], N <= {MAX_NEIGHBOURS}")
    others = _array("others_state", others, (num, 4))
    sizes = _array("others_extent", others_extent, (num, 2))
    desired = _array("u_des", u_des, (2,))
    rates = None
    if others_yaw_rate is not None:
        rates = _array("others_yaw_rate", others_yaw_rate, (num,))[None]
    if (extent <= 0).any():
        raise ValueError("ego_extent (length, width) must be > 0")
    if (sizes <= 0).any():
        raise ValueError("others_extent (length, width) must be > 0")
    return ego, extent, others, sizes, desired, rates


def _check_road(road: object) -> None:
    """ValueError unless ``road`` is None or a :class:`Road`."""
    if road is not None and not isinstance(road, Road):
        raise ValueError(f"road must be a racbf.Road, got {type(road).__name__}")


def _array(
    name: str, value: object, shape: tuple[int, ...], mask: np.ndarray | None = None
) -> np.ndarray:
    """``value`` as float64 of ``shape``; ValueError for another shape or a non-finite entry
    (at padding slots, where ``mask [B, N]`` is False, any value is taken and zeroed)."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number array of shape {list(shape)}") from None
    if array.shape != shape or -1 in shape:
        raise ValueError(f"{name} must have shape {list(shape)}, got {list(array.shape)}")
    if mask is not None:
        keep = mask.reshape(mask.shape + (1,) * (array.ndim - mask.ndim))
        array = np.where(keep, array, 0.0)
    if not np.isfinite(array).all():
        raise ValueError(f"{name} holds a non-finite value")
    return array


#: the row sources of racbf itself: float64 rows, zero padding, bool masks, owners in range
_OWN_SOURCES = (PairRows, RoadRowSource, ChordRows)


def _checked(rows: AffineRows, batch: int, num: int, source: object) -> AffineRows:
    """A source's rows, checked: lg ``[B, M, 2]``, offset and mask ``[B, M]``, finite where
    used, owners in [−1, N); ValueError naming the source otherwise. The rows of racbf's own
    sources (:data:`_OWN_SOURCES`, built in that form) are checked only for finiteness."""
    if type(source) in _OWN_SOURCES:
        if not all_finite(rows.lg, rows.offset):
            raise ValueError(f"row source {source!r} returned a non-finite row")
        return rows
    lg, offset, mask = (np.asarray(a) for a in rows[:3])
    width = lg.shape[1] if lg.ndim == 3 else -1
    if (
        lg.shape != (batch, width, 2)
        or offset.shape != (batch, width)
        or mask.shape != (batch, width)
    ):
        raise ValueError(
            f"row source {source!r} must return lg [B={batch}, M, 2], offset and mask [B, M]"
        )
    mask = mask.astype(bool)
    lg = np.where(mask[..., None], lg.astype(np.float64), 0.0)
    offset = np.where(mask, offset.astype(np.float64), 0.0)
    if not (np.isfinite(lg).all() and np.isfinite(offset).all()):
        raise ValueError(f"row source {source!r} returned a non-finite row")
    owner = None if rows.owner is None else np.asarray(rows.owner, dtype=np.int64)
    if owner is not None and (
        owner.shape != mask.shape or (owner[mask] < -1).any() or (owner[mask] >= num).any()
    ):
        raise ValueError(f"row source {source!r}: owner must be [B, M] slots in [-1, {num})")
    if owner is not None:
        owner = np.where(mask, owner, -1)
    if not (np.isfinite(rows.weight) and rows.weight > 0):
        raise ValueError(f"row source {source!r}: weight must be > 0")
    return AffineRows(lg, offset, mask, owner, float(rows.weight))
