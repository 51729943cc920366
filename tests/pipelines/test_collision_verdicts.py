"""Every closed-loop collision judged by culpability (racbf.pipelines.evaluate).

The collisions are real rollouts (racbf.sim.rollout) in hand-built logged scenes whose culprit
is known by construction: a car that drives into a stopped car from behind is at fault.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from racbf.agents.base import PolicyOutput
from racbf.forensics import even_split
from racbf.pipelines.evaluate import (
    CollisionJudge,
    closed_loop_summary,
    collision_judge,
    judge_collision,
    judge_collisions,
    write_scenario_csv,
)
from racbf.pipelines.forensics import ForensicsConfig
from racbf.sim.metrics import FAULT_KEYS
from racbf.sim.rollout import rollout
from tests.forensics.scenes import CAR, ahead_gamma, make_scene, straight_map

STEPS = 50


def hold_still(obs):
    return PolicyOutput(np.zeros(2))


def accelerate(obs):
    return PolicyOutput(np.array([2.0, 0.0]))


def logged(front_id: str, back_id: str, back_accel: float, gap: float = 22.0):
    """A stopped car ``front_id`` and ``back_id`` 22 m behind at 10 m/s (``back_accel``)."""
    u = np.zeros((2, STEPS, 2))
    u[1, :, 0] = back_accel
    x0 = [[gap, 0.0, 0.0, 0.0], [0.0, 0.0, 10.0, 0.0]]
    return make_scene("log", [front_id, back_id], x0, u, straight_map())


def contact_time(accel: float, gap: float = 22.0, v0: float = 10.0) -> float:
    """First 0.1 s step at which the back car's front reaches the stopped car's rear."""
    reach = gap - CAR[0]  # centre distance at contact
    t = (-v0 + math.sqrt(v0**2 + 2 * accel * reach)) / accel if accel else reach / v0
    return math.ceil(round(t * 10, 9)) / 10


def rear_ended_ego(accel: float = 2.0):
    """The other car drives into the stopped ego (replayed from the log)."""
    return rollout(logged("ego", "car", accel), hold_still, others="replay")


def ego_rear_ends():
    """The ego accelerates into a stopped car."""
    return rollout(logged("car", "ego", 0.0), accelerate, others="replay")


def preexisting():
    """The ego starts overlapping a parked car: nothing before contact to judge."""
    scene = make_scene(
        "overlap", ["ego", "car"], [[0, 0, 0, 0], [2.0, 0, 0, 0]], np.zeros((2, 20, 2))
    )
    return rollout(scene, hold_still, others="replay")


def no_collision():
    return rollout(logged("ego", "car", -2.0, gap=40.0), hold_still, others="replay")


NO_MODEL = collision_judge(None, ForensicsConfig())


def test_other_car_rear_ending_a_stopped_ego_is_other_at_fault():
    result = rear_ended_ego()
    assert result.collided and result.collision_with == "car"
    assert result.collision_time == pytest.approx(contact_time(2.0))
    verdict = judge_collision(result, NO_MODEL)
    assert verdict is not None
    assert (verdict.fault, verdict.culpable) == ("other", "car")
    assert (verdict.rss_fault, verdict.rss_responsible) == ("other", "car")
    assert verdict.time == pytest.approx(contact_time(2.0))
    assert "car is culpable" in verdict.reasoning


def test_a_judge_with_the_intuitive_gamma_blames_a_car_that_does_not_brake():
    # constant speed into a stopped ego: the even split cannot tell (both constraints read the
    # same), a γ that gives the car behind the burden of car following can
    result = rear_ended_ego(accel=0.0)
    assert result.collision_time == pytest.approx(contact_time(0.0))
    assert judge_collision(result, NO_MODEL).fault == "unclear"
    intuitive = CollisionJudge(ahead_gamma, ForensicsConfig(), "intuitive")
    verdict = judge_collision(result, intuitive)
    assert (verdict.fault, verdict.rss_fault) == ("other", "other")
    assert verdict.margin > 0.5


def test_ego_rear_ending_a_stopped_car_is_ego_at_fault():
    verdict = judge_collision(ego_rear_ends(), NO_MODEL)
    assert (verdict.fault, verdict.culpable) == ("ego", "ego")
    assert verdict.rss_fault == "ego"


def test_no_collision_no_verdict_and_overlap_at_start_is_unclear():
    assert judge_collision(no_collision(), NO_MODEL) is None
    verdict = judge_collision(preexisting(), NO_MODEL)
    assert verdict.time == 0.0 and verdict.fault == "unclear" and verdict.rss_fault == "unclear"


@pytest.fixture(scope="module")
def four():
    """Four scenarios with known verdicts: other at fault, ego at fault, unclear, none."""
    return [rear_ended_ego(), ego_rear_ends(), preexisting(), no_collision()]


def test_fault_rates_sum_to_the_collision_rate(four):
    results = {"none": four, "even_split": four[::-1]}
    verdicts = judge_collisions(results, NO_MODEL)
    summary = closed_loop_summary(results, None, verdicts, NO_MODEL)
    for method in results:
        m = summary["methods"][method]
        # the overlap at the start is counted apart: 2 collisions among the 3 other scenarios
        assert (m["starts_in_collision"], m["collision_scenarios"]) == (1, 3)
        assert m["collision_rate"] == pytest.approx(2 / 3)
        for judge in ("ra_cbf", "rss"):
            keys = FAULT_KEYS[judge]
            assert m[keys["ego"]] == m[keys["other"]] == pytest.approx(1 / 3)
            assert m[keys["unclear"]] == 0.0
            assert sum(m[k] for k in keys.values()) == pytest.approx(m["collision_rate"])
    assert "even split" in summary["judge"]["gamma"]


def test_a_scenario_starting_in_collision_is_flagged_by_the_rollout(four):
    assert [r.starts_in_collision for r in four] == [False, False, True, False]
    assert four[2].collided and four[2].collision_time == 0.0


def test_unjudged_summary_leaves_the_split_empty(four):
    summary = closed_loop_summary({"none": four}, None)
    assert summary["methods"]["none"]["ego_at_fault_collision_rate"] is None
    assert "judge" not in summary


def test_scenarios_csv_has_the_verdict_of_each_scenario(four, tmp_path):
    results = {"none": four}
    write_scenario_csv(results, tmp_path / "s.csv", judge_collisions(results, NO_MODEL))
    rows = list(csv.DictReader((tmp_path / "s.csv").read_text().splitlines()))
    assert [r["fault"] for r in rows] == ["other", "ego", "unclear", ""]
    assert [r["rss_fault"] for r in rows] == ["other", "ego", "unclear", ""]
    assert [r["culpable"] for r in rows] == ["car", "ego", "unclear", ""]
    assert [r["starts_in_collision"] for r in rows] == ["0.0000", "0.0000", "1.0000", "0.0000"]
    for r in rows:
        if r["starts_in_collision"] == "1.0000":  # out of the rates: no split
            assert all(r[k] == "" for k in FAULT_KEYS["ra_cbf"].values())
            continue
        split = sum(float(r[k]) for k in FAULT_KEYS["ra_cbf"].values())
        assert split == int(r["collided"])
    assert rows[0]["other_at_fault_collision_rate"] == "1.0000"


def test_judging_does_not_need_the_map_or_the_other_agents():
    # the judged pair is found on the two agents alone: far-away extra agents change nothing
    base = logged("ego", "car", 2.0)
    u = np.zeros((3, STEPS, 2))
    u[1, :, 0] = 2.0
    x0 = [[22.0, 0.0, 0.0, 0.0], [0.0, 0.0, 10.0, 0.0], [-300.0, 50.0, 5.0, 0.0]]
    crowded = make_scene("log", ["ego", "car", "far"], x0, u, straight_map())
    a = judge_collision(rollout(base, hold_still, others="replay"), NO_MODEL)
    b = judge_collision(rollout(crowded, hold_still, others="replay"), NO_MODEL)
    assert (a.fault, a.time) == (b.fault, b.time)
    assert a.margin == pytest.approx(b.margin)


def test_judge_uses_even_split_without_a_model():
    assert NO_MODEL.gamma_fn is even_split
    assert "no --model" in NO_MODEL.gamma
