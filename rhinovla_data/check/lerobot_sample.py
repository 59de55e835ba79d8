"""The rule "loadable by LeRobotDataset": lerobot itself opens the dataset and reads a sample of it.

lerobot's reader is the client the contract is for, so it opens the dataset (metadata, features,
the data of the sampled episodes) and decodes the first and last item (every camera) of the
first, middle and last episode. The frames of EVERY episode are decoded by our own reader
(check/video.py) on a fixed pool: lerobot 0.6 decodes each item's cameras on a new thread pool
(dataset_reader._query_videos), whose malloc arenas keep what they freed, so reading every
episode through it made the validator's memory grow with the dataset (bench/results/memory.md).
"""

from __future__ import annotations

from pathlib import Path

from rhinovla_data.check.report import ValidationReport
from rhinovla_data.contract import heap
from rhinovla_data.sources.media import video_backend

LOADABLE = "loadable by LeRobotDataset"


def sample_episodes(n: int) -> list[int]:
    """The episodes lerobot reads: first, middle and last."""
    return sorted({0, n // 2, n - 1}) if n > 0 else []


def check_lerobot_sample(report: ValidationReport, root: Path, episodes: int, *, decode: bool) -> int:
    """Open the dataset with LeRobotDataset on the sample (decode: read its first/last items); returns the items read."""
    read = 0
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        sample = sample_episodes(episodes)
        ds = LeRobotDataset(f"rhinovla/{root.name}", root=root, episodes=sample or None, video_backend=video_backend())
        if decode and len(ds):
            at = 0  # the filtered dataset's rows: the sampled episodes' frames in order
            for e in sample:
                length = int(ds.meta.episodes[e]["length"])
                for r in sorted({at, at + length - 1}):
                    ds[r]
                    read += 1
                at += length
    except Exception as err:  # the rule is exactly "lerobot can load and decode it"
        report.add(LOADABLE, str(root), f"{type(err).__name__}: {err}")
    heap.trim()  # what lerobot's loading and its decoder threads freed, before the streamed rules
    return read
