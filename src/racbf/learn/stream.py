"""Batches of pair samples streamed from shards (:mod:`racbf.learn.shards`) with a shuffle buffer.

A batch holds every pair of ``steps_per_batch`` (scene, step) groups, so an agent's raster at a
step is rendered and encoded once for all of its pairs. An epoch reads the shards one at a
time (in an order drawn from ``seed + epoch`` when shuffling) and passes their groups through a
buffer of ``buffer_groups`` groups that emits a random one for each one it takes in: memory is
bounded by the buffer and one shard, whatever the corpus. A corpus whose groups all fit in the
buffer is read in order and permuted whole (``torch.randperm`` of ``seed + epoch``, groups
ordered by scene and step).

Several processes (DDP ranks, DataLoader workers) read the same stream and each keeps every
``n``-th group of it (``n`` the processes in all): in training, the stream is cut to a multiple of
``n`` so that every rank takes as many optimizer steps, and optimizer step ``b`` of ``n`` ranks
with ``steps_per_batch`` groups each sees the groups that step ``b`` of one process with
``n · steps_per_batch`` groups would.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from racbf.data.scene import Scene
from racbf.learn.dataset import Split, quantize_raster
from racbf.learn.shards import FLOAT_FIELDS, Samples, read_shard

INT_FIELDS = ("scene", "t", "agent_i", "agent_j")
MAX_RASTERIZERS = 64  # scenes whose rasterizer (and loaded scene) one process keeps


@dataclass(frozen=True)
class Part:
    """One samples folder of the training data: its scene 0 is scene ``offset`` of the whole,
    and its type code ``k`` is the whole's ``type_map[k]``."""

    samples: Samples
    offset: int
    type_map: np.ndarray


