"""Who is culpable for a crash: γ and the RA-CBF constraint before first contact (Sec. V-D).

For a crash between agents a and b, over the window of ``window`` seconds before first contact,
we evaluate at every step both agents' responsibility γ(k, x), the pairwise barrier h (eq. 15)
and each agent's RA-CBF constraint (eq. 8, N = 2)

    C_k(t) = L_{g_k}h·u_k + ½(α h + L_f h) − γ(k, x),      C_k ≥ 0 means k did its share,

with the scene's fitted inputs u_k. γ says who was expected to carry the burden; C_k says who
failed to. The rule for the verdict is the larger integrated violation

    V_k = Σ_t [−C_k(t)]₊ Δt_t                               (Δt_t: time to the next sample)

with the clear-cut margin m = |V_a − V_b| / max(V_a, V_b) ∈ [0, 1]. The culpable agent is the
one with the larger V_k when m ≥ ``unclear_margin`` and max(V_a, V_b) ≥ ``min_violation``;
otherwise the verdict is ``"unclear"`` (both violated comparably, or neither noticeably).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from racbf.barrier import BarrierConfig, barrier_terms
from racbf.config import validate_finite
from racbf.constraints import VIOLATION_TOLERANCE, bounded_gamma, even_share, ra_cbf_constraint
from racbf.data.scene import Scene
from racbf.forensics.crashes import Crash
from racbf.gamma import GAMMA_BOUNDS

GammaFn = Callable[[Scene, np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""The signature of γ for a scene's pairs, ``(scene, t_idx [P], i_idx [P], j_idx [P]) -> (γ_i
[P], γ_j [P])``, for annotations: :class:`racbf.learn.annotate.SceneGamma` (the one route from
a :class:`racbf.GammaModel`) and :func:`even_split` have it."""

UNCLEAR = "unclear"


