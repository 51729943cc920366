"""Can γ be recovered from demonstrations? Synthetic demonstrators with a known γ* (Sec. IV).

Two cars in the same or a neighbouring lane, at random gaps, speeds and world poses; each solves
the RA-CBF QP of eq. 9 with Q = ‖u − u_des‖² (:func:`racbf.control.qp.solve_filter_qp`,
input box 𝒰, slack) for a random desired input, under the known allocation

    γ*(i, x) = g0 + A tanh(d_i / ℓ),   d_i = ½ (x_j^i − x_i^j),

where x_j^i is j's forward offset in i's frame: the car behind (d_i > 0: j is ahead of i) carries
more responsibility. d_j = −d_i, so γ*_i + γ*_j = 2 g0 ≥ 0 (Definition 2) holds exactly.

Every step of a demonstration scene is an independent snapshot (states do not follow from the
previous step), so the data cover the configurations evenly; the scene's ``inputs`` are the QP
solutions, so c_k computed from them by :mod:`racbf.learn.dataset` is exactly the demonstrator's
constraint value. Recovery is judged where a constraint was active (c_k = γ*_k): the sign of
γ_i − γ_j against γ*_i − γ*_j, and correlations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from racbf.barrier import BarrierConfig, barrier_terms
from racbf.constraints import InputBounds, ra_cbf_offset
from racbf.data.scene import Scene

DEFAULT_BOUNDS = InputBounds()


@dataclass(frozen=True)
class DemoConfig:
    """Synthetic demonstrations.

    Attributes:
        scenes, steps: number of scenes and of snapshots per scene (one pair each).
        seed: random seed.
        speed: range of speeds, m/s.   gap: range of |forward gap| between centres, m.
        lane_width: lateral offset of the neighbouring lane, m; same_lane: share of same-lane pairs.
        lateral_noise, heading_noise: standard deviations, m and rad.
        accel_des, yaw_rate_des: ranges of the desired inputs.
        g0, amplitude, length: γ* = g0 + A tanh(d / ℓ).
        extent: (length, width) of both cars, m.
        alpha: α of eq. 8.
    """

    scenes: int = 4
    steps: int = 500
    seed: int = 0
    speed: tuple[float, float] = (2.0, 15.0)
    gap: tuple[float, float] = (5.0, 25.0)
    lane_width: float = 3.5
    same_lane: float = 0.7
    lateral_noise: float = 0.3
    heading_noise: float = 0.05
    accel_des: tuple[float, float] = (-2.0, 4.0)
    yaw_rate_des: tuple[float, float] = (-0.2, 0.2)
    g0: float = 0.1
    amplitude: float = 0.5
    length: float = 5.0
    extent: tuple[float, float] = (4.5, 1.9)
    alpha: float = 0.5


def forward_offset(state_i: torch.Tensor, state_j: torch.Tensor) -> torch.Tensor:
    """x_j^i: j's position along i's heading, ``[..., 4] x2 -> [...]``."""
    gap = state_j[..., :2] - state_i[..., :2]
    return torch.cos(state_i[..., 3]) * gap[..., 0] + torch.sin(state_i[..., 3]) * gap[..., 1]


def true_gamma(
    state_i: torch.Tensor, state_j: torch.Tensor, config: DemoConfig = DemoConfig()
) -> torch.Tensor:
    """γ*(i, x) of the module docstring, ``[...]``; swap the arguments for γ*(j, x)."""
    d = 0.5 * (forward_offset(state_i, state_j) - forward_offset(state_j, state_i))
    return config.g0 + config.amplitude * torch.tanh(d / config.length)


def _snapshots(
    rng: np.random.Generator, n: int, config: DemoConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Random pair states ``[n, 4]`` x2 in random world poses."""
    lo, hi = config.speed
    v = rng.uniform(lo, hi, (2, n))
    gap = rng.uniform(*config.gap, n) * rng.choice([-1.0, 1.0], n)
    lane = np.where(
        rng.random(n) < config.same_lane, 0.0, rng.choice([-1.0, 1.0], n) * config.lane_width
    )
    lateral = lane + rng.normal(0.0, config.lateral_noise, n)
    heading = rng.normal(0.0, config.heading_noise, (2, n))
    rot = rng.uniform(-np.pi, np.pi, n)
    origin = rng.uniform(-100.0, 100.0, (n, 2))
    local = [np.zeros((n, 2)), np.stack([gap, lateral], -1)]
    c, s = np.cos(rot), np.sin(rot)
    states = []
    for k in range(2):
        xy = origin + np.stack(
            [c * local[k][:, 0] - s * local[k][:, 1], s * local[k][:, 0] + c * local[k][:, 1]], -1
        )
        states.append(np.concatenate([xy, v[k][:, None], (rot + heading[k])[:, None]], -1))
    return states[0], states[1]


def demonstrate(
    state_i: torch.Tensor,
    state_j: torch.Tensor,
    u_des: torch.Tensor,
    extent: torch.Tensor,
    config: DemoConfig,
    bounds: InputBounds = DEFAULT_BOUNDS,
) -> torch.Tensor:
    """Agent i's RA-CBF QP input (eq. 9) under γ*: states ``[n, 4]``, ``u_des [n, 2]`` ->
    ``[n, 2]``."""
    from racbf.control.qp import solve_filter_qp

    terms = barrier_terms(state_i, state_j, extent, extent, BarrierConfig())
    offset = ra_cbf_offset(terms, true_gamma(state_i, state_j, config), config.alpha)
    u = solve_filter_qp(u_des, terms.lg_i_h[:, None, :], offset[:, None], bounds=bounds).u
    assert isinstance(u, torch.Tensor)  # the solution comes in u_des's kind
    return u


