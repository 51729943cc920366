"""Rerun recordings of what the filter did (``--record FILE.rrd``, opened by ``racbf view``).

A recording has the timelines ``step`` (control step, 10 Hz) and ``time`` (s since the
rollout's start). Per scenario and method, under ``/<scenario>/<method>/``:

- ``map/lanes``, ``map/edges``: static ``LineStrips2D`` of the lane centrelines and of the
  drivable region's edges (:func:`racbf.control.road.boundary_segments`);
- ``agents/<id>``: each agent's box outline (:func:`racbf.geometry.box_corners_np`) at every
  step it is observed, labelled with its id and coloured by the ego's γ against it (blue
  γ < 0, white γ = 0, red γ > 0; γ ≡ 0 where the method reports none; grey out of the
  neighbour radius; green: the ego);
- ``ego/u_des/{a,omega}``, ``ego/u/{a,omega}``, ``ego/slack``: scalars per step;
- ``pairs/<id>/{h,constraint}``: per neighbour, the barrier h (eq. 15) and the ego's RA-CBF
  constraint C = L_{g_i}h·u + ½(α h + L_f h) − γ (eq. 8, N = 2) with the applied u;
- ``events``: a text log of the ego's first collision and its verdicts (culprit, margin, RSS).

A forensics recording holds, under ``/forensics/<scene>/``, the scene's map and boxes and per
crash (``crash_<k>/``) γ, C of both agents and h over the window before first contact, and the
verdict in ``events``. rerun-sdk (the ``viewer`` extra) is imported only here.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from racbf import atomic
from racbf.barrier import BarrierConfig, barrier_terms
from racbf.constraints import ra_cbf_constraint
from racbf.control.road import boundary_segments
from racbf.data.scene import Scene, SceneMap
from racbf.errors import RacbfError
from racbf.geometry import box_corners_np

if TYPE_CHECKING:
    from rerun import RecordingStream

    from racbf.sim.rollout import RolloutResult

APPLICATION_ID = "racbf"
EGO_COLOR = (40, 170, 60, 255)
OUT_OF_RADIUS_COLOR = (150, 150, 150, 255)
MAP_COLORS = {"lanes": (120, 120, 120, 255), "edges": (30, 30, 30, 255)}
GAMMA_SCALE = 1.0  # |γ| at which the box colour saturates


def require_rerun() -> None:
    """A RacbfError saying how to install rerun-sdk unless it is installed."""
    _rerun()


def _rerun() -> Any:
    try:
        import rerun
    except ImportError:
        raise RacbfError(
            "--record needs rerun-sdk: pip install 'racbf[viewer]' (or 'rerun-sdk>=0.24')"
        ) from None
    return rerun


@contextlib.contextmanager
def recording(path: Path | str) -> Iterator[RecordingStream]:
    """A recording stream written to a temporary file beside ``path`` that replaces ``path``
    only when the block succeeds (:func:`racbf.atomic.output_file`). Check ``path`` against
    the output policy (:func:`racbf.atomic.check_output_file`) before the run."""
    rr = _rerun()
    with atomic.output_file(path) as tmp:
        stream = rr.RecordingStream(APPLICATION_ID, send_properties=False)
        stream.save(tmp)
        try:
            yield stream
            stream.flush()
        finally:
            stream.disconnect()  # closes the file (with its footer)


def check_recording(path: Path | str) -> None:
    """A RacbfError unless ``path`` is a readable Rerun recording file."""
    path = Path(path)
    if not path.is_file():
        what = "is not a file" if path.exists() else "does not exist"
        raise RacbfError(f"{path}: {what}, expected a recording FILE.rrd")
    _rerun()
    from rerun.chunk import RrdReader

    try:
        entries = RrdReader(path).recordings()
    except (RuntimeError, ValueError, OSError) as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise RacbfError(f"{path}: not a Rerun recording ({first})") from None
    if not entries:
        raise RacbfError(f"{path}: holds no Rerun recording")


def entity(*parts: object, root: str = "") -> str:
    """The entity path ``root/part/...``, each part escaped (ids may hold '/', spaces);
    ``root`` is a path already."""
    rr = _rerun()
    return root + "/" + "/".join(rr.escape_entity_path_part(str(p)) for p in parts)


def gamma_colors(gamma: np.ndarray) -> np.ndarray:
    """RGBA ``[N, 4]`` uint8 of γ ``[N]``: blue (γ ≤ −1) - white (0) - red (γ ≥ 1)."""
    g = np.clip(np.asarray(gamma, dtype=float) / GAMMA_SCALE, -1.0, 1.0)
    fade = (255 * (1.0 - np.abs(g))).astype(np.uint8)
    full = np.full_like(fade, 255)
    red = np.where(g >= 0, full, fade)
    blue = np.where(g <= 0, full, fade)
    return np.stack((red, fade, blue, full), -1)


def _send(stream: RecordingStream, path: str, steps: np.ndarray, dt: float, columns: Any) -> None:
    rr = _rerun()
    steps = np.asarray(steps, dtype=np.int64)
    stream.send_columns(
        path,
        indexes=[
            rr.TimeColumn("step", sequence=steps),
            rr.TimeColumn("time", duration=steps * dt),
        ],
        columns=columns,
    )


def _scalars(stream: RecordingStream, path: str, steps: np.ndarray, dt: float, values) -> None:
    if len(steps):
        _send(stream, path, steps, dt, _rerun().Scalars.columns(scalars=np.asarray(values, float)))


def _text(stream: RecordingStream, path: str, step: int, dt: float, text: str, level: str) -> None:
    rr = _rerun()
    stream.set_time("step", sequence=int(step))
    stream.set_time("time", duration=float(step * dt))
    stream.log(path, rr.TextLog(text, level=level))


def log_map(stream: RecordingStream, root: str, scene_map: SceneMap | None) -> None:
    """The map's lane centrelines and drivable edges as static strips under ``root/map``."""
    if scene_map is None:
        return
    rr = _rerun()
    lanes = [np.asarray(lane.centerline)[:, :2] for lane in scene_map.lanes]
    edges = list(boundary_segments(scene_map))
    for name, strips in (("lanes", lanes), ("edges", edges)):
        if strips:
            stream.log(
                f"{root}/map/{name}",
                rr.LineStrips2D(strips, colors=MAP_COLORS[name], radii=0.1),
                static=True,
            )


