"""Collisions with pedestrians and cyclists in the closed loop, per method, and their verdicts.

Reads the ``scenarios.csv`` of a ``racbf evaluate`` run on logged windows and the same source
(for the type of each collided agent, by scenario and agent id) and prints, per method, the
scenarios that do not start in collision, the collisions, those with a vulnerable road user
(pedestrian or cyclist) and the RA-CBF verdicts on them (ego / other / unclear):

    racbf evaluate --model RUN --source scenarionet --path ../shared/data/scenarionet/nuscenes \\
        --methods none,worst_case,even_split,learned --gifs 0 --out ev
    python bench/experiments/vru_collisions.py --run ev --source scenarionet \\
        --path ../shared/data/scenarionet/nuscenes
"""

from __future__ import annotations

import argparse
import csv
from collections import Counter
from pathlib import Path

from racbf.data import load_scenes

VULNERABLE = ("pedestrian", "cyclist")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="racbf evaluate --out folder")
    parser.add_argument("--source", required=True)
    parser.add_argument("--path", required=True)
    args = parser.parse_args()
    types = {
        s.scene_id: dict(zip(s.agent_ids, s.agent_types, strict=True))
        for s in load_scenes(args.source, args.path)
    }
    with (args.run / "scenarios.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    print(
        "| method | scenarios | collisions | with a pedestrian or cyclist | "
        "RA-CBF verdicts on those (ego / other / unclear) |"
    )
    print("|---|---|---|---|---|")
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method and r["starts_in_collision"] != "1.0000"]
        collided = [r for r in mine if r["collided"] == "1"]
        vulnerable = [
            r
            for r in collided
            if types.get(r["scenario_id"], {}).get(r["collision_with"]) in VULNERABLE
        ]
        faults = Counter(r["fault"] or "unjudged" for r in vulnerable)
        print(
            f"| {method} | {len(mine)} | {len(collided)} | {len(vulnerable)} | "
            f"{faults['ego']} / {faults['other']} / {faults['unclear']} |"
        )


if __name__ == "__main__":
    main()
