"""What a γ model takes, without torch: its layout (:class:`ModelConfig`) and feature columns.

:func:`feature_names` gives the columns of a layout in order and :func:`relative_features` the
paper's relative-state columns; :mod:`racbf.learn.features` adds the lane and type columns.
The network itself is :mod:`racbf.learn.model` (torch). The feature functions take torch
tensors (training, a run's γ) or numpy arrays (the torch-free filter) and compute with the
library of their inputs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np

from racbf.arrays import is_tensor
from racbf.config import validate_finite
from racbf.gamma import GAMMA_BOUNDS as _GAMMA_BOUNDS

Array: TypeAlias = Any  # a torch tensor or a numpy array

ENCODERS = ("resnet18", "small_cnn", "none")
PAIR_OUTPUTS = ("projected", "penalty")
#: how γ is bounded where it is used (:func:`racbf.constraints.bounded_gamma`): ``"none"`` (the
#: paper) or ``"even_share"`` (|γ_k| ≤ |½(α h + L_f h)|, each agent's even share of the pair's
#: CBF budget); one tuple with :data:`racbf.gamma.GAMMA_BOUNDS`
GAMMA_BOUNDS = _GAMMA_BOUNDS
#: relative-state features, in i's frame (x forward, y left): i's speed, j's position, j's speed,
#: heading difference θ_j − θ_i as (sin, cos) so that it is continuous.
STATE_FEATURES = ("v_i", "x_j", "y_j", "v_j", "sin_dtheta", "cos_dtheta")
#: lane features (``lane_features: true``, :mod:`racbf.learn.features`): i / j in a lane running
#: its way (0/1), i's heading and lateral offset relative to its lane, j's position along (s)
#: and across (d) i's lane, j's offset from its own lane, the angle between their lanes.
LANE_FEATURES = (
    "lane_i",
    "sin_lane_i",
    "cos_lane_i",
    "offset_i",
    "s_j_lane",
    "d_j_lane",
    "lane_j",
    "offset_j",
    "sin_lanes",
    "cos_lanes",
)
#: agent types with a one-hot column each for i and j (``type_features: true``); "other": zeros
TYPE_CLASSES = ("vehicle", "pedestrian", "cyclist")
TYPE_FEATURES = tuple(f"{c}_{k}" for k in ("i", "j") for c in TYPE_CLASSES)
#: the type groups of :data:`TYPE_FEATURES`: each class, and "other" for every other type
TYPE_GROUPS = (*TYPE_CLASSES, "other")
#: what the pair is doing (``interaction_features: true``, :mod:`racbf.learn.interaction`):
#: when i and j reach the point where their headings cross, when their centres come closest,
#: how close, and how fast they close in.
INTERACTION_FEATURES = ("t_conflict_i", "t_conflict_j", "t_closest", "d_closest", "closing")


@dataclass(frozen=True)
class ModelConfig:
    """Network layout (paper Sec. V-B MLP; encoder and lane features chosen on real data).

    The defaults were chosen by held-out figures on the shared real corpus (README, "Learning
    γ"): without an image encoder and with lane features, γ beat the small CNN (which barely
    left γ ≈ 0 in the time a 2-core CPU allows) and the paper's state features alone.
    :meth:`racbf.learn.config.TrainConfig.paper` is the paper's layout.

    Attributes:
        encoder: ``"none"`` (state-only MLP, the default), ``"small_cnn"`` (64 px raster) or
            ``"resnet18"`` (paper preset, use with a 224 px raster).
        feature_dim: image features (256 in the paper).
        hidden: MLP hidden layer widths.
        negative_slopes: leaky-ReLU negative slope after each hidden layer (ℓ1, ℓ2).
        pair_output: ``"projected"`` (Σγ ≥ 0 by construction) or ``"penalty"`` (paper).
        position_scale: metres per unit of the position features.
        speed_scale: m/s per unit of the speed features.
        lane_features: add :data:`LANE_FEATURES` (γ knows the lanes' directions).
        type_features: add :data:`TYPE_FEATURES` (γ knows the agents' types).
        interaction_features: add :data:`INTERACTION_FEATURES` (γ knows whether the pair
            crosses, follows or meets head on, and who reaches the conflict point first).
        gamma_bound: one of :data:`GAMMA_BOUNDS`; ``"even_share"`` clips the network's γ_k
            to ±|½(α h + L_f h)| wherever γ is used (training, held-out figures, the filter,
            the forensics and ``racbf responsibility``): no agent is asked for more than the
            pair's whole CBF budget, nor given more than all of it.
    """

    encoder: str = "none"
    feature_dim: int = 256
    hidden: tuple[int, ...] = (128, 128)
    negative_slopes: tuple[float, ...] = (0.1, 0.01)
    pair_output: str = "projected"
    position_scale: float = 10.0
    speed_scale: float = 10.0
    lane_features: bool = True
    type_features: bool = False
    interaction_features: bool = False
    gamma_bound: str = "none"

    def __post_init__(self) -> None:
        validate_finite(self)
        if self.gamma_bound not in GAMMA_BOUNDS:
            raise ValueError(f"gamma_bound must be one of {GAMMA_BOUNDS}, got {self.gamma_bound!r}")
        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder must be one of {ENCODERS}, got {self.encoder!r}")
        if self.pair_output not in PAIR_OUTPUTS:
            raise ValueError(f"pair_output must be one of {PAIR_OUTPUTS}, got {self.pair_output!r}")
        if len(self.negative_slopes) != len(self.hidden):
            raise ValueError("negative_slopes needs one slope per hidden layer")
        if self.feature_dim < 1 or any(h < 1 for h in self.hidden):
            raise ValueError("feature_dim and hidden widths must be ≥ 1")
        if self.position_scale <= 0 or self.speed_scale <= 0:
            raise ValueError("position_scale and speed_scale must be > 0")


def feature_names(config: ModelConfig) -> tuple[str, ...]:
    """Names of the feature columns a model of ``config`` takes, in order."""
    names: tuple[str, ...] = STATE_FEATURES
    if config.lane_features:
        names += LANE_FEATURES
    if config.type_features:
        names += TYPE_FEATURES
    if config.interaction_features:
        names += INTERACTION_FEATURES
    return names


def relative_features(state_i: Array, state_j: Array, config: ModelConfig) -> Array:
    """:data:`STATE_FEATURES` of j relative to i: states ``[..., 4]`` (x, y, v, θ) -> ``[..., 6]``,
    torch tensors or numpy arrays (computed by the inputs' own library, in their kind).

    Positions are divided by ``position_scale``, speeds by ``speed_scale``.
    """
    xp = namespace(state_i)
    gap = state_j[..., :2] - state_i[..., :2]
    c, s = xp.cos(state_i[..., 3]), xp.sin(state_i[..., 3])
    x = (c * gap[..., 0] + s * gap[..., 1]) / config.position_scale
    y = (-s * gap[..., 0] + c * gap[..., 1]) / config.position_scale
    dtheta = state_j[..., 3] - state_i[..., 3]
    return xp.stack(
        (
            state_i[..., 2] / config.speed_scale,
            x,
            y,
            state_j[..., 2] / config.speed_scale,
            xp.sin(dtheta),
            xp.cos(dtheta),
        ),
        -1,
    )


def namespace(value: object) -> Any:
    """The array library of ``value``: torch for a tensor, numpy otherwise."""
    if is_tensor(value):
        import torch

        return torch
    return np
