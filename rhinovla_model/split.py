"""A deterministic held-out split of a mixture's EPISODES, and the training / held-out rows it leaves.

    split = episode_split(ds, fraction=0.2)      # ds: rhinovla_data.train.loader.MixtureDataset
    split.held_out["agibot_g1"]                  # [700004]: episode indices of that dataset held out
    train = RowSubset(ds, split.train_rows)      # what the trainer samples from; split.held_rows for evaluation

Per dataset, the episodes are ranked by sha256("<dataset name>:<episode index>") and the first
round(fraction * n) are held out (at least one when the dataset has two episodes or more and fraction > 0;
none of a one-episode dataset, which would otherwise have nothing to train on). The rank depends on the
dataset's name and the episode's index only, never on the order of the files, the seed or the machine, so
the trainer and `rhinovla-train eval` find the same episodes; every frame of a held-out episode is held out
(a chunk never mixes the two sides, since chunks stop at their episode's end).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np
from torch.utils.data import Dataset


def held_out_episodes(name: str, episodes: list[int], fraction: float) -> list[int]:
    """The episodes of dataset `name` held out at `fraction` (sorted)."""
    eps = sorted({int(e) for e in episodes})
    if fraction <= 0 or len(eps) < 2:
        return []
    k = min(len(eps) - 1, max(1, round(fraction * len(eps))))
    rank = sorted(eps, key=lambda e: hashlib.sha256(f"{name}:{e}".encode()).hexdigest())
    return sorted(rank[:k])


@dataclass
class EpisodeSplit:
    fraction: float
    held_out: dict[str, list[int]]  # dataset name -> held-out episode indices
    train_rows: list[np.ndarray] = field(repr=False)  # per dataset: MixtureDataset flat indices of its training frames
    held_rows: list[np.ndarray] = field(repr=False)  # per dataset: those of its held-out frames

    def to_dict(self) -> dict:
        return {"fraction": self.fraction, "held_out_episodes": self.held_out,
                "train_frames": [int(len(r)) for r in self.train_rows], "held_out_frames": [int(len(r)) for r in self.held_rows]}


def episode_split(ds, fraction: float) -> EpisodeSplit:
    """Split every dataset of a MixtureDataset `ds` (its tables' `episode` columns) by episode."""
    held, train_rows, held_rows = {}, [], []
    for i, t in enumerate(ds.tables):
        name = t.mix.name
        out = held_out_episodes(name, np.unique(t.episode).tolist(), fraction)
        held[name] = out
        is_held = np.isin(t.episode, out)
        base = int(ds.offsets[i])
        train_rows.append(base + np.flatnonzero(~is_held))
        held_rows.append(base + np.flatnonzero(is_held))
    return EpisodeSplit(fraction, held, train_rows, held_rows)


class RowSubset(Dataset):
    """Some rows of a MixtureDataset, per dataset: flat index k of the subset = rows[k] of the full dataset.

    Its `sizes` (frames per dataset) feed a MixtureSampler, whose flat indices are this subset's."""

    def __init__(self, ds, rows: list[np.ndarray]):
        self.ds = ds
        self.rows = np.concatenate(rows).astype(np.int64) if rows else np.zeros(0, np.int64)
        self.sizes = [int(len(r)) for r in rows]

    def __len__(self) -> int:
        return int(len(self.rows))

    def __getitem__(self, k: int):
        return self.ds[int(self.rows[int(k)])]