def log_boxes(
    stream: RecordingStream, root: str, scene: Scene, colors: np.ndarray | None = None
) -> None:
    """Every agent's box outline under ``root/agents/<id>`` at the steps it is observed;
    ``colors [A, T, 4]`` RGBA (default: the ego green, the others grey)."""
    rr = _rerun()
    corners = box_corners_np(scene.states, scene.extents[:, None, :])  # [A, T, 4, 2]
    outlines = np.concatenate((corners, corners[:, :, :1]), 2)  # closed: [A, T, 5, 2]
    for a, agent in enumerate(scene.agent_ids):
        steps = np.flatnonzero(scene.valid[a])
        if not len(steps):
            continue
        if colors is not None:
            rgba = colors[a, steps]
        else:
            own = EGO_COLOR if agent == scene.ego_id else OUT_OF_RADIUS_COLOR
            rgba = np.broadcast_to(np.array(own, np.uint8), (len(steps), 4))
        columns = rr.LineStrips2D.columns(
            strips=outlines[a, steps],
            colors=np.ascontiguousarray(rgba, dtype=np.uint8),
            labels=[agent] * len(steps),
        )
        _send(stream, entity("agents", agent, root=root), steps, scene.dt, columns)


def neighbour_gamma(result: RolloutResult) -> list[np.ndarray]:
    """Per control step, γ ``[N_t]`` of the ego against each neighbour (γ ≡ 0 where the
    policy reported none)."""
    return [
        np.zeros(len(ids)) if out.gamma is None else np.asarray(out.gamma, float)[: len(ids)]
        for ids, out in zip(result.neighbour_ids, result.outputs, strict=True)
    ]


def box_colors(result: RolloutResult, gammas: Sequence[np.ndarray]) -> np.ndarray:
    """``[A, T+1, 4]`` RGBA of every agent of ``result.scene``: the ego green, a neighbour
    by the ego's γ against it, any other agent grey."""
    scene = result.scene
    colors = np.empty((len(scene.agent_ids), scene.num_steps, 4), np.uint8)
    colors[:] = OUT_OF_RADIUS_COLOR
    index = {agent: a for a, agent in enumerate(scene.agent_ids)}
    for k, (ids, gamma) in enumerate(zip(result.neighbour_ids, gammas, strict=True)):
        if ids and k < scene.num_steps:
            colors[[index[i] for i in ids], k] = gamma_colors(gamma)
    colors[index[scene.ego_id]] = EGO_COLOR
    return colors


