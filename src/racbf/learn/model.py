"""The responsibility allocation network γ(i, x) of the paper (Sec. V-B, "Learning Model").

Agent i's semantic raster goes through an image encoder (ResNet-18 in the paper, randomly
initialised; a small CNN or no image at all as ablations) to ``feature_dim`` features, which are
concatenated with the relative vehicle states (:data:`STATE_FEATURES`) and mapped by an MLP with
hidden layers (128, 128) and leaky ReLUs of negative slopes (ℓ1, ℓ2) = (0.1, 0.01) to a scalar
score s(i, x). One network scores both agents of a pair, each from its own perspective.

The encoder runs once per (agent, step) raster and its features are shared by all pairs of that
agent at that step: :meth:`GammaNet.forward` takes the unique rasters plus, for each pair, the
index of agent i's and agent j's raster.

Σγ ≥ 0 (Definition 2, eq. 7) is what makes Theorem 1 hold. Two pair outputs are offered:

* ``"penalty"`` (the paper): γ = s; the loss penalises Σγ < 0 with weight λ2.
* ``"projected"``: (γ_i, γ_j) = (s_i − m, s_j − m) with m = min(0, (s_i + s_j)/2), the Euclidean
  projection of (s_i, s_j) onto the half-plane γ_i + γ_j ≥ 0. Then γ_i + γ_j = max(0, s_i + s_j)
  ≥ 0 for every input, by construction; γ_i − γ_j = s_i − s_j is unchanged. Where s_i + s_j < 0
  the projection passes no gradient to s_i + s_j, so training keeps the λ2 penalty on the raw
  scores (:func:`racbf.learn.loss.responsibility_loss`, ``penalised_sum``) to steer them back.

With type features, γ is learned only for the agent-type pairs training had enough of: the
``[4, 4]`` table ``type_pairs`` (rows and columns :data:`TYPE_GROUPS`; 1 learned, 0 not) gates
both agents' γ, so a pair of a type pair the data did not support gets the even split γ ≡ 0
(:func:`racbf.learn.train.type_pair_table`; Σγ = 0 ≥ 0 still holds). It is part of the
weights, saved with them and exported with them.
"""

from __future__ import annotations

import torch
from torch import nn

from racbf.learn.spec import (  # the layout and feature columns need no torch: racbf.learn.spec
    ENCODERS,
    INTERACTION_FEATURES,
    LANE_FEATURES,
    PAIR_OUTPUTS,
    STATE_FEATURES,
    TYPE_CLASSES,
    TYPE_FEATURES,
    TYPE_GROUPS,
    ModelConfig,
    feature_names,
    relative_features,
)

__all__ = [
    "ENCODERS",
    "INTERACTION_FEATURES",
    "LANE_FEATURES",
    "PAIR_OUTPUTS",
    "STATE_FEATURES",
    "TYPE_CLASSES",
    "TYPE_FEATURES",
    "TYPE_GROUPS",
    "GammaNet",
    "ModelConfig",
    "feature_names",
    "mlp_head",
    "project_pair",
    "relative_features",
    "resnet18_encoder",
    "small_cnn_encoder",
]


def resnet18_encoder(in_channels: int, feature_dim: int) -> nn.Module:
    """torchvision ResNet-18 (random init, no download), ``[N, C, H, W] -> [N, feature_dim]``."""
    from torchvision.models import resnet18

    net = resnet18(weights=None, num_classes=feature_dim)  # fc: 512 -> feature_dim
    net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
    return net


def small_cnn_encoder(in_channels: int, feature_dim: int) -> nn.Module:
    """Four stride-2 conv layers + global average pool, ``[N, C, H, W] -> [N, feature_dim]``."""
    widths = (16, 32, 64, 64)
    layers: list[nn.Module] = []
    prev = in_channels
    for k, width in enumerate(widths):
        layers += [
            nn.Conv2d(prev, width, 5 if k == 0 else 3, stride=2, padding=2 if k == 0 else 1),
            nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
        ]
        prev = width
    layers += [nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(prev, feature_dim)]
    return nn.Sequential(*layers)


def mlp_head(in_dim: int, config: ModelConfig) -> nn.Sequential:
    """MLP ``[N, in_dim] -> [N]`` with leaky ReLUs of slopes ``config.negative_slopes``."""
    layers: list[nn.Module] = []
    prev = in_dim
    for width, slope in zip(config.hidden, config.negative_slopes, strict=True):
        layers += [nn.Linear(prev, width), nn.LeakyReLU(slope)]
        prev = width
    layers += [nn.Linear(prev, 1), nn.Flatten(0)]
    return nn.Sequential(*layers)


