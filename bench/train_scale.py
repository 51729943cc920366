"""Training memory and speed as the corpus grows: 1 epoch of `racbf train` on K copies.

The prepared directories given (``racbf data prepare`` output, with their ``samples/``) are
replicated K times without copying any data: each copy is a folder of links to the scene files
and sample shards, with the recordings renamed per copy (so the split holds out recordings of
every copy alike). Each K trains in a fresh process with the default config for one epoch, which
prints its peak resident memory (``VmHWM``) and the training epoch's pairs per second of wall
time and of the process's CPU time (the steadier figure on a shared machine); the figures are
compared with those of the first K in the same run.

    python bench/train_scale.py --data real_sn --data real_cr --data real_av2 [--copies 1 4 16]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import json, sys, time
from pathlib import Path
import lightning as L
from racbf.learn.config import TrainConfig
from racbf.learn.train import fit_prepared

class Clock(L.Callback):
    def on_train_epoch_start(self, trainer, module):
        self.start, self.cpu = time.perf_counter(), time.process_time()
    def on_train_epoch_end(self, trainer, module):
        self.seconds = time.perf_counter() - self.start
        self.cpu = time.process_time() - self.cpu

args = json.loads(sys.argv[1])
clock = Clock()
started = time.perf_counter()
metrics = fit_prepared([Path(d) for d in args["data"]], Path(args["out"]), TrainConfig(),
                       epochs=1, progress=False, callbacks=[clock])
total = time.perf_counter() - started
hwm = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM"))
print(json.dumps({"peak_kib": hwm, "epoch_s": clock.seconds, "epoch_cpu_s": clock.cpu,
                  "total_s": total,
                  "train_pairs": metrics["train_constraints"] // 2,
                  "val_pairs": metrics["validation_constraints"] // 2}))
"""


def replicate(data: list[Path], copies: int, root: Path) -> list[Path]:
    """``copies`` linked copies of every prepared directory of ``data`` under ``root``."""
    out = []
    for c in range(copies):
        for d in data:
            folder = root / f"{d.name}.copy{c}"
            folder.mkdir(parents=True)
            for name in ("scenes", "samples"):
                os.symlink((d / name).resolve(), folder / name)
            summary = json.loads((d / "summary.json").read_text())
            for entry in summary["files"]:
                entry["recording"] = f"copy{c}/{entry.get('recording') or entry['scene_id']}"
            (folder / "summary.json").write_text(json.dumps(summary))
            out.append(folder)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, action="append", required=True)
    parser.add_argument("--copies", type=int, nargs="+", default=[1, 4, 16])
    args = parser.parse_args()
    for d in args.data:
        if not (d / "samples" / "manifest.json").is_file():
            raise SystemExit(f"{d}: no samples/ (prepare it with `racbf data prepare`)")
    base = None
    with tempfile.TemporaryDirectory(prefix="train_scale_") as tmp:
        for k in args.copies:
            folders = replicate(args.data, k, Path(tmp) / f"x{k}")
            child = {"data": [str(f) for f in folders], "out": str(Path(tmp) / f"run{k}")}
            done = subprocess.run(
                [sys.executable, "-c", CHILD, json.dumps(child)],
                capture_output=True,
                text=True,
                check=False,
            )
            if done.returncode != 0:
                raise SystemExit(f"{k} copies failed:\n{done.stderr[-3000:]}")
            fig = json.loads(done.stdout.strip().splitlines()[-1])
            rate = fig["train_pairs"] / fig["epoch_s"]
            cpu_rate = fig["train_pairs"] / fig["epoch_cpu_s"]
            base = base or (fig["peak_kib"], rate, cpu_rate)
            print(
                f"{k:3d} copies: {fig['train_pairs']:9d} training pairs, peak RSS "
                f"{fig['peak_kib'] / 1024:7.0f} MiB ({fig['peak_kib'] / base[0]:.2f}×), "
                f"epoch {fig['epoch_s']:7.1f} s, {rate:9.0f} pairs/s ({rate / base[1]:.2f}×), "
                f"{cpu_rate:9.0f} pairs per CPU s ({cpu_rate / base[2]:.2f}×), "
                f"run {fig['total_s']:.1f} s",
                flush=True,
            )


if __name__ == "__main__":
    main()
