"""Open an exported dataset the way the reference trainer's loader opens it, under ITS lerobot.

Run inside a client environment (tests/clients/conftest.py), never the project's: it imports only
that environment's lerobot, numpy, pandas and yaml. What it does is what the loader does, read at
HUIXI-AI/RhinoVLA@83fb32a8080e2d193a26c102628f9e07fe401da3:rhinovla/dataloader/lerobot_native72.py
(`LeRobotNative72Dataset.__init__` / `__getitem__`; nothing of that code is copied):

- the mapping's `datasets[]` entry by `dataset_id`; `LeRobotDataset(repo_id=..., root=...,
  episodes=None, delta_timestamps={action_source: [k / fps for k < action_horizon]},
  video_backend="pyav", tolerance_s=1 / fps - 1e-4)`;
- video features not among the mapping's views are popped from `meta.features` (with
  `--no-decode` every one is: that environment's torchvision has no VideoReader);
- the `sampling.valid_chunk_start_key` column read from the Arrow table of `hf_dataset`; its 1s
  are the chunk starts, and none is an error ("no valid chunk starts");
- each checked start: `action` is (H, D) with no `action_is_pad`, the mapped views are (3, h, w),
  the state and action source indices of `native_joint_groups` exist and hold finite values;
- `meta/episode_segments.parquet` has the segment table's columns.

`--open ROOT` only tries `LeRobotDataset(root=ROOT)` and reports the error it raises (None when it
opens). Prints one JSON line: {"lerobot", "torch", "datasets": {id: report}, "opened": {root: error}}.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import yaml


def check(mapping_path: str, dataset_id: str, decode: bool, samples: int) -> dict:
    import pandas as pd
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    raw = yaml.safe_load(Path(mapping_path).read_text(encoding="utf-8"))
    entry = next(d for d in raw["datasets"] if d["dataset_id"] == dataset_id)
    m = {**raw, **entry}
    fps, horizon = int(m.get("fps", 30)), int(m.get("action_horizon", 30))
    action_key, state_key = m.get("action_source", "action"), m.get("state_source", "observation.state")
    ds = LeRobotDataset(
        repo_id=m["repo_id"], root=m["root"], episodes=None,
        delta_timestamps={action_key: [k / float(fps) for k in range(horizon)]},
        video_backend="pyav", tolerance_s=1.0 / float(fps) - 1e-4,
    )
    views = [v["key"] for v in m.get("views") or []]
    keep = set(views) if decode else set()
    for key in [k for k in ds.meta.video_keys if k not in keep]:
        ds.meta.features.pop(key, None)
    key = (m.get("sampling") or {}).get("valid_chunk_start_key", "valid_chunk_start")
    valid = np.asarray(ds.hf_dataset.data.column(key).to_numpy(zero_copy_only=False)).reshape(-1)
    starts = np.flatnonzero(valid == 1)
    if not len(starts):
        raise SystemExit(f"no valid chunk starts in {m['root']}")
    picked = sorted({int(starts[int(i)]) for i in np.linspace(0, len(starts) - 1, min(samples, len(starts)))})
    state_idx = [i for g in m["native_joint_groups"] if g.get("state_source") != "none" for i in g["state_source_indices"]]
    action_idx = [i for g in m["native_joint_groups"] for i in g["action_source_indices"]]
    shapes, tasks = {}, set()
    for i in picked:
        item = ds[i]
        a, s = item[action_key], item[state_key]
        assert a.ndim == 2 and tuple(a.shape)[0] == horizon, (i, tuple(a.shape))
        pad = item.get(f"{action_key}_is_pad")
        assert pad is None or not bool(torch.as_tensor(pad).any()), f"start {i}: padded chunk"
        assert all(math.isfinite(float(x)) for x in s[state_idx]) and bool(torch.isfinite(a[:, action_idx]).all()), i
        for v in keep:
            shapes[v] = list(item[v].shape)
        tasks.add(str(item["task"]))
    seg = pd.read_parquet(Path(m["root"]) / "meta" / "episode_segments.parquet")
    return {
        "frames": ds.num_frames, "episodes": ds.num_episodes, "features": sorted(ds.meta.features),
        "valid_column": valid.tolist(), "checked": picked, "view_shapes": shapes, "tasks": sorted(tasks),
        "segments": seg[["episode_index", "segment_index", "start_frame", "end_frame", "skill", "action_text"]].to_dict("records"),
    }


def try_open(root: str) -> str | None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    try:
        LeRobotDataset(repo_id="local/probe", root=root, video_backend="pyav")
    except Exception as err:  # noqa: BLE001 - the error is the report
        return f"{type(err).__name__}: {err}"
    return None


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--check", nargs=2, action="append", default=[], metavar=("MAPPING", "DATASET_ID"))
    p.add_argument("--open", action="append", default=[], metavar="ROOT")
    p.add_argument("--no-decode", action="store_true")
    p.add_argument("--samples", type=int, default=6)
    args = p.parse_args()

    import lerobot
    import torch

    print(json.dumps({
        "lerobot": lerobot.__version__, "torch": torch.__version__,
        "datasets": {i: check(m, i, not args.no_decode, args.samples) for m, i in args.check},
        "opened": {r: try_open(r) for r in args.open},
    }))


if __name__ == "__main__":
    main()