def even_split(
    scene: Scene, t_idx: np.ndarray, i_idx: np.ndarray, j_idx: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """γ ≡ 0: the even split of the burden (the paper's "Even-Sharing" baseline)."""
    zeros = np.zeros(np.asarray(t_idx).shape[0])
    return zeros, zeros.copy()


@dataclass(frozen=True)
class VerdictConfig:
    """How a crash is judged.

    Attributes:
        window: seconds before first contact that are examined (the paper shows ~3 s).
        alpha: α of α(h) = α h in eq. 8 (paper: 0.5); use the value γ was trained with.
        barrier: the barrier h (eq. 15) γ was trained with.
        unclear_margin: below this relative difference of V_a, V_b the verdict is "unclear".
        min_violation: below this largest V_k (constraint units · s) the verdict is "unclear".
        gamma_bound: how γ is bounded (:data:`racbf.gamma.GAMMA_BOUNDS`): the model's own
            (``"even_share"``: :func:`racbf.constraints.bounded_gamma`).
    """

    window: float = 3.0
    alpha: float = 0.5
    barrier: BarrierConfig = field(default_factory=BarrierConfig)
    unclear_margin: float = 0.2
    min_violation: float = 1e-3
    gamma_bound: str = "none"

    def __post_init__(self) -> None:
        validate_finite(self)
        if self.gamma_bound not in GAMMA_BOUNDS:
            raise ValueError(f"gamma_bound must be one of {GAMMA_BOUNDS}")
        if self.window <= 0 or not 0.0 <= self.unclear_margin <= 1.0 or self.min_violation < 0:
            raise ValueError("window must be > 0, unclear_margin in [0, 1], min_violation ≥ 0")


@dataclass(frozen=True)
class CrashAnalysis:
    """Both agents' side of one crash over the W steps of the window before first contact.

    Attributes:
        crash: the collision.
        agents: the two agent ids (a, b).
        steps: ``[W]`` step indices; times: ``[W]`` s relative to first contact (< 0).
        gamma: ``[W, 2]`` γ(a, x), γ(b, x).
        constraint: ``[W, 2]`` RA-CBF constraint C_a, C_b (eq. 8 with γ).
        even_split: ``[W, 2]`` the same with γ ≡ 0 (c_a, c_b).
        h: ``[W]`` barrier value.
        inputs: ``[W, 2, 2]`` (a, ω) of each agent.
        violation: (V_a, V_b) integrated violation.
        culpable: the culpable agent's id, or "unclear".
        margin: |V_a − V_b| / max(V_a, V_b) (0 when both are 0).
        reasoning: the verdict in words.
    """

    crash: Crash
    agents: tuple[str, str]
    steps: np.ndarray
    times: np.ndarray
    gamma: np.ndarray
    constraint: np.ndarray
    even_split: np.ndarray
    h: np.ndarray
    inputs: np.ndarray
    violation: tuple[float, float]
    culpable: str
    margin: float
    reasoning: str

    def to_json(self) -> dict:
        """The verdict and the per-step series as plain JSON values."""
        return {
            "scene": self.crash.scene_id,
            "agents": list(self.agents),
            "time": self.crash.time,
            "step": self.crash.step,
            "depth": self.crash.depth,
            "preexisting": self.crash.preexisting,
            "culpable": self.culpable,
            "margin": self.margin,
            "violation": dict(zip(self.agents, self.violation, strict=True)),
            "reasoning": self.reasoning,
            "gamma": {k: self.gamma[:, n].tolist() for n, k in enumerate(self.agents)},
            "constraint": {k: self.constraint[:, n].tolist() for n, k in enumerate(self.agents)},
            "series": {
                "steps": self.steps.tolist(),
                "times": self.times.tolist(),
                "h": self.h.tolist(),
                "inputs": {k: self.inputs[:, n].tolist() for n, k in enumerate(self.agents)},
            },
        }


def window_steps(scene: Scene, crash: Crash, window: float) -> np.ndarray:
    """Steps within ``window`` s before first contact where both agents are valid, ``[W]``."""
    t_c = scene.timestamps[crash.step]
    steps = np.arange(crash.step)
    inside = scene.timestamps[: crash.step] >= t_c - window - 1e-9
    both = scene.valid[crash.agent_a, : crash.step] & scene.valid[crash.agent_b, : crash.step]
    return steps[inside & both]


def hold_durations(scene: Scene, steps: np.ndarray) -> np.ndarray:
    """Δt_t: time from each step to the next sample (the input is held meanwhile), ``[W]``."""
    nxt = np.minimum(steps + 1, scene.num_steps - 1)
    dt = scene.timestamps[nxt] - scene.timestamps[steps]
    return np.where(nxt > steps, dt, scene.dt)


def constraint_series(
    scene: Scene,
    crash: Crash,
    steps: np.ndarray,
    gamma_a: np.ndarray,
    gamma_b: np.ndarray,
    config: VerdictConfig,
) -> dict[str, np.ndarray]:
    """h ``[W]``, γ in force ``[W, 2]`` (bounded by the even share where ``config`` says so)
    and the RA-CBF constraints ``[W, 2]`` with γ and with γ ≡ 0 (eq. 8)."""
    a, b = crash.agent_a, crash.agent_b
    t = np.asarray(steps, dtype=np.int64)

    def rows(values: np.ndarray, agent: int) -> torch.Tensor:
        """``values[agent, t]`` as a float64 tensor (a copy: a loaded scene is read-only)."""
        return torch.from_numpy(np.array(values[agent, t], dtype=np.float64))

    def extent(agent: int) -> torch.Tensor:
        box = np.array(scene.extents[agent], dtype=np.float64)
        return torch.from_numpy(box).expand(len(t), 2)

    terms = barrier_terms(
        rows(scene.states, a), rows(scene.states, b), extent(a), extent(b), config.barrier
    )
    u_a, u_b = rows(scene.inputs, a), rows(scene.inputs, b)
    g_a, g_b = (torch.as_tensor(g, dtype=torch.float64) for g in (gamma_a, gamma_b))
    if config.gamma_bound == "even_share":
        share = even_share(terms, config.alpha)
        g_a, g_b = bounded_gamma(g_a, share), bounded_gamma(g_b, share)
    with_gamma = torch.stack(
        (
            ra_cbf_constraint(terms, u_a, g_a, config.alpha),
            ra_cbf_constraint(terms.swapped(), u_b, g_b, config.alpha),
        ),
        -1,
    )
    even = torch.stack(
        (
            ra_cbf_constraint(terms, u_a, 0.0, config.alpha),
            ra_cbf_constraint(terms.swapped(), u_b, 0.0, config.alpha),
        ),
        -1,
    )
    return {
        "h": terms.h.numpy(),
        "gamma": torch.stack((g_a, g_b), -1).numpy(),
        "constraint": with_gamma.numpy(),
        "even_split": even.numpy(),
    }


def decide(
    violation: tuple[float, float], agents: tuple[str, str], config: VerdictConfig
) -> tuple[str, float]:
    """(culpable id or "unclear", margin) from (V_a, V_b) by the module's rule."""
    largest = max(violation)
    margin = abs(violation[0] - violation[1]) / largest if largest > 0 else 0.0
    if largest < config.min_violation or margin < config.unclear_margin:
        return UNCLEAR, margin
    return agents[int(violation[1] > violation[0])], margin


def analyze_crash(
    scene: Scene,
    crash: Crash,
    gamma_fn: GammaFn,
    config: VerdictConfig = VerdictConfig(),
) -> CrashAnalysis:
    """γ, constraint values, inputs and the verdict for ``crash`` (see the module docstring).

    ``gamma_fn(scene, t_idx, i_idx, j_idx) -> (γ_i, γ_j)``, each ``[P]``: the γ of the scene's
    pairs, a :class:`racbf.learn.annotate.SceneGamma` of a :class:`racbf.GammaModel` or
    :func:`even_split`.
    """
    a, b = crash.agent_a, crash.agent_b
    agents = (scene.agent_ids[a], scene.agent_ids[b])
    steps = window_steps(scene, crash, config.window)
    n = len(steps)
    if n:
        gamma_a, gamma_b = gamma_fn(scene, steps, np.full(n, a), np.full(n, b))
        gamma = np.stack((np.asarray(gamma_a, float), np.asarray(gamma_b, float)), -1)
        series = constraint_series(scene, crash, steps, gamma[:, 0], gamma[:, 1], config)
        gamma = series["gamma"]
    else:
        gamma = np.zeros((0, 2))
        series = {"h": np.zeros(0), "constraint": np.zeros((0, 2)), "even_split": np.zeros((0, 2))}
    weights = hold_durations(scene, steps) if n else np.zeros(0)
    violation = (0.0, 0.0)
    if n:
        totals = (np.clip(-series["constraint"], 0, None) * weights[:, None]).sum(0)  # [2]
        violation = (float(totals[0]), float(totals[1]))
    culpable, margin = decide(violation, agents, config)
    analysis = CrashAnalysis(
        crash=crash,
        agents=agents,
        steps=steps,
        times=scene.timestamps[steps] - scene.timestamps[crash.step],
        gamma=gamma,
        constraint=series["constraint"],
        even_split=series["even_split"],
        h=series["h"],
        inputs=np.stack((scene.inputs[a, steps], scene.inputs[b, steps]), 1),
        violation=violation,
        culpable=culpable,
        margin=margin,
        reasoning="",
    )
    return replace(analysis, reasoning=explain(analysis, config))


def explain(analysis: CrashAnalysis, config: VerdictConfig) -> str:
    """The verdict in words, in the manner of the paper's Sec. V-D."""
    (a, b), n = analysis.agents, len(analysis.steps)
    if n == 0:
        why = (
            " (their boxes already overlapped when both were first observed: a track "
            "artefact or a spawn overlap)"
            if analysis.crash.preexisting
            else ""
        )
        return (
            f"{a} and {b} were not both observed in the {config.window:g} s before first "
            f"contact{why}, so there is nothing to judge: unclear."
        )
    span = float(-analysis.times[0])
    bad = (analysis.constraint < -VIOLATION_TOLERANCE).sum(0)
    v_a, v_b = analysis.violation
    share = _burden(analysis)
    means = (
        f"mean γ: {a} {analysis.gamma[:, 0].mean():+.2f}, {b} {analysis.gamma[:, 1].mean():+.2f}"
    )
    parts = [
        f"{share[1]} ({means}, over the {span:.1f} s before first contact).",
        (
            f"{a} violated its RA-CBF constraint at {bad[0]} of {n} steps (integrated violation "
            f"{v_a:.3f}), {b} at {bad[1]} (integrated violation {v_b:.3f})."
        ),
    ]
    culprit = analysis.culpable
    if culprit == UNCLEAR:
        why = (
            "neither violated its constraint noticeably"
            if max(v_a, v_b) < config.min_violation
            else f"their violations are comparable (margin {analysis.margin:.2f} < "
            f"{config.unclear_margin:g})"
        )
        parts.append(f"The verdict is unclear: {why}.")
    else:
        other = b if culprit == a else a
        parts.append(f"We interpret that {culprit} is culpable (margin {analysis.margin:.2f}).")
        if share[0] == other:
            parts.append(
                f"Although γ put more of the burden on {other}, {culprit}'s violations "
                f"were the larger, so {culprit} is ultimately culpable."
            )
    return " ".join(parts)


def _burden(analysis: CrashAnalysis, tol: float = 1e-6) -> tuple[str | None, str]:
    """(who γ gave the greater share to, or None; that in words)."""
    (a, b) = analysis.agents
    diff = analysis.gamma[:, 1] - analysis.gamma[:, 0]
    frac = {a: float(np.mean(diff < -tol)), b: float(np.mean(diff > tol))}
    if max(frac.values()) == 0.0:
        return None, "γ split the burden evenly"
    share = max(frac, key=frac.__getitem__)
    return share, (
        f"For {100 * frac[share]:.0f}% of the window γ({share}) was the larger, so "
        f"{share} was expected to take the greater share of the responsibility"
    )
