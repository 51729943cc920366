"""Compiled CPU kernel for :func:`racbf.control.road.road_rows` (numba, one backup arc per agent).

One call gives the compacted rows of B agents against the boundary segments and reflex
vertices: the formulas of :mod:`racbf.control.road` (its module docstring), evaluated per
agent, segment, corner and sample in the same order of floating-point operations as the
array expressions they replace, so the rows are the same bits. Segments and vertices out of
every agent's reach are skipped before the per-branch work.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from racbf.data.polyline_kernel import interp, project_points

_EPS = float(np.finfo(np.float64).eps)
_SIGNS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])  # corners, body frame


@numba.njit(cache=True)
def _sinc(x: float) -> float:
    """numpy's ``sinc``: sin(y)/y at y = πx, y = 0 taken as the float64 epsilon."""
    y = math.pi * x
    if y == 0:
        y = _EPS
    return math.sin(y) / y


@numba.njit(cache=True)
def _flow(pos, theta, kappa, travel, rate, fraction):
    """The box centre along the backup arc of one agent at samples σ = f σ_e: centre, ∂c/∂θ,
    heading e_φ and e_φ⊥ ``[K, 2]``, ∂σ/∂v ``[K]``."""
    samples = fraction.shape[0]
    centre = np.empty((samples, 2))
    centre_turn = np.empty((samples, 2))
    head = np.empty((samples, 2))
    across = np.empty((samples, 2))
    d_sigma = np.empty(samples)
    for j in range(samples):
        sigma = travel * fraction[j]
        half_turn = kappa * sigma / 2
        chord = sigma * _sinc(half_turn / np.pi)
        mid = theta + half_turn
        end = theta + 2 * half_turn
        cm, sm = math.cos(mid), math.sin(mid)
        ce, se = math.cos(end), math.sin(end)
        centre[j, 0] = pos[0] + chord * cm
        centre[j, 1] = pos[1] + chord * sm
        centre_turn[j, 0] = chord * -sm
        centre_turn[j, 1] = chord * cm
        head[j, 0], head[j, 1] = ce, se
        across[j, 0], across[j, 1] = -se, ce
        d_sigma[j] = rate * fraction[j]
    return centre, centre_turn, head, across, d_sigma


