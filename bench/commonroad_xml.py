"""CommonRoad XML parse time against the size of one huge token (a comment, an attribute).

    python bench/commonroad_xml.py [--sizes 8,16,32] [--repeats 1]

expat re-scans a token cut by a read boundary from its start: ElementTree's fixed 64 KiB reads
(``ET.parse(path)``, what commonroad-io does on its own) make a comment of n bytes cost
n² / 64 KiB, while :class:`racbf.data.sources.commonroad.GrowingReads` (reads that double)
keeps it linear. Each row: ``ET.parse`` both ways, then the whole reader
(``load_scenes("commonroad", ...)``, which parses through GrowingReads), in seconds, on a
hand-built two-car scenario (``tests/data/test_commonroad.py``) with the token added.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the tests' scenario writer

from racbf.data import load_scenes
from racbf.data.sources.commonroad import GrowingReads
from tests.data.test_commonroad import scenario_xml, straight


def timed(func, repeats: int) -> float:
    """Median wall time of ``func()`` over ``repeats`` runs, s."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        func()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def with_token(kind: str, size: int) -> str:
    """The two-car scenario with a comment, or an ``author`` attribute, of ``size`` bytes."""
    text = scenario_xml([straight(10), straight(11, x0=-15.0, y=3.5)])
    if kind == "attribute":
        return text.replace('author="racbf tests"', f'author="{"a" * size}"')
    head, rest = text.split("\n", 1)
    return f"{head}\n<!--{'x' * size}-->\n{rest}"


def growing_parse(path: Path) -> None:
    with GrowingReads(path) as reads:
        ET.parse(reads)  # type: ignore[arg-type]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="8,16,32", help="token sizes, MB (comma-separated)")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    print("| token | MB | ET.parse, 64 KiB reads (s) | ET.parse, growing reads (s) | reader (s) |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("comment", "attribute"):
            for mb in (int(v) for v in args.sizes.split(",")):
                path = Path(tmp) / f"{kind}_{mb}.xml"
                path.write_text(with_token(kind, mb << 20))
                fixed = timed(lambda p=path: ET.parse(p), args.repeats)
                growing = timed(lambda p=path: growing_parse(p), args.repeats)
                reader = timed(lambda p=path: load_scenes("commonroad", str(p)), args.repeats)
                print(f"| {kind} | {mb} | {fixed:.2f} | {growing:.2f} | {reader:.2f} |")
                path.unlink()


if __name__ == "__main__":
    main()