def demonstration_scenes(config: DemoConfig = DemoConfig()) -> list[Scene]:
    """``config.scenes`` two-car scenes of ``config.steps`` independent QP demonstrations."""
    rng = np.random.default_rng(config.seed)
    extent = torch.tensor(config.extent, dtype=torch.float64).expand(config.steps, 2)
    scenes = []
    for k in range(config.scenes):
        x_i, x_j = (torch.as_tensor(x) for x in _snapshots(rng, config.steps, config))
        u_des = [
            torch.as_tensor(
                np.stack(
                    [
                        rng.uniform(*config.accel_des, config.steps),
                        rng.uniform(*config.yaw_rate_des, config.steps),
                    ],
                    -1,
                )
            )
            for _ in range(2)
        ]
        u_i = demonstrate(x_i, x_j, u_des[0], extent, config)
        u_j = demonstrate(x_j, x_i, u_des[1], extent, config)
        scenes.append(
            Scene(
                scene_id=f"demo-{config.seed}-{k}",
                dt=0.1,
                timestamps=np.arange(config.steps) * 0.1,
                agent_ids=["0", "1"],
                agent_types=["vehicle", "vehicle"],
                extents=np.tile(config.extent, (2, 1)),
                states=torch.stack([x_i, x_j]).numpy(),
                inputs=torch.stack([u_i, u_j]).numpy(),
                valid=np.ones((2, config.steps), dtype=bool),
            )
        )
    return scenes


@dataclass(frozen=True)
class Recovery:
    """How well learned γ matches γ* (pairs with at least one active constraint).

    Attributes:
        sign_agreement: share of those pairs with sign(γ_i − γ_j) = sign(γ*_i − γ*_j).
        sign_agreement_both: the same over pairs where both constraints were active.
        difference_correlation: Pearson r of γ_i − γ_j with γ*_i − γ*_j over those pairs.
        gamma_correlation: Pearson r of γ_k with γ*_k over active agent-constraints.
        mean_abs_error: mean |γ_k − γ*_k| over active agent-constraints.
        pairs, pairs_both, active: counts (pairs with ≥ 1 / 2 active, active constraints).
    """

    sign_agreement: float
    sign_agreement_both: float
    difference_correlation: float
    gamma_correlation: float
    mean_abs_error: float
    pairs: int
    pairs_both: int
    active: int


def _pearson(a: torch.Tensor, b: torch.Tensor) -> float:
    if a.numel() < 2:
        return float("nan")
    return float(torch.corrcoef(torch.stack([a, b]))[0, 1])


def recovery(
    gamma: tuple[torch.Tensor, torch.Tensor],
    star: tuple[torch.Tensor, torch.Tensor],
    active: tuple[torch.Tensor, torch.Tensor],
) -> Recovery:
    """:class:`Recovery` from (γ_i, γ_j), (γ*_i, γ*_j) and active flags, each ``[P]``."""
    diff, diff_star = gamma[0] - gamma[1], star[0] - star[1]
    any_active, both = active[0] | active[1], active[0] & active[1]
    agree = torch.sign(diff) == torch.sign(diff_star)
    g = torch.cat(gamma)[torch.cat(active)].double()
    g_star = torch.cat(star)[torch.cat(active)].double()
    return Recovery(
        sign_agreement=float(agree[any_active].double().mean()),
        sign_agreement_both=float(agree[both].double().mean()),
        difference_correlation=_pearson(diff[any_active].double(), diff_star[any_active].double()),
        gamma_correlation=_pearson(g, g_star),
        mean_abs_error=float((g - g_star).abs().mean()),
        pairs=int(any_active.sum()),
        pairs_both=int(both.sum()),
        active=int(g.numel()),
    )


def active_constraints(
    scene: Scene, rows: np.ndarray, config: DemoConfig, tolerance: float = 1e-4
) -> tuple[torch.Tensor, ...]:
    """(γ*_i, γ*_j, active_i, active_j) ``[P]`` for pair rows (i, j, t) of a demonstration
    scene; active: the demonstrator's constraint c_k − γ*_k is 0 within ``tolerance``."""
    from racbf.learn.dataset import scene_samples
    from racbf.learn.model import ModelConfig

    rows = np.asarray(rows, dtype=np.int64).reshape(-1, 3)
    states = torch.as_tensor(scene.states, dtype=torch.float64)
    x_i, x_j = states[rows[:, 0], rows[:, 2]], states[rows[:, 1], rows[:, 2]]
    star_i, star_j = true_gamma(x_i, x_j, config), true_gamma(x_j, x_i, config)
    samples = scene_samples(scene, 0, rows, ModelConfig(), alpha=config.alpha, dtype=torch.float64)
    return (
        star_i,
        star_j,
        (samples.c_i - star_i).abs() < tolerance,
        (samples.c_j - star_j).abs() < tolerance,
    )


def evaluate_recovery(predictor, scenes: list[Scene], config: DemoConfig) -> Recovery:
    """:class:`Recovery` of a trained :class:`racbf.learn.annotate.SceneGamma` on every
    pair of ``scenes`` (demonstrations made with ``config``)."""
    from racbf.data.pairs import pairs

    parts = []
    for scene in scenes:
        rows = pairs(scene)
        gamma = map(torch.from_numpy, predictor(scene, rows[:, 2], rows[:, 0], rows[:, 1]))
        parts.append((*gamma, *active_constraints(scene, rows, config)))
    g_i, g_j, s_i, s_j, a_i, a_j = (torch.cat(column) for column in zip(*parts, strict=True))
    return recovery((g_i, g_j), (s_i, s_j), (a_i, a_j))
