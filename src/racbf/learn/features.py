"""The non-image inputs of γ(i, x) for a pair seen from agent i (paper Sec. V-B, plus lanes).

Always :data:`racbf.learn.model.STATE_FEATURES` (the paper's relative vehicle states) first, then,
when the model asks for them:

* ``lane_features`` — :data:`racbf.learn.model.LANE_FEATURES`, from :class:`racbf.data.lanes.LaneIndex`: whether i
  and j each drive in a lane running their way, i's heading and lateral offset relative to its
  lane, where j is *along i's lane* (ahead/behind, s; beside, d), j's own offset, and the angle
  between their lanes (same direction, oncoming, crossing). With these γ can tell a car behind in
  the same lane from one in the oncoming lane, so pairs of any relative heading may be trained
  on (prepare with ``--theta-max 180``).
* ``type_features`` — :data:`racbf.learn.model.TYPE_FEATURES`: one-hot agent types of i and j (``"other"`` is all
  zeros), so pedestrian and cyclist pairs (prepare with ``--all-types``) get their own shares.
* ``interaction_features`` — :data:`racbf.learn.model.INTERACTION_FEATURES`
  (:func:`racbf.learn.interaction.interaction_columns`): arrival times at the conflict point,
  time and distance of closest approach, closing speed.

Distances are divided by ``position_scale`` as the state features are. Torch index tensors give
torch features (training, a run's γ), numpy index arrays numpy features (the torch-free filter,
:class:`racbf.agents.safety.SafetyFilter`): the same operations, by the inputs' library.
"""

from __future__ import annotations

import numpy as np

from racbf.arrays import numpy64
from racbf.data.lanes import LaneIndex
from racbf.data.scene import Scene
from racbf.learn.interaction import interaction_columns
from racbf.learn.spec import TYPE_CLASSES, Array, ModelConfig, namespace, relative_features


def pair_features(
    scene: Scene,
    i: Array,
    j: Array,
    t: Array,
    config: ModelConfig,
    lanes: LaneIndex | None = None,
) -> tuple[Array, Array]:
    """Features of pairs (i[p], j[p]) at steps t[p] seen from i and from j: ``[P]`` int tensors
    (or numpy arrays) -> two ``[P, len(feature_names(config))]``
    (:func:`racbf.learn.model.feature_names`) float64 tensors (or numpy arrays).

    ``lanes`` is the scene map's :class:`LaneIndex` (built here when lane features are asked
    for and none is given; pass it to reuse one across calls on the same map).
    """
    xp = namespace(i)
    if xp is np:
        states = np.asarray(scene.states, dtype=np.float64)
    else:  # a read-only array (a loaded scene's) is copied: torch warns on tensors it cannot write
        states = xp.as_tensor(np.require(scene.states, requirements="W"), dtype=xp.float64)
    x_i, x_j = states[i, t], states[j, t]
    matches = None
    if config.lane_features:
        index = lanes if lanes is not None else LaneIndex(scene.map)
        matches = _matches(xp, index, states, i, j, t)
    types = None
    if config.type_features:
        onehot = type_onehot(xp, scene.agent_types)
        types = (onehot[i], onehot[j])
    return state_pair_features(x_i, x_j, config, matches, types)


