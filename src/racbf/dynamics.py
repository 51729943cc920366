"""Unicycle vehicle model of the paper (eq. 10).

State x = [x, y, v, θ], input u = [a, ω]:

    ẋ = f(x) + g(x) u,   f(x) = [v cos θ, v sin θ, 0, 0],   g = [[0,0],[0,0],[1,0],[0,1]].
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the torch functions import it when called: the filter runs without it
    import torch

STATE_DIM = 4
INPUT_DIM = 2


def drift(state: torch.Tensor) -> torch.Tensor:
    """f(x): ``[..., 4] -> [..., 4]``."""
    import torch

    v, theta = state[..., 2], state[..., 3]
    zero = torch.zeros_like(v)
    return torch.stack((v * torch.cos(theta), v * torch.sin(theta), zero, zero), dim=-1)


def brake_floor(speed: float, dt: float) -> float:
    """The hardest acceleration that does not reverse the car within one step of dt, m/s².

    −max(v, 0)/dt: brakes bring a car moving forward to a stop, they do not drive it
    backwards; a car already rolling backwards (v < 0) may slow, not speed up backwards.
    """
    return -max(float(speed), 0.0) / dt


def brake_floors(speeds: np.ndarray, dt: float) -> np.ndarray:
    """:func:`brake_floor` of every speed ``[B]`` (m/s) -> ``[B]`` m/s², the same numbers."""
    return -np.maximum(speeds, 0.0) / dt


def step(state: torch.Tensor, control: torch.Tensor, dt: float) -> torch.Tensor:
    """One exact step with u held constant over dt (zero-order hold).

    v and θ change linearly; the position integrates v(t)[cos θ(t), sin θ(t)] in closed form
    where ω ≠ 0 and by the straight-line limit where ω ≈ 0. Speeds may go negative (reverse),
    matching the unconstrained model of eq. 10. ``[..., 4], [..., 2] -> [..., 4]``.
    """
    import torch

    x, y, v, th = state.unbind(-1)
    a, w = control.unbind(-1)
    v1 = v + a * dt
    th1 = th + w * dt
    small = w.abs() < 1e-6
    w_safe = torch.where(small, torch.ones_like(w), w)
    # ∫ (v + a s) [cos, sin](th + w s) ds over [0, dt], closed form for w != 0
    sin0, cos0, sin1, cos1 = torch.sin(th), torch.cos(th), torch.sin(th1), torch.cos(th1)
    dx_turn = (v1 * sin1 - v * sin0) / w_safe + a * (cos1 - cos0) / w_safe**2
    dy_turn = (-v1 * cos1 + v * cos0) / w_safe + a * (sin1 - sin0) / w_safe**2
    th_mid = th + 0.5 * w * dt
    dist = v * dt + 0.5 * a * dt * dt
    dx = torch.where(small, dist * torch.cos(th_mid), dx_turn)
    dy = torch.where(small, dist * torch.sin(th_mid), dy_turn)
    return torch.stack((x + dx, y + dy, v1, th1), dim=-1)


def step_one(state: np.ndarray, control: np.ndarray, dt: float) -> np.ndarray:
    """:func:`step` of one state ``[4]`` under one input ``[2]`` -> ``[4]``, numpy in and out
    (:class:`StepOne`; a loop keeps one of those)."""
    return StepOne()(state, control, dt)


class StepOne:
    """:func:`step` of one state at a time, numpy in and out: the same float64 numbers (the
    same operations in the same order on Python floats; sin and cos from torch, whose values
    do not depend on the tensor's size, unlike numpy's or libm's), with two torch calls instead
    of a dozen on 0-d tensors. Keeps its angle buffers: one per thread."""

    def __init__(self) -> None:
        import torch

        self._angles, self._sin, self._cos = np.zeros(3), np.zeros(3), np.zeros(3)
        self._tensors = tuple(torch.from_numpy(a) for a in (self._angles, self._sin, self._cos))

    def __call__(self, state: np.ndarray, control: np.ndarray, dt: float) -> np.ndarray:
        """``[4], [2] -> [4]``."""
        import torch

        x, y, v, th = (float(c) for c in state)
        a, w = float(control[0]), float(control[1])
        v1 = v + a * dt
        th1 = th + w * dt
        th_mid = th + 0.5 * w * dt
        self._angles[:] = (th, th1, th_mid)
        angles, sin, cos = self._tensors
        torch.sin(angles, out=sin)
        torch.cos(angles, out=cos)
        sin0, sin1, sin_mid = self._sin.tolist()
        cos0, cos1, cos_mid = self._cos.tolist()
        if abs(w) < 1e-6:
            dist = v * dt + 0.5 * a * dt * dt
            dx, dy = dist * cos_mid, dist * sin_mid
        else:
            w_sq = w * w  # torch's w ** 2 is w * w
            dx = (v1 * sin1 - v * sin0) / w + a * (cos1 - cos0) / w_sq
            dy = (-v1 * cos1 + v * cos0) / w + a * (sin1 - sin0) / w_sq
        return np.array((x + dx, y + dy, v1, th1))
