"""Compare two ``racbf evaluate`` output folders number by number.

    python bench/diff_results.py BEFORE AFTER [--tolerance 0]

Reads ``closed_loop.json``, ``scenarios.csv`` and ``collisions.json`` of both folders and
prints every value that differs (numbers by more than ``--tolerance``, anything else when not
equal); exits 1 when any does.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path


def flatten(value: object, prefix: str = "") -> dict[str, object]:
    """Nested dicts and lists as ``{"a.b[2]": leaf}``."""
    if isinstance(value, dict):
        out: dict[str, object] = {}
        for key, item in value.items():
            out.update(flatten(item, f"{prefix}.{key}" if prefix else str(key)))
        return out
    if isinstance(value, list):
        out = {}
        for k, item in enumerate(value):
            out.update(flatten(item, f"{prefix}[{k}]"))
        return out
    return {prefix: value}


def number(value: object) -> float | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return None
    return None


def differences(before: dict, after: dict, tolerance: float) -> list[str]:
    out = []
    for key in sorted(set(before) | set(after)):
        a, b = before.get(key, "<missing>"), after.get(key, "<missing>")
        x, y = number(a), number(b)
        if x is not None and y is not None:
            same = (math.isnan(x) and math.isnan(y)) or abs(x - y) <= tolerance
            if not same:
                out.append(f"{key}: {a} -> {b} (Δ {y - x:.3g})")
        elif a != b:
            out.append(f"{key}: {a!r} -> {b!r}")
    return out


def csv_rows(path: Path) -> dict[str, object]:
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    return flatten({f"{r['method']}/{r['scenario_id']}": r for r in rows})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--tolerance", type=float, default=0.0)
    args = parser.parse_args()
    found = 0
    for name in ("closed_loop.json", "collisions.json", "scenarios.csv"):
        if not (args.before / name).is_file() or not (args.after / name).is_file():
            print(f"{name}: missing in one folder")
            found += 1
            continue
        if name.endswith(".csv"):
            a, b = csv_rows(args.before / name), csv_rows(args.after / name)
        else:
            a = flatten(json.loads((args.before / name).read_text()))
            b = flatten(json.loads((args.after / name).read_text()))
        diff = differences(a, b, args.tolerance)
        print(f"{name}: {len(a)} values, {len(diff)} differ")
        for line in diff:
            print(f"  {line}")
        found += len(diff)
    sys.exit(1 if found else 0)


if __name__ == "__main__":
    main()