class PairStream(torch.utils.data.IterableDataset):
    """Batches (dicts of tensors, see :meth:`collate`) of one side of a split.

    Args:
        parts: the samples folders.
        split: the validation split; ``held`` chooses its validation side.
        shuffle: draw the shard order and pass the groups through the shuffle buffer.
        deal: share the stream among DDP ranks (and DataLoader workers); off for the final
            figures, which one process computes.
        raster, scene_of, cache_mb: raster geometry (None: no rasters), the scene of a global
            scene index, and the MiB of rendered uint8 rasters kept for later epochs.
    """

    def __init__(
        self,
        parts: Sequence[Part],
        split: Split,
        held: bool,
        steps_per_batch: int,
        seed: int,
        shuffle: bool,
        buffer_groups: int,
        *,
        deal: bool = True,
        num_workers: int = 0,
        raster=None,
        scene_of: Callable[[int], Scene] | None = None,
        cache_mb: float = 0.0,
    ):
        self.parts, self.split, self.held = list(parts), split, held
        self.steps_per_batch, self.seed, self.shuffle = steps_per_batch, seed, shuffle
        self.buffer_groups, self.deal, self.num_workers = buffer_groups, deal, num_workers
        self.raster, self.scene_of = raster, scene_of
        self.cache_bytes = int(cache_mb * 2**20)
        # shared memory: a loader's persistent workers read the epoch the main process sets
        self._epoch = multiprocessing.RawValue("q", 0)
        self.groups = self._count_groups()
        self._rasterizers: dict[int, object] = {}
        self._cache: dict[tuple[int, int, int], torch.Tensor] = {}
        self._cached_bytes = 0

    @property
    def epoch(self) -> int:
        """The epoch whose order the next pass draws (``seed + epoch``)."""
        return int(self._epoch.value)

    def set_epoch(self, epoch: int) -> None:
        self._epoch.value = epoch

    def _count_groups(self) -> int:
        """Groups on this side: from the manifests for a recording split, else by one pass."""
        if self.split.kind == "recording":
            total = 0
            for part in self.parts:
                index = np.arange(part.samples.num_scenes) + part.offset
                mine = self.split.held_out(index, np.zeros(len(index))) == self.held
                total += int(part.samples.scene_groups[mine].sum())
            return total
        return sum(1 for _ in self._groups(np.random.default_rng(0), shuffle=False))

    def _shares(self) -> tuple[int, int]:
        """(this process's share, shares in all) of the stream."""
        if not self.deal:
            return 0, 1
        rank, world = 0, 1
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            rank, world = torch.distributed.get_rank(), torch.distributed.get_world_size()
        info = torch.utils.data.get_worker_info()
        workers, worker = (1, 0) if info is None else (info.num_workers, info.id)
        return rank * workers + worker, world * workers

    def _world(self) -> tuple[int, int]:
        """(ranks, DataLoader workers per rank)."""
        world = 1
        if self.deal and torch.distributed.is_available() and torch.distributed.is_initialized():
            world = torch.distributed.get_world_size()
        return world, max(self.num_workers, 1) if self.deal else 1

    def _kept(self) -> int:
        """Groups of the stream that are used: in training, a multiple of the shares."""
        world, workers = self._world()
        n = world * workers
        return self.groups - self.groups % n if self.shuffle else self.groups

    def __len__(self) -> int:
        """Batches of this rank (all its DataLoader workers)."""
        world, workers = self._world()
        n, kept = world * workers, self._kept()
        rank = 0
        if self.deal and torch.distributed.is_available() and torch.distributed.is_initialized():
            rank = torch.distributed.get_rank()
        total = 0
        for worker in range(workers):
            share = rank * workers + worker
            mine = (kept - share + n - 1) // n
            total += -(-mine // self.steps_per_batch)
        return total

    def __iter__(self) -> Iterator[dict]:
        share, shares = self._shares()
        rng = np.random.default_rng(self.seed + self.epoch)
        kept = self._kept()
        batch: list[np.ndarray] = []
        for k, group in enumerate(self._buffered(rng)):
            if k >= kept:
                break
            if k % shares != share:
                continue
            batch.append(group)
            if len(batch) == self.steps_per_batch:
                yield self.collate(np.concatenate(batch))
                batch = []
        if batch:
            yield self.collate(np.concatenate(batch))

    def _buffered(self, rng: np.random.Generator) -> Iterator[np.ndarray]:
        if not self.shuffle:
            yield from self._groups(rng, shuffle=False)
            return
        if self.groups <= self.buffer_groups:  # all of it fits: one permutation of the whole
            every = list(self._groups(rng, shuffle=False))
            generator = torch.Generator().manual_seed(self.seed + self.epoch)
            for k in torch.randperm(len(every), generator=generator).tolist():
                yield every[k]
            return
        buffer: list[np.ndarray] = []
        for group in self._groups(rng, shuffle=True):
            if len(buffer) < self.buffer_groups:
                buffer.append(group)
                continue
            k = int(rng.integers(len(buffer)))
            buffer[k], group = group, buffer[k]
            yield group
        for k in rng.permutation(len(buffer)):
            yield buffer[k]

    def read_groups(self) -> Iterator[np.ndarray]:
        """The (scene, step) groups of this side in order (shard by shard, scene by scene,
        step by step), unshuffled and undealt."""
        return self._groups(np.random.default_rng(0), shuffle=False)

    def _groups(self, rng: np.random.Generator, shuffle: bool) -> Iterator[np.ndarray]:
        """The (scene, step) groups of this side, shard by shard, as structured arrays with
        global scene indices and type codes."""
        shards = [
            (p, k) for p, part in enumerate(self.parts) for k in range(len(part.samples.shards))
        ]
        order = rng.permutation(len(shards)) if shuffle else range(len(shards))
        for s in order:
            p, k = shards[s]
            part = self.parts[p]
            records = read_shard(part.samples, k)
            records["scene"] += part.offset
            for name in ("type_i", "type_j"):
                records[name] = part.type_map[records[name]]
            mine = self.split.held_out(records["scene"], records["time"]) == self.held
            records = records[mine]
            if not len(records):
                continue
            key = records["scene"] * (int(records["t"].max()) + 1) + records["t"]
            cuts = np.flatnonzero(np.diff(key)) + 1
            for group in np.split(records, cuts):
                yield group.copy()

    def collate(self, records: np.ndarray) -> dict[str, torch.Tensor | None]:
        """A batch of ``[B]`` rows: the fields of :class:`racbf.learn.dataset.PairSamples`
        (int64 / float32 tensors), ``time`` ``[B]`` float64, ``type_i`` / ``type_j`` ``[B]``
        type codes, ``rasters`` ``[K, C, H, W]`` of the K unique (scene, agent, step) keys
        (None without raster) and ``raster_i``, ``raster_j`` ``[B]`` indices into them."""
        out: dict[str, torch.Tensor | None] = {
            name: torch.from_numpy(records[name].copy())
            for name in (*INT_FIELDS, *FLOAT_FIELDS, "time")
        }
        for name in ("type_i", "type_j"):
            out[name] = torch.from_numpy(records[name].astype(np.int64))
        n = len(records)
        if self.raster is None:
            zeros = torch.zeros(n, dtype=torch.long)
            out.update(rasters=None, raster_i=zeros, raster_j=zeros.clone())
            return out
        rasters, raster_i, raster_j = self.render(records)
        out.update(rasters=rasters, raster_i=raster_i, raster_j=raster_j)
        return out

    def render(self, records: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Unique rasters of a batch (the agent-j channel empty, see
        :meth:`racbf.data.raster.SceneRasterizer.render`), float in [0, 1] after
        :func:`racbf.learn.dataset.quantize_raster`, and each pair's two indices into them."""
        n = len(records)
        scene, t = np.tile(records["scene"], 2), np.tile(records["t"], 2)
        agent = np.concatenate((records["agent_i"], records["agent_j"]))
        keys = torch.from_numpy(np.stack((scene, agent, t), axis=1))
        unique, inverse = torch.unique(keys, dim=0, return_inverse=True)
        wanted = [tuple(k) for k in unique.tolist()]
        fresh = self._render_missing([k for k in wanted if k not in self._cache])
        images = torch.stack([self._cache[k] if k in self._cache else fresh[k] for k in wanted])
        return images.to(torch.float32) / 255.0, inverse[:n], inverse[n:]

    def _render_missing(self, keys: list[tuple[int, int, int]]) -> dict:
        """Render ``keys`` (scene, agent, step) as uint8, caching them while the budget lasts."""
        out = {}
        for s in sorted({k[0] for k in keys}):
            mine = [k for k in keys if k[0] == s]
            agent = np.array([k[1] for k in mine])
            step = np.array([k[2] for k in mine])
            images = quantize_raster(self._rasterizer(s).render(agent, step))
            for key, image in zip(mine, images, strict=True):
                out[key] = image
                if self._cached_bytes + image.numel() <= self.cache_bytes:
                    self._cache[key] = image.clone()
                    self._cached_bytes += image.numel()
        return out

    def _rasterizer(self, scene_index: int):
        if scene_index not in self._rasterizers:
            from racbf.data.raster import SceneRasterizer

            if len(self._rasterizers) >= MAX_RASTERIZERS:
                self._rasterizers.pop(next(iter(self._rasterizers)))
            assert self.scene_of is not None, "a raster model needs its scenes"
            scene = self.scene_of(scene_index)
            self._rasterizers[scene_index] = SceneRasterizer(scene, self.raster)
        return self._rasterizers[scene_index]


class EpochOfStream(torch.utils.data.dataloader._InfiniteConstantSampler):
    """The sampler of a :class:`PairStream`'s DataLoader: Lightning calls a loader's
    ``sampler.set_epoch`` before every epoch (resumed ones included); this passes it on to the
    stream, so that an epoch's order depends on ``seed + epoch`` only."""

    def __init__(self, stream: PairStream):
        super().__init__()
        self.stream = stream

    def set_epoch(self, epoch: int) -> None:
        self.stream.set_epoch(epoch)


def stream_loader(stream: PairStream, num_workers: int) -> torch.utils.data.DataLoader:
    """DataLoader of the batches of ``stream``: ``num_workers`` processes render them, the same
    processes every epoch (their raster caches kept), each reading the epoch that
    :meth:`PairStream.set_epoch` set."""
    loader = torch.utils.data.DataLoader(
        stream, batch_size=None, num_workers=num_workers, persistent_workers=num_workers > 0
    )
    # the loader of an IterableDataset refuses a sampler argument; only its set_epoch is added
    object.__setattr__(loader, "sampler", EpochOfStream(stream))
    return loader