def project_pair(s_i: torch.Tensor, s_j: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Projection of scores ``[P]`` onto γ_i + γ_j ≥ 0: (s_i − m, s_j − m), m = min(0, mean).

    Where s_i + s_j < 0 this is (d, −d) with d = (s_i − s_j)/2, written so that the sum is
    exactly 0 in floating point rather than a rounding error below it.
    """
    below = s_i + s_j < 0
    half_gap = (s_i - s_j) / 2
    return torch.where(below, half_gap, s_i), torch.where(below, -half_gap, s_j)


class GammaNet(nn.Module):
    """γ(i, x) for pairs; ``in_channels`` raster channels (ignored for ``encoder="none"``)."""

    def __init__(self, config: ModelConfig, in_channels: int):
        super().__init__()
        self.config = config
        builders = {"resnet18": resnet18_encoder, "small_cnn": small_cnn_encoder}
        self.encoder = (
            builders[config.encoder](in_channels, config.feature_dim)
            if config.encoder in builders
            else None
        )
        image_dim = 0 if self.encoder is None else config.feature_dim
        names = feature_names(config)
        self.head = mlp_head(image_dim + len(names), config)
        self._type_column = names.index(TYPE_FEATURES[0]) if config.type_features else -1
        groups = len(TYPE_GROUPS)  # every type pair learned until training says otherwise
        self.type_pairs: torch.Tensor | None
        self.register_buffer(
            "type_pairs", torch.ones(groups, groups) if config.type_features else None
        )

    def upgrade_state(self, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``state`` with the tensors that weights saved before they existed lack: a type
        model's ``type_pairs`` (every type pair learned, as such a model computed)."""
        if self.type_pairs is not None and "type_pairs" not in state:
            state = {**state, "type_pairs": torch.ones_like(self.type_pairs)}
        return state

    @property
    def uses_rasters(self) -> bool:
        return self.encoder is not None

    def scores(
        self, rasters: torch.Tensor | None, raster_idx: torch.Tensor, features: torch.Tensor
    ) -> torch.Tensor:
        """s(i, x) for ``[P]`` perspectives: ``rasters [K, C, H, W]`` (unique agent-steps, or
        None without encoder), ``raster_idx [P]`` into them, ``features [P, F]`` (F = ``len(feature_names(config))``) -> ``[P]``."""
        if self.encoder is None:
            return self.head(features)
        encoded = self.encoder(rasters)  # once per unique (agent, step)
        return self.head(torch.cat((encoded[raster_idx], features), dim=-1))

    def pair_scores(
        self,
        rasters: torch.Tensor | None,
        raster_i: torch.Tensor,
        raster_j: torch.Tensor,
        features_i: torch.Tensor,
        features_j: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw scores (s_i, s_j) ``[P]`` each, for pairs seen from i (``raster_i``,
        ``features_i [P, F]``) and from j; one encoder pass over ``rasters`` serves both."""
        n = features_i.shape[0]
        s = self.scores(
            rasters, torch.cat((raster_i, raster_j)), torch.cat((features_i, features_j))
        )
        return s[:n], s[n:]

    def allocate(self, s_i: torch.Tensor, s_j: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Scores -> (γ_i, γ_j) by the configured pair output."""
        if self.config.pair_output == "projected":
            return project_pair(s_i, s_j)
        return s_i, s_j

    def gate(
        self, gamma_i: torch.Tensor, gamma_j: torch.Tensor, features_i: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(γ_i, γ_j) ``[P]`` times ``type_pairs`` of each pair's types, read from the type
        columns of ``features_i [P, F]`` (unchanged without type features)."""
        if self.type_pairs is None:
            return gamma_i, gamma_j
        k, n = self._type_column, len(TYPE_CLASSES)
        own, other = features_i[:, k : k + n], features_i[:, k + n : k + 2 * n]
        group_i = torch.cat((own, 1 - own.sum(-1, keepdim=True)), -1)  # [P, 4] one-hot
        group_j = torch.cat((other, 1 - other.sum(-1, keepdim=True)), -1)
        learned = ((group_i @ self.type_pairs.to(group_i.dtype)) * group_j).sum(-1)
        return gamma_i * learned.to(gamma_i.dtype), gamma_j * learned.to(gamma_j.dtype)

    def forward(
        self,
        rasters: torch.Tensor | None,
        raster_i: torch.Tensor,
        raster_j: torch.Tensor,
        features_i: torch.Tensor,
        features_j: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(γ_i, γ_j) ``[P]`` each (arguments as in :meth:`pair_scores`)."""
        scores = self.pair_scores(rasters, raster_i, raster_j, features_i, features_j)
        return self.gate(*self.allocate(*scores), features_i)
