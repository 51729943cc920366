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

Distances are divided by ``position_scale`` as the state features are.
"""

from __future__ import annotations

import numpy as np
import torch

from racbf.data.lanes import LaneIndex
from racbf.data.scene import Scene
from racbf.learn.interaction import interaction_columns
from racbf.learn.model import TYPE_CLASSES, ModelConfig, relative_features


def pair_features(
    scene: Scene,
    i: torch.Tensor,
    j: torch.Tensor,
    t: torch.Tensor,
    config: ModelConfig,
    lanes: LaneIndex | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Features of pairs (i[p], j[p]) at steps t[p] seen from i and from j: ``[P]`` int tensors
    -> two ``[P, len(feature_names(config))]`` (:func:`racbf.learn.model.feature_names`) float64 tensors.

    ``lanes`` is the scene map's :class:`LaneIndex` (built here when lane features are asked
    for and none is given; pass it to reuse one across calls on the same map).
    """
    # a read-only array (a loaded scene's) is copied: torch warns on tensors it cannot write
    states = torch.as_tensor(np.require(scene.states, requirements="W"), dtype=torch.float64)
    x_i, x_j = states[i, t], states[j, t]
    parts_i, parts_j = [relative_features(x_i, x_j, config)], [relative_features(x_j, x_i, config)]
    if config.lane_features:
        index = lanes if lanes is not None else LaneIndex(scene.map)
        m_i, m_j = _matches(index, states, i, j, t)
        parts_i.append(_lane_columns(x_i, x_j, m_i, m_j, config))
        parts_j.append(_lane_columns(x_j, x_i, m_j, m_i, config))
    if config.type_features:
        onehot = _type_onehot(scene.agent_types)
        parts_i.append(torch.cat((onehot[i], onehot[j]), dim=-1))
        parts_j.append(torch.cat((onehot[j], onehot[i]), dim=-1))
    if config.interaction_features:
        parts_i.append(interaction_columns(parts_i[0], config))
        parts_j.append(interaction_columns(parts_j[0], config))
    return torch.cat(parts_i, dim=-1), torch.cat(parts_j, dim=-1)


def _matches(index: LaneIndex, states: torch.Tensor, i, j, t) -> tuple[tuple, tuple]:
    """(found, lane heading, lateral offset), each ``[P]`` float64, of agents i and of agents j
    at steps t; every (agent, step) is located once, however many pairs it is in."""
    steps = states.shape[1]
    keys, inverse = torch.unique(torch.cat((i, j)) * steps + torch.cat((t, t)), return_inverse=True)
    pose = states[keys // steps, keys % steps].detach().cpu().numpy()
    m = index.locate(pose[:, :2], pose[:, 3])
    columns = [
        torch.as_tensor(np.asarray(a, dtype=np.float64)) for a in (m.found, m.heading, m.lateral)
    ]
    n = i.shape[0]
    return tuple(c[inverse[:n]] for c in columns), tuple(c[inverse[n:]] for c in columns)


def _lane_columns(x_i, x_j, m_i, m_j, config: ModelConfig) -> torch.Tensor:
    """:data:`racbf.learn.model.LANE_FEATURES` of j seen from i, ``[P, 10]``."""
    found_i, phi_i, offset_i = m_i
    found_j, phi_j, offset_j = m_j
    gap = x_j[:, :2] - x_i[:, :2]
    c, s = torch.cos(phi_i), torch.sin(phi_i)
    along = (c * gap[:, 0] + s * gap[:, 1]) / config.position_scale
    across = (-s * gap[:, 0] + c * gap[:, 1]) / config.position_scale
    rel_i = x_i[:, 3] - phi_i
    rel_lanes = phi_j - phi_i
    return torch.stack(
        (
            found_i,
            torch.sin(rel_i),
            torch.cos(rel_i),
            offset_i / config.position_scale,
            along,
            across,
            found_j,
            offset_j / config.position_scale,
            torch.sin(rel_lanes),
            torch.cos(rel_lanes),
        ),
        dim=-1,
    )


def _type_onehot(agent_types) -> torch.Tensor:
    """``[A, 3]`` float64 one-hot of :data:`TYPE_CLASSES` (zeros for ``"other"``)."""
    types = np.asarray(agent_types, dtype=object)
    return torch.as_tensor(
        np.stack([types == c for c in TYPE_CLASSES], axis=-1).astype(np.float64)
    ).reshape(len(types), len(TYPE_CLASSES))
