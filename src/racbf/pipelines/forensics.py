"""``racbf forensics``: who caused each crash of a log or rollout (paper Sec. V-D).

Every crash gets the RA-CBF verdict with the learned γ (or γ ≡ 0), the even-split verdict beside
it, and Intel's RSS verdict (ad-rss). Outputs of :func:`run_forensics`: ``forensics.json`` (one
record per crash), one figure per crash (paper Fig. 2) and ``config.yaml``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from racbf import atomic
from racbf.config import config_to_yaml, validate_finite
from racbf.data.scene import Scene
from racbf.forensics import analyze_crash, even_split, find_crashes, rss_verdict
from racbf.forensics.rss import RssConfig
from racbf.forensics.verdict import GammaFn, VerdictConfig
from racbf.viz.forensics_figure import forensics_figure, save_figure

EVEN_SPLIT = "even-split"  # ``--model even-split``: γ ≡ 0 instead of a trained run


@dataclass(frozen=True)
class ForensicsConfig:
    """How crashes are found and judged.

    Attributes:
        verdict: the RA-CBF verdict (its ``alpha`` and ``barrier`` are replaced by the trained
            run's, so γ is judged with the constraint it was trained on).
        rss: RSS dynamics.
        with_rss: add the ad-rss verdict.
        priority: right of way for RSS at intersections: ``"infer"`` (a car that stopped
            yields) or ``"same"``.
        min_depth: overlaps shallower than this are not crashes (box annotation noise), m.
    """

    verdict: VerdictConfig = field(default_factory=VerdictConfig)
    rss: RssConfig = field(default_factory=RssConfig)
    with_rss: bool = True
    priority: str = "infer"
    min_depth: float = 0.0

    def __post_init__(self) -> None:
        validate_finite(self)
        if self.priority not in ("infer", "same"):
            raise ValueError(f"priority must be 'infer' or 'same', got {self.priority!r}")
        if not self.min_depth >= 0:
            raise ValueError("min_depth must be ≥ 0")


def load_gamma(model: str | Path) -> tuple[GammaFn, VerdictConfig]:
    """(γ of a scene's pairs, VerdictConfig with the run's α and barrier) for ``--model``: the
    even split, or the :class:`racbf.learn.annotate.SceneGamma` of
    :func:`racbf.load_gamma_model` (a ``racbf train`` run or a ``racbf export`` folder)."""
    if str(model) == EVEN_SPLIT:
        return even_split, VerdictConfig()
    from racbf.learn.annotate import SceneGamma
    from racbf.learn.deploy import load_gamma_model

    gamma = SceneGamma(load_gamma_model(model))
    cfg = gamma.config
    verdict = VerdictConfig(
        alpha=cfg.loss.alpha, barrier=cfg.barrier, gamma_bound=cfg.model.gamma_bound
    )
    return gamma, verdict


def with_model(config: ForensicsConfig, model_verdict: VerdictConfig) -> ForensicsConfig:
    """``config`` judged with the trained run's α, barrier and γ bound."""
    verdict = replace(
        config.verdict,
        alpha=model_verdict.alpha,
        barrier=model_verdict.barrier,
        gamma_bound=model_verdict.gamma_bound,
    )
    return replace(config, verdict=verdict)


def figure_name(record: dict, index: int) -> str:
    """A file-safe name for a crash figure."""
    raw = f"crash_{index:03d}_{record['scene']}_{record['agents'][0]}_{record['agents'][1]}"
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in raw) + ".png"


def analyze_scenes(
    scenes: Sequence[Scene],
    gamma_fn: GammaFn,
    config: ForensicsConfig,
    figures: Path | None = None,
    figure_prefix: str = "",
    progress: bool = True,
) -> dict:
    """Forensics of every crash in ``scenes``: the ``forensics.json`` content. With
    ``figures``, one figure per crash is written there, named in the record's ``"figure"``
    (with ``figure_prefix``, the folder relative to ``forensics.json``)."""
    from rich.progress import Progress

    verdict = config.verdict
    priority = None if config.priority == "same" else "infer"
    records: list[dict] = []
    with Progress(transient=True, disable=not progress) as bar:
        task = bar.add_task("forensics", total=len(scenes))
        for scene in scenes:
            for crash in find_crashes(scene, min_depth=config.min_depth):
                analysis = analyze_crash(scene, crash, gamma_fn, verdict)
                even = analyze_crash(scene, crash, even_split, verdict)
                rss = (
                    rss_verdict(scene, crash, verdict.window, priority, config.rss)
                    if config.with_rss
                    else None
                )
                record = analysis.to_json()
                record["even_split"] = {
                    "culpable": even.culpable,
                    "margin": even.margin,
                    "violation": dict(zip(even.agents, even.violation, strict=True)),
                }
                record["rss"] = None if rss is None else rss.to_json()
                if figures is not None:
                    name = figure_name(record, len(records))
                    save_figure(forensics_figure(scene, analysis, rss), figures / name)
                    record["figure"] = figure_prefix + name
                records.append(record)
            bar.advance(task)
    return {
        "crashes": records,
        "num_scenes": len(scenes),
        "window_s": verdict.window,
        "rule": "culpable = larger integrated RA-CBF violation Σ[−C_k]₊Δt over the window; "
        f"'unclear' when margin < {verdict.unclear_margin:g} or max violation < "
        f"{verdict.min_violation:g}",
    }


def run_forensics(
    scenes: Sequence[Scene],
    gamma_fn: GammaFn,
    config: ForensicsConfig,
    out_dir: Path,
    figures_subdir: str = "",
    progress: bool = True,
) -> dict:
    """Write ``forensics.json``, the figures (in ``out_dir / figures_subdir``) and
    ``config.yaml`` into the existing folder ``out_dir``; returns the JSON content."""
    figures = out_dir / figures_subdir
    figures.mkdir(parents=True, exist_ok=True)
    prefix = f"{figures_subdir.rstrip('/')}/" if figures_subdir else ""
    result = analyze_scenes(scenes, gamma_fn, config, figures, prefix, progress)
    atomic.write_json(out_dir / "forensics.json", result, indent=1)
    atomic.write_text(out_dir / "config.yaml", config_to_yaml(config))
    return result


def write_recording(scenes: Sequence[Scene], result: dict, path: Path) -> None:
    """The Rerun recording of ``scenes`` and of each crash of ``result`` (the
    ``forensics.json`` content; :func:`racbf.viz.rerun_log.log_forensics`) at ``path``,
    written atomically (``--record``)."""
    from racbf.viz.rerun_log import log_forensics, recording

    with recording(path) as stream:
        log_forensics(stream, scenes, result)
