"""Row sources of :class:`racbf.agents.safety.SafetyFilter`: the affine rows of one QP.

A :class:`RowSource` turns the step's :class:`StepContext` into :class:`AffineRows`, constraints

    lg · u + offset ≥ 0        lg ``[B, M, 2]``, offset ``[B, M]``, mask ``[B, M]``

on the ego's input u = (a, ω) (m/s², rad/s), for a batch of B egos, M rows each (padding rows
masked). The filter concatenates the rows of all its sources into the one slack QP of eq. 9.
Built in:

* :class:`PairRows`: the pairwise RA-CBF row of each neighbour for the filter's mode (eqs. 6, 8)
  and the one-sided kink rows (:mod:`racbf.control.filter`), from one barrier-kernel call;
* :class:`RoadRowSource`: the road-boundary rows of a :class:`racbf.agents.road.Road`;
* :class:`ChordRows`: the rows of the chord neighbours of turning neighbours
  (:mod:`racbf.agents.prediction`).

A user's own source is any callable ``(context) -> AffineRows``. :class:`AffineRows` is the
control filter's own form of extra rows (:mod:`racbf.control.rows`; the ``extra`` argument of
:class:`racbf.control.filter.SafetyFilter`), so every source's rows enter the QP the same way,
each at its weight.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from racbf.control.filter import FilterConfig
from racbf.control.rows import AffineRows, RowGroup, RowTable, row_table

if TYPE_CHECKING:
    from racbf.agents.road import Road

__all__ = ["AffineRows", "ChordRows", "PairRows", "RoadRowSource", "RowSource", "StepContext"]


@dataclass(frozen=True)
class StepContext:
    """What a row source sees of one step of B egos against N neighbour slots each.

    Attributes:
        ego_state: ``[B, 4]`` x, y (m), v (m/s), θ (rad).
        ego_extent: ``[B, 2]`` length, width, m.
        others_state: ``[B, N, 4]``; others_extent: ``[B, N, 2]``; mask: ``[B, N]`` bool.
        config: the filter's settings (its input box includes the brake floor of the step).
        gamma: ``[B, N]`` the ego's share γ_i against each neighbour (0 for the even split).
        others_yaw_rate: ``[B, N]`` rad/s, or None when not known.
        road: the drivable area, or None.
        dt: the control step, s.
    """

    ego_state: np.ndarray
    ego_extent: np.ndarray
    others_state: np.ndarray
    others_extent: np.ndarray
    mask: np.ndarray
    config: FilterConfig
    gamma: np.ndarray
    others_yaw_rate: np.ndarray | None = None
    road: Road | None = None
    dt: float = 0.1

    @property
    def batch(self) -> int:
        return int(self.ego_state.shape[0])

    @cached_property
    def pair_table(self) -> RowTable:
        """Every pair and kink row of the neighbours (:func:`racbf.control.rows.row_table`),
        computed once per step."""
        return _table(self, self.others_state, self.mask)

    @cached_property
    def pair_groups(self) -> list[RowGroup]:
        """:attr:`pair_table` as its row groups (:func:`racbf.control.rows.row_groups`: the
        actual heading's, then the kink rows'): the first holds h of every used pair
        (``packed[:, 0]``)."""
        return self.pair_table.groups()


@runtime_checkable
class RowSource(Protocol):
    """``source(context) -> AffineRows`` (module docstring)."""

    def __call__(self, context: StepContext) -> AffineRows: ...


def empty_rows(batch: int) -> AffineRows:
    """No rows (M = 0) for ``batch`` egos."""
    return AffineRows(np.zeros((batch, 0, 2)), np.zeros((batch, 0)), np.zeros((batch, 0), bool))


def _table(context: StepContext, others_state: np.ndarray, mask: np.ndarray) -> RowTable:
    """The rows of the mode against ``others_state [B, N, 4]`` where ``mask`` (the
    neighbours' extents and γ are the context's)."""
    cfg = context.config
    gamma = context.gamma if cfg.mode == "learned" else None
    return row_table(
        context.ego_state,
        context.ego_extent,
        others_state,
        context.others_extent,
        mask,
        cfg,
        gamma,
    )


def neighbour_rows(context: StepContext, others_state: np.ndarray, mask: np.ndarray) -> AffineRows:
    """The pair and kink rows of the mode against ``others_state [B, N, 4]`` where ``mask``,
    each owned by its slot n (the neighbours' extents and γ are the context's)."""
    return packed_rows(_table(context, others_state, mask), mask.shape[0])


def packed_rows(table: RowTable, batch: int) -> AffineRows:
    """A row table as :class:`AffineRows` of ``batch`` egos, each owned by its slot n."""
    lg, owner = table.packed[:, 3:5], table.n.astype(np.int64)
    if batch == 1:  # one ego: its rows are the table's, in order
        return AffineRows(
            lg[None], table.offset[None], np.ones((1, owner.shape[0]), bool), owner[None]
        )
    # the table's rows in order, each ego's rows packed to the front in that order
    order = np.argsort(table.b, kind="stable")
    b = table.b[order]
    slot = np.arange(b.shape[0]) - np.searchsorted(b, b)  # rank of each row within its ego
    width = int(slot.max(initial=-1)) + 1
    rows_lg, offset = np.zeros((batch, width, 2)), np.zeros((batch, width))
    used, owned = np.zeros((batch, width), bool), np.full((batch, width), -1, dtype=np.int64)
    rows_lg[b, slot] = lg[order]
    offset[b, slot] = table.offset[order]
    used[b, slot] = True
    owned[b, slot] = owner[order]
    return AffineRows(rows_lg, offset, used, owned)


class PairRows:
    """The pairwise RA-CBF rows (and kink rows) of every neighbour for the filter's mode."""

    def __call__(self, context: StepContext) -> AffineRows:
        return packed_rows(context.pair_table, context.batch)


class ChordRows:
    """The rows of the chord neighbour of each neighbour turning faster than
    ``config.chord_min_rate`` (yaw rate clipped to ``config.other_bounds``), owned by that
    neighbour; nothing without ``others_yaw_rate``."""

    def __call__(self, context: StepContext) -> AffineRows:
        rates = context.others_yaw_rate
        if rates is None:
            return empty_rows(context.batch)
        cfg = context.config
        rates = np.clip(rates, *cfg.other_bounds.yaw_rate)
        turning = context.mask & (np.abs(rates) > cfg.chord_min_rate)
        chords = context.others_state.copy()
        chords[..., 3] += 0.5 * np.where(turning, rates, 0.0) * cfg.barrier.horizon
        return neighbour_rows(context, chords, turning)


class RoadRowSource:
    """The road-boundary rows of the context's road (nothing without one), weighted by
    ``config.road.priority``."""

    def __call__(self, context: StepContext) -> AffineRows:
        cfg = context.config
        if context.road is None or not cfg.road.enabled:
            return empty_rows(context.batch)
        rows = context.road.rows(
            context.ego_state, context.ego_extent, cfg.barrier.horizon, cfg.road
        )
        return AffineRows(rows.lg, rows.offset, rows.mask, None, cfg.road.priority)