@numba.njit(cache=True)
def reach(states, extents, segments, radius, ahead_extra):
    """``[B, S]`` bool: whether agent b reaches segment s (its centre within ``radius`` plus
    ``ahead_extra [B]`` of it and not beyond its line by more than half the width)."""
    num, n_seg = states.shape[0], segments.shape[0]
    out = np.zeros((num, n_seg), dtype=np.bool_)
    for b in range(num):
        px, py = states[b, 0], states[b, 1]
        half_w = extents[b, 1] / 2
        ahead = radius + ahead_extra[b]
        for s in range(n_seg):
            ax, ay = segments[s, 0, 0], segments[s, 0, 1]
            dx, dy = segments[s, 1, 0] - ax, segments[s, 1, 1] - ay
            t = ((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy)
            t = min(max(t, 0.0), 1.0)
            gx, gy = px - (ax + t * dx), py - (ay + t * dy)
            gap = math.sqrt(gx * gx + gy * gy)
            length = math.sqrt(dx * dx + dy * dy)
            tx, ty = dx / length, dy / length
            facing = -((px - ax) * ty + (py - ay) * -tx) >= -half_w
            out[b, s] = facing and gap <= ahead
    return out


@numba.njit(cache=True)
def near_segments(states, extents, segments, joints, radius, ahead_extra):
    """The segments some agent reaches (:func:`reach`) and what :func:`arc_rows` takes of
    them: segments ``[S', 2, 2]``, joints ``[S', 2]``, reach ``[B, S']``, outward normals
    ``[S', 2]``; the agents' headings e_θ ``[B, 2]``; the reflex vertices ``[V, 2]`` (the
    ends of segments whose end joint is not convex), all in the segments' order."""
    num, n_seg = states.shape[0], segments.shape[0]
    reached = reach(states, extents, segments, radius, ahead_extra)
    keep = np.zeros(n_seg, dtype=np.bool_)
    for s in range(n_seg):
        for b in range(num):
            keep[s] |= reached[b, s]
    kept = np.flatnonzero(keep)
    n_kept = kept.shape[0]
    near = np.empty((n_kept, 2, 2))
    near_joints = np.empty((n_kept, 2), dtype=np.bool_)
    near_reach = np.empty((num, n_kept), dtype=np.bool_)
    normal = np.empty((n_kept, 2))
    for i in range(n_kept):
        s = kept[i]
        near[i] = segments[s]
        near_joints[i] = joints[s]
        near_reach[:, i] = reached[:, s]
        dx, dy = segments[s, 1, 0] - segments[s, 0, 0], segments[s, 1, 1] - segments[s, 0, 1]
        length = math.sqrt(dx * dx + dy * dy)
        normal[i, 0], normal[i, 1] = dy / length, -(dx / length)
    heading = np.empty((num, 2))
    for b in range(num):
        heading[b, 0], heading[b, 1] = math.cos(states[b, 3]), math.sin(states[b, 3])
    n_tip = 0
    for s in range(n_seg):
        n_tip += not joints[s, 1]
    tips = np.empty((n_tip, 2))
    v = 0
    for s in range(n_seg):
        if not joints[s, 1]:
            tips[v] = segments[s, 1]
            v += 1
    return near, near_joints, near_reach, normal, heading, tips


@numba.njit(cache=True)
def arc_rows(
    states,
    extents,
    kappa,
    travel,
    rate,
    segments,
    joints,
    reach,
    n_dot_e,
    candidates,
    fraction,
    tip_fraction,
    alpha,
    d_min,
    radius,
    active,
    span,
):
    """Compacted rows of B agents, one backup arc each (κ, σ_e, ∂σ_e/∂v ``[B]``): lg
    ``[B, M, 2]``, offset, mask, room ``[B, M]``, in the order segment, corner, sample, then
    reflex vertex, sample. ``segments [S, 2, 2]``, ``joints [S, 2]``: those some agent
    reaches, ``reach [B, S]``: which; ``n_dot_e [S, B]``: n·e_θ; ``candidates [V, 2]``: the
    reflex vertices (those within ``radius`` of some agent count); ``fraction [K]`` /
    ``tip_fraction [K_T]``: the samples' f."""
    num = states.shape[0]
    samples = fraction.shape[0]
    tip_samples = tip_fraction.shape[0]
    branches = 4 * samples
    n_tip = 0
    tips = np.empty((candidates.shape[0], 2))
    for v in range(candidates.shape[0]):
        x, y = candidates[v, 0], candidates[v, 1]
        for b in range(num):
            dx, dy = x - states[b, 0], y - states[b, 1]
            if math.sqrt(dx * dx + dy * dy) <= radius:
                tips[n_tip, 0], tips[n_tip, 1] = x, y
                n_tip += 1
                break
    n_kept = segments.shape[0]
    width = n_kept * branches + n_tip * tip_samples
    used = np.zeros((num, width), dtype=np.bool_)
    lg = np.zeros((num, width, 2))
    offset = np.zeros((num, width))
    room = np.zeros((num, width))
    # per agent: [S, 4K] branch values before the nearest-segment test
    s_room = np.empty((n_kept, branches))
    s_near = np.empty((n_kept, branches), dtype=np.bool_)
    s_gap = np.empty((n_kept, branches))
    along = np.empty(samples)
    for b in range(num):
        speed, theta = states[b, 2], states[b, 3]
        k_b = kappa[b]
        half_l, half_w = extents[b, 0] / 2, extents[b, 1] / 2
        centre, centre_turn, head, across, d_sigma = _flow(
            states[b, :2], theta, k_b, travel[b], rate[b], fraction
        )
        # the corners q, ∂q/∂θ, ∂q/∂v: [4K, 2], corner-major
        point = np.empty((branches, 2))
        point_turn = np.empty((branches, 2))
        point_speed = np.empty((branches, 2))
        for k in range(4):
            bx, by = _SIGNS[k, 0] * half_l, _SIGNS[k, 1] * half_w
            for j in range(samples):
                i = k * samples + j
                cx = bx * head[j, 0] + by * across[j, 0]
                cy = bx * head[j, 1] + by * across[j, 1]
                tx = bx * across[j, 0] - by * head[j, 0]
                ty = bx * across[j, 1] - by * head[j, 1]
                point[i, 0], point[i, 1] = centre[j, 0] + cx, centre[j, 1] + cy
                point_turn[i, 0] = centre_turn[j, 0] + tx
                point_turn[i, 1] = centre_turn[j, 1] + ty
                point_speed[i, 0] = d_sigma[j] * (head[j, 0] + k_b * tx)
                point_speed[i, 1] = d_sigma[j] * (head[j, 1] + k_b * ty)
        for si in range(n_kept):
            s = si
            ax, ay = segments[s, 0, 0], segments[s, 0, 1]
            ex, ey = segments[s, 1, 0], segments[s, 1, 1]
            dx, dy = ex - ax, ey - ay
            length = math.sqrt(dx * dx + dy * dy)
            tx, ty = dx / length, dy / length
            nx, ny = ty, -tx
            before_start = span if joints[s, 0] else 0.0
            after_end = length + (span if joints[s, 1] else 0.0)
            for k in range(4):
                crossing = np.nan
                for j in range(samples):
                    i = k * samples + j
                    rx, ry = point[i, 0] - ax, point[i, 1] - ay
                    s_room[si, i] = -(rx * nx + ry * ny) - d_min
                    along[j] = rx * tx + ry * ty
                    along_at = along[j]
                    if j > 0:
                        # the flow carries the corner across the line between two samples
                        before, after = s_room[si, i - 1], s_room[si, i]
                        if before >= 0 and after < 0:
                            fraction_j = before / (before - after)
                            crossing = along[j - 1] + fraction_j * (along[j] - along[j - 1])
                        if after < 0 and not np.isnan(crossing):
                            along_at = crossing
                    near = (
                        reach[b, s]
                        and along_at >= -before_start
                        and along_at <= after_end
                        and s_room[si, i] <= radius
                    )
                    s_near[si, i] = near
                    if near:
                        t = min(max(along[j] / length, 0.0), 1.0)
                        gx, gy = point[i, 0] - (ax + t * dx), point[i, 1] - (ay + t * dy)
                        s_gap[si, i] = math.sqrt(gx * gx + gy * gy)
                    else:
                        s_gap[si, i] = np.inf
        # a point beyond a line counts only for the nearest segment (of those it counts for)
        for i in range(branches):
            nearest = 0
            for si in range(1, n_kept):
                if s_gap[si, i] < s_gap[nearest, i]:
                    nearest = si
            for si in range(n_kept):
                if not (s_room[si, i] >= 0 or si == nearest):
                    s_near[si, i] = False
        for si in range(n_kept):
            s = si
            dx = segments[s, 1, 0] - segments[s, 0, 0]
            dy = segments[s, 1, 1] - segments[s, 0, 1]
            length = math.sqrt(dx * dx + dy * dy)
            nx, ny = dy / length, -(dx / length)
            least = np.inf
            for i in range(branches):
                if s_near[si, i] and s_room[si, i] < least:
                    least = s_room[si, i]
            lf = -(speed * n_dot_e[si, b])
            for i in range(branches):
                r = si * branches + i
                value = s_room[si, i]
                used[b, r] = s_near[si, i] and value <= least + active
                lg[b, r, 0] = -(point_speed[i, 0] * nx + point_speed[i, 1] * ny)
                lg[b, r, 1] = -(point_turn[i, 0] * nx + point_turn[i, 1] * ny)
                offset[b, r] = lf + alpha * value
                room[b, r] = value
        if n_tip:
            _tip_rows(
                b, states, extents, k_b, tips[:n_tip], tip_fraction, alpha, d_min, radius,
                travel, rate, n_kept * branches, used, lg, offset, room,
            )  # fmt: skip
    return _compact(used, lg, offset, room)


@numba.njit(cache=True)
def _tip_rows(
    b, states, extents, k_b, tips, fraction, alpha, d_min, radius, travel, rate, first, used,
    lg, offset, room,
):  # fmt: skip
    """Agent b's rows keeping each reflex vertex P (an island's tip, ``tips [V, 2]``) outside
    the box along the flow, written from column ``first`` of ``used``, ``lg``, ``offset`` and
    ``room`` ``[B, R]``, V·K_T columns, vertex-major. The room is P's distance to the box at
    the sample less d̲: with P's body coordinates r = R(φ)ᵀ(P − c) and q = |r| − (L, W)/2,
    |max(q, 0)| outside the box (C¹ there: no switching between faces) and max(q) inside; g,
    its gradient in r, is a unit vector and n = R(φ) g. Since ∂r/∂φ = (r_y, −r_x) and
    ∂r/∂c = −R(φ)ᵀ,

        ∂/∂θ = g·(r_y, −r_x) − n·∂c/∂θ,   ∂/∂σ = κ g·(r_y, −r_x) − n·e_φ,   L_f = −v n·e_θ.

    The samples sample one continuous flow: h = min over it has the derivative of its minimiser
    (the envelope theorem), so each vertex gets the row of its least sample alone (K_T of them,
    closer than a box length, so that the least is beside the box where the distance is flat
    along the flow); the other samples' rows would ask a tip the box passes at 0.7 m to be
    approached no faster than α·d, braking a car that keeps its lane
    (tests/control/test_road.py)."""
    px, py = states[b, 0], states[b, 1]
    speed, theta = states[b, 2], states[b, 3]
    half_l, half_w = extents[b, 0] / 2, extents[b, 1] / 2
    ch, sh = math.cos(theta), math.sin(theta)
    centre, centre_turn, head, across, d_sigma = _flow(
        states[b, :2], theta, k_b, travel[b], rate[b], fraction
    )
    samples = fraction.shape[0]
    for v in range(tips.shape[0]):
        dx, dy = tips[v, 0] - px, tips[v, 1] - py
        near = math.sqrt(dx * dx + dy * dy) <= radius
        least_j = 0
        for j in range(samples):
            c = first + v * samples + j
            relx, rely = tips[v, 0] - centre[j, 0], tips[v, 1] - centre[j, 1]
            hx, hy, ax, ay = head[j, 0], head[j, 1], across[j, 0], across[j, 1]
            r0 = relx * hx + rely * hy
            r1 = relx * ax + rely * ay
            q0, q1 = abs(r0) - half_l, abs(r1) - half_w
            o0, o1 = max(q0, 0.0), max(q1, 0.0)
            gap = math.sqrt(o0 * o0 + o1 * o1)
            if gap > 0:
                g0 = o0 / gap * np.sign(r0)
                g1 = o1 / gap * np.sign(r1)
                value = gap - d_min
            else:
                face = 0 if q0 >= q1 else 1
                g0 = (1.0 if face == 0 else 0.0) * np.sign(r0)
                g1 = (0.0 if face == 0 else 1.0) * np.sign(r1)
                value = max(q0, q1) - d_min
            nx, ny = g0 * hx + g1 * ax, g0 * hy + g1 * ay
            d_phi = g0 * r1 - g1 * r0
            lg[b, c, 1] = d_phi - (nx * centre_turn[j, 0] + ny * centre_turn[j, 1])
            lg[b, c, 0] = d_sigma[j] * (k_b * d_phi - (nx * hx + ny * hy))
            offset[b, c] = -speed * (nx * ch + ny * sh) + alpha * value
            room[b, c] = value
            if value < room[b, first + v * samples + least_j]:
                least_j = j
        c = first + v * samples + least_j
        used[b, c] = near and room[b, c] <= radius


@numba.njit(cache=True)
def _compact(used, lg, offset, room):
    """The used rows ``[B, R]`` moved to the front (in order), padded to the most any agent
    uses (lg and offset 0, room +inf at padding)."""
    num, width = used.shape
    most = 0
    for b in range(num):
        most = max(most, int(used[b].sum()))
    out_lg = np.zeros((num, most, 2))
    out_offset = np.zeros((num, most))
    out_mask = np.zeros((num, most), dtype=np.bool_)
    out_room = np.full((num, most), np.inf)
    for b in range(num):
        m = 0
        for r in range(width):
            if used[b, r]:
                out_lg[b, m, 0], out_lg[b, m, 1] = lg[b, r, 0], lg[b, r, 1]
                out_offset[b, m] = offset[b, r]
                out_mask[b, m] = True
                out_room[b, m] = room[b, r]
                m += 1
    return out_lg, out_offset, out_mask, out_room


# no fast-math: the least room as np.minimum keeps it, the most as np.argmax picks it
@numba.njit(cache=True)
def pick_arcs(lg, offset, mask, room, candidates):
    """Of ``candidates`` backup arcs per agent (rows of agent b, arc c at index c·B + b:
    lg ``[C·B, M, 2]``, offset, mask, room ``[C·B, M]``), each agent's rows of the arc with the
    most room (its least room over its used rows, +inf without any; the first arc on a tie),
    and ``[B]`` whether every arc of the agent has a room < 0 there (the caller decides
    those)."""
    num = lg.shape[0] // candidates
    width = mask.shape[1]
    out_lg = np.empty((num, width, 2))
    out_offset = np.empty((num, width))
    out_mask = np.empty((num, width), np.bool_)
    out_room = np.empty((num, width))
    off = np.empty(num, np.bool_)
    for b in range(num):
        best, best_c, below = np.inf, 0, True
        for c in range(candidates):
            row = c * num + b
            least = np.inf
            for m in range(width):
                value = room[row, m] if mask[row, m] else np.inf
                if not (least <= value or math.isnan(least)):
                    least = value
            below = below and least < 0.0
            if c == 0 or (not math.isnan(best) and (least > best or math.isnan(least))):
                best, best_c = least, c
        off[b] = below
        row = best_c * num + b
        out_lg[b] = lg[row]
        out_offset[b] = offset[row]
        out_mask[b] = mask[row]
        out_room[b] = room[row]
    return out_lg, out_offset, out_mask, out_room, off


@numba.njit(cache=True)
def _maximum(x: float, y: float) -> float:
    """``np.maximum(x, y)`` of two floats (NaN if either is; x on a tie)."""
    return x if (x >= y or math.isnan(x)) else y


@numba.njit(cache=True)
def route_arcs(points, arc, mid, heading, xy, travel, min_span, max_curvature):
    """``[B, 2]`` the candidate arcs of :func:`racbf.control.road.backup_arcs` with the route's
    arc: 0 and :func:`racbf.control.road.route_curvature` of agents at ``xy [B, 2]`` whose
    backups travel ``travel [B]`` m, on the route ``points [P, 2]`` (arc lengths ``arc [P]``,
    segment midpoints ``mid`` and unwrapped headings ``heading [P − 1]``)."""
    s = project_points(points, arc, xy)[0]
    out = np.zeros((xy.shape[0], 2))
    for b in range(xy.shape[0]):
        sign = -1.0 if travel[b] < 0 else 1.0
        span = sign * _maximum(abs(travel[b]), min_span)
        turn = interp(s[b] + span, mid, heading) - interp(s[b], mid, heading)
        out[b, 1] = _clip(turn / span, -max_curvature, max_curvature)
    return out


@numba.njit(cache=True)
def _clip(x: float, lo: float, hi: float) -> float:
    """``np.clip(x, lo, hi)`` of one float, as numpy's ufunc takes it (NaN stays NaN)."""
    low = x if (math.isnan(x) or x > lo) else lo
    return low if (math.isnan(low) or low < hi) else hi