def pair_series(
    result: RolloutResult,
    gammas: Sequence[np.ndarray],
    alpha: float = 0.5,
    barrier: BarrierConfig | None = None,
) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per neighbour id: (steps ``[S]``, h ``[S]``, the ego's RA-CBF constraint ``[S]``) at
    the steps it was a neighbour, from the recorded states, the applied u and γ; one batched
    :func:`racbf.barrier.barrier_terms` call for the whole rollout."""
    steps = [k for k, ids in enumerate(result.neighbour_ids) for _ in ids]
    if not steps:
        return {}
    k = np.asarray(steps)
    ids = [i for names in result.neighbour_ids for i in names]
    t = torch.as_tensor
    ego = t(result.ego_states[k], dtype=torch.float64)
    terms = barrier_terms(
        ego,
        t(np.concatenate([s for s in result.neighbour_states if len(s)]), dtype=torch.float64),
        t(result.ego_extent, dtype=torch.float64).expand(len(k), 2),
        t(np.concatenate([e for e in result.neighbour_extents if len(e)]), dtype=torch.float64),
        barrier or BarrierConfig(),
    )
    gamma = t(np.concatenate([g for g in gammas if len(g)]), dtype=torch.float64)
    constraint = ra_cbf_constraint(
        terms, t(result.ego_inputs[k], dtype=torch.float64), gamma, alpha
    ).numpy()
    h = terms.h.numpy()
    names = np.asarray(ids, dtype=object)
    return {
        agent: (k[names == agent], h[names == agent], constraint[names == agent])
        for agent in dict.fromkeys(ids)
    }


def verdict_text(verdict: Any) -> str:
    """A verdict (a :class:`racbf.pipelines.evaluate.CollisionVerdict`) in one line: culprit,
    margin and RSS."""
    rss = "" if verdict.rss_responsible is None else f"; RSS: {verdict.rss_responsible}"
    return (
        f"verdict on ego × {verdict.other}: culpable {verdict.culpable} "
        f"(fault {verdict.fault}, margin {verdict.margin:.2f}){rss}"
    )


def log_rollout(
    stream: RecordingStream,
    result: RolloutResult,
    method: str,
    verdict: Any = None,
    alpha: float = 0.5,
    barrier: BarrierConfig | None = None,
) -> None:
    """One rollout under ``/<scenario>/<method>/`` (module docstring), with the verdict on its
    first collision (:class:`racbf.pipelines.evaluate.CollisionVerdict`, or None); α and the
    barrier of the filter that drove."""
    root = entity(result.scenario_id, method)
    dt, scene = result.dt, result.scene
    log_map(stream, root, scene.map)
    gammas = neighbour_gamma(result)
    log_boxes(stream, root, scene, box_colors(result, gammas))
    steps = np.arange(len(result.ego_inputs))
    for name, values in (("u_des", result.desired_inputs), ("u", result.ego_inputs)):
        for c, part in enumerate(("a", "omega")):
            _scalars(stream, f"{root}/ego/{name}/{part}", steps, dt, values[:, c])
    _scalars(stream, f"{root}/ego/slack", steps, dt, result.slack)
    for agent, (at, h, value) in pair_series(result, gammas, alpha, barrier).items():
        path = entity("pairs", agent, root=root)
        _scalars(stream, f"{path}/h", at, dt, h)
        _scalars(stream, f"{path}/constraint", at, dt, value)
    if result.collided and result.collision_time is not None:
        hit = round(result.collision_time / dt)
        start = " (starts in collision)" if result.starts_in_collision else ""
        text = f"collision: ego × {result.collision_with} at {result.collision_time:.1f} s{start}"
        _text(stream, f"{root}/events", hit, dt, text, "WARN")
        if verdict is not None:
            _text(stream, f"{root}/events", hit, dt, verdict_text(verdict), "INFO")


def log_evaluation(
    stream: RecordingStream,
    results: Mapping[str, Sequence[RolloutResult]],
    verdicts: Mapping[str, Sequence[Any]],
    alpha: float = 0.5,
    barrier: BarrierConfig | None = None,
) -> None:
    """Every rollout per method (:func:`log_rollout`), with its verdict (``verdicts``: per
    method, per scenario, as :attr:`racbf.pipelines.evaluate.EvaluationResult.verdicts`)."""
    for method, rollouts in results.items():
        judged = verdicts.get(method, [])
        for n, result in enumerate(rollouts):
            verdict = judged[n] if n < len(judged) else None
            log_rollout(stream, result, method, verdict, alpha, barrier)


def log_forensics(stream: RecordingStream, scenes: Sequence[Scene], forensics: dict) -> None:
    """The scenes of a forensics run (map, boxes) and each crash's γ, constraint and h over
    its window, with the verdict, under ``/forensics/<scene>/`` (module docstring)."""
    by_id = {scene.scene_id: scene for scene in scenes}
    for scene in scenes:
        root = entity("forensics", scene.scene_id)
        log_map(stream, root, scene.map)
        log_boxes(stream, root, scene)
    for n, record in enumerate(forensics.get("crashes", [])):
        found = by_id.get(record["scene"])
        dt = found.dt if found is not None else 0.1
        root = entity("forensics", record["scene"], f"crash_{n:03d}")
        steps = np.asarray(record["series"]["steps"], dtype=np.int64)
        _scalars(stream, f"{root}/h", steps, dt, record["series"]["h"])
        for agent in record["agents"]:
            path = entity(agent, root=root)
            _scalars(stream, f"{path}/gamma", steps, dt, record["gamma"][agent])
            _scalars(stream, f"{path}/constraint", steps, dt, record["constraint"][agent])
        rss = record.get("rss")
        text = (
            f"crash {' × '.join(record['agents'])} at {record['time']:.1f} s: culpable "
            f"{record['culpable']} (margin {record['margin']:.2f})"
            + ("" if rss is None else f"; RSS: {rss.get('responsible')}")
        )
        _text(stream, f"{root}/events", int(record["step"]), dt, text, "WARN")
