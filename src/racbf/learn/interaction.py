"""What a pair is doing, from the relative states (following, crossing, oncoming, closing in).

Both agents are extrapolated at constant speed and heading (the barrier's idle backup flow,
paper eq. 15). From the relative-state features of i's view
(:func:`racbf.learn.spec.relative_features`: i's speed, j's position (x, y) in i's frame,
j's speed, heading difference Δθ as (sin, cos)):

* the **conflict point**, where the straight lines along both headings meet, lies
  s_i = x − y cos Δθ / sin Δθ ahead of i and s_j = −y / sin Δθ ahead of j (none when the
  headings are parallel); t_k = s_k / v_k is when agent k reaches it;
* the **closest approach** of the centres: relative position p = (x, y), relative velocity
  w = v_j (cos Δθ, sin Δθ) − v_i (1, 0); it comes τ* = clip(−p·w / |w|², 0, T) from now, at
  distance |p + w τ*|, and the pair closes in at −p·w / |p|.

:data:`racbf.learn.model.INTERACTION_FEATURES` are these, bounded by the horizon T
(:data:`HORIZON_S`), so that γ can tell a crossing from a pair that follows or meets head on
without learning the divisions itself. Torch tensors in give torch tensors out, numpy arrays
numpy arrays (the torch-free filter).
"""

from __future__ import annotations

import numpy as np

from racbf.learn.spec import Array, ModelConfig, namespace

#: times are clipped to this horizon, s (and scaled by it, to [0, 1])
HORIZON_S = 5.0
#: |sin Δθ| below this: the headings are parallel, there is no conflict point
PARALLEL_SIN = 0.1
#: speeds below this count as this much for arrival times, m/s
MIN_SPEED = 0.5


def unscaled(features: Array, model: ModelConfig) -> tuple[Array, ...]:
    """(v_i, x, y, v_j, sin Δθ, cos Δθ) in m and m/s, each ``[P]`` float64, from the first six
    feature columns ``[P, ≥6]`` (a torch tensor or a numpy array, answered in its kind)."""
    f = features[:, :6]
    f = np.asarray(f, dtype=np.float64) if namespace(f) is np else f.double()
    return (
        f[:, 0] * model.speed_scale,
        f[:, 1] * model.position_scale,
        f[:, 2] * model.position_scale,
        f[:, 3] * model.speed_scale,
        f[:, 4],
        f[:, 5],
    )


def conflict_distances(features: Array, model: ModelConfig) -> tuple[Array, Array, Array]:
    """(s_i, s_j, exists) ``[P]``: distances ahead of i and of j to the conflict point of
    the module docstring, m (0 where ``exists`` is False: parallel headings)."""
    xp = namespace(features)
    _, x, y, _, sin, cos = unscaled(features, model)
    exists = xp.abs(sin) >= PARALLEL_SIN
    safe_sin = xp.where(exists, sin, xp.ones_like(sin))
    s_j = xp.where(exists, -y / safe_sin, xp.zeros_like(y))
    s_i = xp.where(exists, x + s_j * cos, xp.zeros_like(x))
    return s_i, s_j, exists


def arrival_times(features: Array, model: ModelConfig) -> tuple[Array, Array, Array]:
    """(t_i, t_j, ahead) ``[P]``: when i and j reach the conflict point, s (speeds below
    :data:`MIN_SPEED` count as it), and whether it lies ahead of both."""
    xp = namespace(features)
    v_i, _, _, v_j, _, _ = unscaled(features, model)
    s_i, s_j, exists = conflict_distances(features, model)
    t_i = s_i / xp.clip(v_i, MIN_SPEED, None)
    t_j = s_j / xp.clip(v_j, MIN_SPEED, None)
    return t_i, t_j, exists & (s_i > 0) & (s_j > 0)


def interaction_columns(features: Array, model: ModelConfig) -> Array:
    """:data:`racbf.learn.model.INTERACTION_FEATURES` of i's view ``[P, ≥6]`` -> ``[P, 5]``.

    Columns: t_i and t_j at the conflict point ÷ T (1 where it is not ahead of both or is
    beyond T), τ* ÷ T, the distance at closest approach ÷ ``position_scale``, the closing
    speed ÷ ``speed_scale``.
    """
    xp = namespace(features)
    v_i, x, y, v_j, sin, cos = unscaled(features, model)
    t_i, t_j, ahead = arrival_times(features, model)
    one = xp.ones_like(t_i)
    t_i = xp.where(ahead, xp.clip(t_i / HORIZON_S, None, 1.0), one)
    t_j = xp.where(ahead, xp.clip(t_j / HORIZON_S, None, 1.0), one)
    w_x, w_y = v_j * cos - v_i, v_j * sin
    p_w = x * w_x + y * w_y
    w2 = w_x**2 + w_y**2
    tau = xp.where(w2 > 1e-9, -p_w / xp.clip(w2, 1e-9, None), xp.zeros_like(w2))
    tau = xp.clip(tau, 0.0, HORIZON_S)
    d_cpa = xp.hypot(x + w_x * tau, y + w_y * tau)
    distance = xp.hypot(x, y)
    closing = xp.where(distance > 1e-6, -p_w / xp.clip(distance, 1e-6, None), xp.zeros_like(x))
    return xp.stack(
        (
            t_i,
            t_j,
            tau / HORIZON_S,
            d_cpa / model.position_scale,
            closing / model.speed_scale,
        ),
        -1,
    )
