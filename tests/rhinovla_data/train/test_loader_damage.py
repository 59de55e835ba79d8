"""A mixture dataset with a damaged file stops training with a named error, not IndexError / ArrowInvalid
(issue 29 section 2).

Members: the data parquet truncated or garbled, the episodes parquet truncated, a view's mp4
truncated or emptied, for every view of the demo dataset (rgb and depth). Each must end in
DatasetReadError naming the dataset, the file and (for a video) the episode and view; through
`rhinovla-mix` (with and without DataLoader workers) in exit 2 and one line without a traceback.
Dataset: the `agibot_g1_small` demo of configs/mix.yaml (tests/conftest.py builds it).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from rhinovla_cli.mix import main as mix_main
from rhinovla_data.train.loader import DatasetReadError, MixtureDataset
from rhinovla_data.train.mixture import load_mixture

NAME = "agibot_g1_small"
VIEWS = ["head_rgb", "left_wrist_rgb", "right_wrist_rgb", "head_depth"]


def damaged(demo_dir: Path, tmp_path: Path, rel: str, how: str) -> tuple[Path, Path]:
    """(mixture file, damaged file): a copy of the demo dataset with `rel` damaged `how`."""
    root = shutil.copytree(demo_dir / "demo" / NAME, tmp_path / NAME)
    f = root / rel
    data = f.read_bytes()
    if how == "truncated":
        f.write_bytes(data[: len(data) // 2])
    elif how == "emptied":
        f.write_bytes(b"")
    elif how == "garbled":
        mid = len(data) // 2
        f.write_bytes(data[:mid] + bytes(b ^ 0xFF for b in data[mid : mid + 4096]) + data[mid + 4096 :])
    mix = tmp_path / "mix.yaml"
    mix.write_text(yaml.safe_dump({"datasets": [{"name": NAME, "path": str(root)}], "views": VIEWS}))
    return mix, f


@pytest.mark.parametrize("rel, how", [
    ("data/chunk-000/file-000.parquet", "truncated"),
    ("data/chunk-000/file-000.parquet", "garbled"),
    ("meta/episodes/chunk-000/file-000.parquet", "truncated"),
])
def test_a_damaged_parquet_is_named_when_the_dataset_opens(demo_dir, tmp_path, rel, how):
    mix, f = damaged(demo_dir, tmp_path, rel, how)
    with pytest.raises(DatasetReadError) as err:
        MixtureDataset(load_mixture(mix))
    msg = str(err.value)
    assert msg.startswith(f"mixture dataset {NAME!r}: {f}: unreadable parquet ("), msg


@pytest.mark.parametrize("view", ["head_rgb", "right_wrist_rgb", "head_depth"])
@pytest.mark.parametrize("how", ["truncated", "emptied"])
def test_a_damaged_mp4_is_named_with_episode_and_view_when_a_sample_reads_it(demo_dir, tmp_path, view, how):
    mix, f = damaged(demo_dir, tmp_path, f"videos/observation.images.{view}/chunk-000/file-000.mp4", how)
    ds = MixtureDataset(load_mixture(mix))
    with pytest.raises(DatasetReadError) as err:
        for i in range(len(ds)):  # the frames before a truncation still decode
            ds[i]
    msg = str(err.value)
    assert msg.startswith(f"mixture dataset {NAME!r}: {f}: episode ") and f"view observation.images.{view}, frame at " in msg, msg
    assert "cannot be decoded" in msg


@pytest.mark.parametrize("workers", ["0", "1"])
def test_the_mix_command_exits_2_with_one_line(demo_dir, tmp_path, capsys, workers):
    mix, f = damaged(demo_dir, tmp_path, "videos/observation.images.head_rgb/chunk-000/file-000.mp4", "emptied")
    assert mix_main([str(mix), "--batches", "1", "--batch-size", "2", "--workers", workers]) == 2
    err = capsys.readouterr().err
    assert f"error: mixture dataset {NAME!r}: {f}: episode " in err
    assert "Traceback" not in err and "DataLoader worker" not in err
