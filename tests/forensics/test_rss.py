"""The RSS adapter (racbf.forensics.rss) on crashes with a known culprit, with ad-rss."""

from __future__ import annotations

import numpy as np
import pytest

from racbf.data.scene import Scene
from racbf.forensics import RssConfig, find_crashes, rss_verdict
from tests.forensics.scenes import CAR, head_on, pull_out, rear_end

try:
    from racbf.forensics.rss import import_ad_rss

    import_ad_rss()
except ImportError as err:  # pragma: no cover - depends on the installation
    pytest.skip(f"ad-rss cannot be imported: {err}", allow_module_level=True)


def _verdict(scene, **options):
    return rss_verdict(scene, find_crashes(scene)[0], **options)


def test_rear_end_names_the_follower():
    verdict = _verdict(rear_end())
    assert verdict.applicable and verdict.situation == "same_direction"
    assert verdict.responsible == "follower"
    assert verdict.dangerous_steps[0] == 0  # the leader is never asked to act
    # the follower accelerates at 2 m/s² where RSS demands at most brake_min = −4 m/s²
    cfg = RssConfig()
    per_step = (2.0 - cfg.brake_min - cfg.accel_tolerance) * 0.1
    assert verdict.improper[1] == pytest.approx(verdict.dangerous_steps[1] * per_step)
    assert "follower failed its proper response" in verdict.reason


def _rss_safe_distance(v_rear: float, v_front: float, cfg: RssConfig) -> float:
    """RSS's safe longitudinal distance, same direction (Shalev-Shwartz et al., Def. 1)."""
    rho, acc, b_min, b_max = cfg.response_time, cfg.accel_max, -cfg.brake_min, -cfg.brake_max
    v_after = v_rear + rho * acc
    d = v_rear * rho + 0.5 * acc * rho**2 + v_after**2 / (2 * b_min) - v_front**2 / (2 * b_max)
    return max(d, 0.0)


def test_dangerous_steps_match_the_rss_safe_distance():
    # far behind at first (safe), then the accelerating follower closes in
    scene = rear_end(steps=100, follower_accel=2.5, gap=60.0, leader_speed=10.0)
    crash = find_crashes(scene)[0]
    cfg = RssConfig()
    verdict = rss_verdict(scene, crash, window=6.0, config=cfg)
    steps = np.arange(crash.step - 60, crash.step)
    assert steps[0] > 0
    leader, follower = scene.states[0, steps], scene.states[1, steps]
    gaps = leader[:, 0] - follower[:, 0] - CAR[0]
    unsafe = [
        g <= _rss_safe_distance(vr, vf, cfg)
        for g, vr, vf in zip(gaps, follower[:, 2], leader[:, 2], strict=True)
    ]
    assert 0 < sum(unsafe) < len(steps)
    assert verdict.dangerous_steps == (0, sum(unsafe))
    assert verdict.responsible == "follower"


def test_pull_out_blames_the_car_without_priority():
    inferred = _verdict(pull_out())
    assert inferred.situation == "intersection"
    assert inferred.priority == "crossing"  # the puller had stopped: it waited at a stop line
    assert inferred.responsible == "puller"
    assert inferred.improper[0] == 0.0
    same = _verdict(pull_out(), priority=None)
    assert same.priority is None and same.responsible == "both"


def test_not_applicable_cases():
    scene = rear_end()
    walker = Scene(**{**scene.__dict__, "agent_types": ["pedestrian", "vehicle"]})
    crash = find_crashes(walker, vehicles_only=False)[0]
    verdict = rss_verdict(walker, crash)
    assert not verdict.applicable and verdict.responsible == "not applicable"
    assert "two vehicles" in verdict.reason
    with pytest.raises(ValueError):
        _verdict(scene, priority="nobody")


def test_head_on_is_opposite_direction_and_the_drifter_acts_worse():
    verdict = _verdict(head_on())
    assert verdict.applicable and verdict.situation == "opposite_direction"
    assert verdict.improper[1] > 2 * verdict.improper[0]  # the drifter vs the braking car


def test_road_frame_motion():
    from racbf.forensics.rss import road_frame_motion

    state, control = np.array([0.0, 0.0, 10.0, 0.3]), np.array([1.5, 0.2])
    assert np.allclose(road_frame_motion(state, control, 0.3), (1.5, 2.0, 0.0))
    lon, lat, vel = road_frame_motion(state, control, 0.3 - np.pi / 2)  # road to the right
    assert np.allclose((lon, lat, vel), (-2.0, 1.5, 10.0))
