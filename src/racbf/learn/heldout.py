"""Held-out figures of a learned γ, per group of samples (source, agent-type pair, overall).

For the pair samples of a group (each two agent-constraints, one per view):

* ``violation``: shares of agent-constraints < 0 with the learned γ (eq. 8), the even split
  (γ ≡ 0) and the worst case (eq. 6), Table 1 row 1; ``learned_over_even`` their ratio;
* ``sum_gamma_negative``: share of pairs with γ_i + γ_j < 0 (Definition 2 asks Σγ ≥ 0);
* ``car_following``: over the samples where one agent follows the other
  (:func:`following_roles`), the share where the follower's γ exceeds the leader's (the paper's
  Fig. 3: the follower carries more responsibility);
* ``crossing``: over the samples whose paths cross ahead of both agents (:func:`crossing_roles`),
  the share where the agent that reaches the conflict point later has the larger γ, beside the
  data's own ordering: the share where its constraint value c is the larger.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from racbf.learn.interaction import arrival_times
from racbf.learn.loss import violation_counts
from racbf.learn.model import ModelConfig

#: car following: headings within this many degrees (same lane direction) ...
FOLLOW_HEADING_DEG = 20.0
#: ... the leader ahead of the follower by at most this many metres along its heading ...
FOLLOW_AHEAD_M = 30.0
#: ... within this many metres of its centre line, and the follower moving faster than this.
FOLLOW_LATERAL_M = 2.0
FOLLOW_MIN_SPEED = 1.0
#: crossing: heading difference within these degrees (neither following nor oncoming) ...
CROSS_HEADING_DEG = (30.0, 150.0)
#: ... both agents moving faster than this, m/s (a walking pedestrian is ≈ 1.4 m/s) ...
CROSS_MIN_SPEED = 0.5
#: ... and both reaching the point where their paths cross within this many seconds.
CROSS_HORIZON_S = 5.0


def following_roles(
    features_i: torch.Tensor, features_j: torch.Tensor, model: ModelConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """(car following ``[P]`` bool, i is the follower ``[P]`` bool) from the relative-state
    features of both views ``[P, ≥6]`` (:func:`racbf.learn.model.relative_features`, scaled by
    ``model``'s position and speed scales).

    Car following: heading difference ≤ :data:`FOLLOW_HEADING_DEG`, the other agent ahead by
    (0, :data:`FOLLOW_AHEAD_M`] along the follower's heading and within
    :data:`FOLLOW_LATERAL_M` laterally, and the follower moving (> :data:`FOLLOW_MIN_SPEED`).
    """
    aligned = features_i[:, 5] >= float(np.cos(np.deg2rad(FOLLOW_HEADING_DEG)))

    def follows(seen: torch.Tensor) -> torch.Tensor:  # the other agent is ahead in my lane
        ahead = seen[:, 1] * model.position_scale
        lateral = seen[:, 2] * model.position_scale
        speed = seen[:, 0] * model.speed_scale
        return (
            (ahead > 0)
            & (ahead <= FOLLOW_AHEAD_M)
            & (lateral.abs() <= FOLLOW_LATERAL_M)
            & (speed > FOLLOW_MIN_SPEED)
        )

    i_follows, j_follows = follows(features_i), follows(features_j)
    return aligned & (i_follows | j_follows), i_follows


def crossing_roles(
    features_i: torch.Tensor, features_j: torch.Tensor, model: ModelConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """(crossing ``[P]`` bool, i reaches the conflict point later ``[P]`` bool) from the
    relative-state features ``[P, ≥6]`` of both views (as :func:`following_roles`).

    The conflict point is where the straight lines along both headings meet
    (:func:`racbf.learn.interaction.arrival_times`). A crossing: Δθ within :data:`CROSS_HEADING_DEG`, both agents
    faster than :data:`CROSS_MIN_SPEED`, s_i, s_j > 0, and both arrival times t_k = s_k / v_k
    at most :data:`CROSS_HORIZON_S`. The later agent is the one with the larger t_k.
    """
    del features_j  # the geometry is in i's view; j's view is the same pair mirrored
    v_i = features_i[:, 0].double() * model.speed_scale
    v_j = features_i[:, 3].double() * model.speed_scale
    cos = features_i[:, 5].double()
    lo, hi = (float(np.cos(np.deg2rad(d))) for d in CROSS_HEADING_DEG)
    angled = (cos <= lo) & (cos >= hi)
    moving = (v_i > CROSS_MIN_SPEED) & (v_j > CROSS_MIN_SPEED)
    t_i, t_j, ahead = arrival_times(features_i, model)
    ahead = ahead & (t_i <= CROSS_HORIZON_S) & (t_j <= CROSS_HORIZON_S)
    return angled & moving & ahead & (t_i != t_j), t_i > t_j


def group_counts(
    gamma_i: torch.Tensor,
    gamma_j: torch.Tensor,
    c_i: torch.Tensor,
    c_j: torch.Tensor,
    worst_i: torch.Tensor,
    worst_j: torch.Tensor,
    following: torch.Tensor,
    i_follows: torch.Tensor,
    crossing: torch.Tensor | None = None,
    i_later: torch.Tensor | None = None,
) -> dict[str, int]:
    """The counts behind :func:`group_figures` of one group of ``[P]`` samples (the crossing
    counts only with ``crossing`` and ``i_later``, :func:`crossing_roles`); the counts of two
    groups add up to those of their union (:func:`add_counts`)."""
    counts = {
        k: int(v) for k, v in violation_counts(gamma_i, gamma_j, c_i, c_j, worst_i, worst_j).items()
    }
    g_follow = torch.where(i_follows, gamma_i, gamma_j)[following]
    g_lead = torch.where(i_follows, gamma_j, gamma_i)[following]
    counts["pairs"] = int(gamma_i.shape[0])
    counts["following"] = int(following.sum())
    counts["follower_more"] = int((g_follow > g_lead).sum())
    if crossing is not None and i_later is not None:

        def later_more(a: torch.Tensor, b: torch.Tensor) -> int:
            later = torch.where(i_later, a, b)[crossing]
            earlier = torch.where(i_later, b, a)[crossing]
            return int((later > earlier).sum())

        counts["crossing"] = int(crossing.sum())
        counts["crossing_later_more"] = later_more(gamma_i, gamma_j)
        counts["crossing_data_later_more"] = later_more(c_i, c_j)
    return counts


def add_counts(total: dict[str, int], counts: dict[str, int]) -> dict[str, int]:
    """``total`` with ``counts`` added (in place), for streamed groups."""
    for k, v in counts.items():
        total[k] = total.get(k, 0) + v
    return total


def figures_of_counts(counts: dict[str, int]) -> dict:
    """The figures of the module docstring from :func:`group_counts`."""
    n = max(counts["constraints"], 1)
    rates = {k: counts[k] / n for k in ("learned", "even_split", "worst_case")}
    samples = counts["following"]
    out = {
        "pairs": counts["pairs"],
        "constraints": counts["constraints"],
        "violation": rates,
        "learned_over_even": rates["learned"] / rates["even_split"]
        if rates["even_split"] > 0
        else None,
        "sum_gamma_negative": counts["sum_negative"] / max(counts["pairs"], 1),
        "car_following": {
            "samples": samples,
            "follower_more": counts["follower_more"] / samples if samples else None,
        },
    }
    if "crossing" in counts:  # over the crossing samples: the later agent's γ and c the larger
        crossing = counts["crossing"]
        out["crossing"] = {
            "samples": crossing,
            "later_more": counts["crossing_later_more"] / crossing if crossing else None,
            "data_later_more": counts["crossing_data_later_more"] / crossing if crossing else None,
        }
    return out


def group_figures(
    gamma_i: torch.Tensor,
    gamma_j: torch.Tensor,
    c_i: torch.Tensor,
    c_j: torch.Tensor,
    worst_i: torch.Tensor,
    worst_j: torch.Tensor,
    following: torch.Tensor,
    i_follows: torch.Tensor,
    crossing: torch.Tensor | None = None,
    i_later: torch.Tensor | None = None,
) -> dict:
    """The figures of the module docstring for one group of ``[P]`` samples (``crossing``
    only with ``crossing`` and ``i_later``, :func:`crossing_roles`)."""
    return figures_of_counts(
        group_counts(
            gamma_i, gamma_j, c_i, c_j, worst_i, worst_j, following, i_follows, crossing, i_later
        )
    )


def grouped_figures(
    labels: Sequence[str],
    gamma_i: torch.Tensor,
    gamma_j: torch.Tensor,
    c_i: torch.Tensor,
    c_j: torch.Tensor,
    worst_i: torch.Tensor,
    worst_j: torch.Tensor,
    following: torch.Tensor,
    i_follows: torch.Tensor,
    crossing: torch.Tensor | None = None,
    i_later: torch.Tensor | None = None,
) -> dict[str, dict]:
    """:func:`group_figures` of the samples of each label (``labels`` ``[P]``), sorted."""
    array = np.asarray(labels, dtype=str)
    out = {}
    for label in sorted(set(array.tolist())):
        k = torch.as_tensor(np.flatnonzero(array == label))
        out[label] = group_figures(
            gamma_i[k],
            gamma_j[k],
            c_i[k],
            c_j[k],
            worst_i[k],
            worst_j[k],
            following[k],
            i_follows[k],
            None if crossing is None else crossing[k],
            None if i_later is None else i_later[k],
        )
    return out


def type_pair(type_i: str, type_j: str) -> str:
    """The unordered agent-type pair of a sample, e.g. ``"pedestrian-vehicle"``."""
    return "-".join(sorted((type_i, type_j)))
