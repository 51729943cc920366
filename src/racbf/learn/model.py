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
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from racbf.config import validate_finite

ENCODERS = ("resnet18", "small_cnn", "none")
PAIR_OUTPUTS = ("projected", "penalty")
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

    def __post_init__(self) -> None:
        validate_finite(self)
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


def relative_features(
    state_i: torch.Tensor, state_j: torch.Tensor, config: ModelConfig
) -> torch.Tensor:
    """:data:`STATE_FEATURES` of j relative to i: states ``[..., 4]`` (x, y, v, θ) -> ``[..., 6]``.

    Positions are divided by ``position_scale``, speeds by ``speed_scale``.
    """
    gap = state_j[..., :2] - state_i[..., :2]
    c, s = torch.cos(state_i[..., 3]), torch.sin(state_i[..., 3])
    x = (c * gap[..., 0] + s * gap[..., 1]) / config.position_scale
    y = (-s * gap[..., 0] + c * gap[..., 1]) / config.position_scale
    dtheta = state_j[..., 3] - state_i[..., 3]
    return torch.stack(
        (
            state_i[..., 2] / config.speed_scale,
            x,
            y,
            state_j[..., 2] / config.speed_scale,
            torch.sin(dtheta),
            torch.cos(dtheta),
        ),
        dim=-1,
    )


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
        self.head = mlp_head(image_dim + len(feature_names(config)), config)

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

    def forward(
        self,
        rasters: torch.Tensor | None,
        raster_i: torch.Tensor,
        raster_j: torch.Tensor,
        features_i: torch.Tensor,
        features_j: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(γ_i, γ_j) ``[P]`` each (arguments as in :meth:`pair_scores`)."""
        return self.allocate(*self.pair_scores(rasters, raster_i, raster_j, features_i, features_j))