def state_pair_features(
    x_i: Array,
    x_j: Array,
    config: ModelConfig,
    matches: tuple[tuple, tuple] | None = None,
    types: tuple[Array, Array] | None = None,
) -> tuple[Array, Array]:
    """:func:`pair_features` of pairs already gathered: states ``x_i``, ``x_j [P, 4]`` (x, y m,
    v m/s, θ rad), their lane matches (found, lane heading rad, lateral offset m; each ``[P]``,
    of i and of j; required for ``lane_features``) and one-hot types ``[P, 3]`` of i and of j
    (required for ``type_features``) -> (seen from i, seen from j), each ``[P, F]`` float64.
    """
    xp = namespace(x_i)
    if config.lane_features and matches is None:
        raise ValueError("lane features need the pairs' lane matches")
    if config.type_features and types is None:
        raise ValueError("type features need the pairs' one-hot types")
    if xp is np:  # the compiled pass (racbf.learn.feature_kernel), the same numbers
        from racbf.learn.feature_kernel import pair_columns

        both = pair_columns(
            x_i,
            x_j,
            config,
            matches if config.lane_features else None,
            types if config.type_features else None,
        )
        if config.interaction_features:
            both = np.concatenate((both, interaction_columns(both, config)), -1)
        count = x_i.shape[0]
        return both[:count], both[count:]
    # both views in one pass (elementwise, so each row is what a call per view would give):
    # rows [0, P) seen from i, rows [P, 2P) seen from j
    first = _cat0(xp, (x_i, x_j))
    second = _cat0(xp, (x_j, x_i))
    parts = [relative_features(first, second, config)]
    if config.lane_features and matches is not None:
        m_i, m_j = matches
        m_first = tuple(_cat0(xp, pair) for pair in zip(m_i, m_j, strict=True))
        m_second = tuple(_cat0(xp, pair) for pair in zip(m_j, m_i, strict=True))
        parts.append(_lane_columns(xp, first, second, m_first, m_second, config))
    if config.type_features and types is not None:
        parts.append(_cat(xp, (_cat0(xp, types), _cat0(xp, types[::-1]))))
    if config.interaction_features:
        parts.append(interaction_columns(parts[0], config))
    both = _cat(xp, parts)
    count = x_i.shape[0]
    return both[:count], both[count:]


def _cat(xp, parts) -> Array:
    """``parts`` joined along the last axis."""
    return xp.concatenate(parts, -1) if xp is np else xp.cat(parts, dim=-1)


def _cat0(xp, parts) -> Array:
    """``parts`` joined along the first axis."""
    return xp.concatenate(parts) if xp is np else xp.cat(parts)


def _as(xp, array: np.ndarray) -> Array:
    """A float64 numpy array as the library ``xp``'s."""
    return array if xp is np else xp.as_tensor(array)


def _matches(xp, index: LaneIndex, states, i, j, t) -> tuple[tuple, tuple]:
    """(found, lane heading, lateral offset), each ``[P]`` float64, of agents i and of agents j
    at steps t; every (agent, step) is located once, however many pairs it is in."""
    steps = states.shape[1]
    keys, inverse = xp.unique(_cat(xp, (i, j)) * steps + _cat(xp, (t, t)), return_inverse=True)
    pose = numpy64(states[keys // steps, keys % steps])
    m = index.locate(pose[:, :2], pose[:, 3])
    columns = [_as(xp, np.asarray(a, dtype=np.float64)) for a in (m.found, m.heading, m.lateral)]
    n = i.shape[0]
    return tuple(c[inverse[:n]] for c in columns), tuple(c[inverse[n:]] for c in columns)


def _lane_columns(xp, x_i, x_j, m_i, m_j, config: ModelConfig) -> Array:
    """:data:`racbf.learn.model.LANE_FEATURES` of j seen from i, ``[P, 10]``."""
    found_i, phi_i, offset_i = m_i
    found_j, phi_j, offset_j = m_j
    gap = x_j[:, :2] - x_i[:, :2]
    c, s = xp.cos(phi_i), xp.sin(phi_i)
    along = (c * gap[:, 0] + s * gap[:, 1]) / config.position_scale
    across = (-s * gap[:, 0] + c * gap[:, 1]) / config.position_scale
    rel_i = x_i[:, 3] - phi_i
    rel_lanes = phi_j - phi_i
    return xp.stack(
        (
            found_i,
            xp.sin(rel_i),
            xp.cos(rel_i),
            offset_i / config.position_scale,
            along,
            across,
            found_j,
            offset_j / config.position_scale,
            xp.sin(rel_lanes),
            xp.cos(rel_lanes),
        ),
        -1,
    )


def type_onehot(xp, agent_types) -> Array:
    """``[A, 3]`` float64 one-hot of :data:`TYPE_CLASSES` (zeros for ``"other"``)."""
    types = np.asarray(agent_types, dtype=object)
    onehot = np.stack([types == c for c in TYPE_CLASSES], axis=-1).astype(np.float64)
    return _as(xp, onehot).reshape(len(types), len(TYPE_CLASSES))
