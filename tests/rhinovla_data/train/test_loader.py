"""The training sample: identical to plain LeRobotDataset content, masks, loss weights, views, prompt."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from torch.utils.data import DataLoader

from rhinovla_data.contract.files import read_vector_columns
from rhinovla_data.contract.norm_stats import StatsError
from rhinovla_data.contract.schema import slot_space, view_registry
from rhinovla_data.train.loader import LeRobotMixtureDataset, MixtureDataset, batches_equal, collate, slot_weights
from rhinovla_data.train.mixture import load_mixture
from rhinovla_data.train.normalize import Normalizer
from rhinovla_data.train.sampler import MixtureSampler

REPO = Path(__file__).resolve().parents[3]
S = slot_space()
VIEWS = ["head_rgb", "left_wrist_rgb", "right_wrist_rgb", "head_depth"]




def write_mix(path: Path, demo_dir: Path, **top) -> Path:
    doc = {
        "horizon": 8, "image_size": 32, "views": VIEWS,
        "datasets": [{"name": n, "path": str(demo_dir / "demo" / n)} for n in ("agibot_g1", "agibot_g1_dexhand", "agibot_g1_small")],
        **top,
    }
    path.write_text(yaml.safe_dump(doc))
    return path



@pytest.fixture(scope="module")
def mix(demo_dir, tmp_path_factory):
    return load_mixture(write_mix(tmp_path_factory.mktemp("mix") / "mix.yaml", demo_dir, loss_weights={"grippers": 2.0, "base": 0.5}))


@pytest.fixture(scope="module")
def ours(mix):
    return MixtureDataset(mix)


def episode_bounds(ds: MixtureDataset, i: int) -> list[tuple[int, int]]:
    t = ds.tables[i]
    return sorted((t.ep_from[e], t.ep_to[e]) for e in t.ep_from)


@pytest.fixture(scope="module")
def probe_indices(ours) -> list[int]:
    """Episode starts, the last H frames of episodes (padding) and a spread of others, all datasets."""
    idx = set()
    for i in range(len(ours.tables)):
        for a, b in episode_bounds(ours, i):
            idx.update(int(ours.offsets[i]) + r for r in (a, a + 1, b - 8, b - 2, b - 1))
    idx.update(range(0, len(ours), 37))
    return sorted(idx)


def test_content_is_identical_to_plain_lerobot_dataset(mix, ours, probe_indices):
    base = LeRobotMixtureDataset(mix)
    assert len(base) == len(ours) == 428
    a = collate([ours[i] for i in probe_indices])
    b = collate([base[i] for i in probe_indices])
    assert batches_equal(a, b) == []
    assert set(a["images"]) == {f"observation.images.{v}" for v in VIEWS}


def test_sample_shapes_masks_and_exact_zeros(mix, ours):
    s = ours[5]
    H, V = mix.horizon, len(mix.views)
    assert s["state"].shape == (72,) and s["state"].dtype == torch.float32 and s["state_mask"].dtype == torch.bool
    assert s["actions"].shape == s["loss_mask"].shape == s["loss_weight"].shape == (H, 72)
    assert s["view_mask"].tolist() == [True] * V
    assert s["images"]["observation.images.head_rgb"].shape == (3, 32, 32) and s["images"]["observation.images.head_rgb"].dtype == torch.uint8
    assert s["images"]["observation.images.head_depth"].shape == (1, 32, 32) and s["images"]["observation.images.head_depth"].dtype == torch.float32
    # every sample: masked slots exactly zero, zero loss weight; reserved never supervised
    for i in range(0, len(ours), 11):
        s = ours[i]
        assert (s["state"][~s["state_mask"]] == 0).all()
        assert (s["loss_weight"][~s["loss_mask"]] == 0).all()
        assert not s["loss_mask"][:, list(S.reserved_indices)].any()


def test_actions_are_the_normalized_future_chunk_with_padding_at_episode_end(mix, ours):
    t = ours.tables[0]
    norm = Normalizer.from_stats(mix.datasets[0].norm_stats, "quantile")
    (a, b), H = episode_bounds(ours, 0)[1], mix.horizon
    row = b - 3  # 3 real steps left in the episode
    s = ours[int(ours.offsets[0]) + row]
    assert s["action_pad"].tolist() == [False] * 3 + [True] * (H - 3)
    rows = np.minimum(np.arange(row, row + H), b - 1)
    want = norm.normalize("action", t.action[rows], t.action_mask[rows])
    np.testing.assert_array_equal(s["actions"].numpy(), want)
    assert torch.equal(s["loss_mask"], torch.from_numpy(t.action_mask[rows] & ~s["action_pad"].numpy()[:, None]))
    np.testing.assert_array_equal(s["state"].numpy(), norm.normalize("state", t.state[row], t.state_mask[row]))
    # loss weight w(h, d) by slot group: grippers 2.0, base 0.5, others 1.0, zero where not supervised
    w = slot_weights({"grippers": 2.0, "base": 0.5})
    assert w[14] == w[15] == 2.0 and w[58] == 0.5 and w[0] == 1.0 and (w[61:] == 0).all()
    np.testing.assert_array_equal(s["loss_weight"].numpy(), np.where(s["loss_mask"].numpy(), w, 0))
    assert (s["loss_weight"][3:] == 0).all()  # padded steps


def test_prompt_and_instance_id(mix, ours):
    s = ours[int(ours.offsets[1])]  # the dexhand dataset
    assert s["instance_id"].item() == 1 and s["dataset"].item() == 1
    tags = [("head", "rgb"), ("left_wrist", "rgb"), ("right_wrist", "rgb"), ("head", "depth")]
    assert s["view_tags"] == tags
    assert s["prompt"] == view_registry().render_prompt(s["task"], tags)
    assert s["prompt"].splitlines()[2] == "[head | rgb] <image>"


def test_views_a_dataset_lacks_are_dropped_and_collate_pads_with_a_view_mask(demo_dir, tmp_path, ours):
    mix = load_mixture(write_mix(tmp_path / "m.yaml", demo_dir, views=["front_rgb", "head_rgb"], missing_view="drop"))
    s = MixtureDataset(mix)[3]
    assert s["view_mask"].tolist() == [False, True] and list(s["images"]) == ["observation.images.head_rgb"]
    assert s["prompt"].endswith("Views:\n[head | rgb] <image>")
    # variable view counts in one batch: the absent view is zeros with view_mask False
    a, b = ours[0], ours[1]
    del b["images"]["observation.images.left_wrist_rgb"]
    b["view_mask"][1] = False
    batch = collate([a, b])
    x = batch["images"]["observation.images.left_wrist_rgb"]
    assert x.shape == (2, 3, 32, 32) and torch.equal(x[0], a["images"]["observation.images.left_wrist_rgb"]) and (x[1] == 0).all()
    assert batch["view_mask"][:, 1].tolist() == [True, False]


def test_dataloader_with_workers_and_the_mixture_sampler_is_deterministic(mix, ours):
    def run():
        sampler = MixtureSampler(mix.sizes, mix.alpha, seed=4, num_samples=24)
        return list(DataLoader(ours, batch_size=8, sampler=sampler, num_workers=2, collate_fn=collate))

    first, second = run(), run()
    assert len(first) == 3 and all(batches_equal(x, y) == [] for x, y in zip(first, second, strict=True))
    assert first[0]["state"].shape == (8, 72) and first[0]["images"]["observation.images.head_rgb"].shape == (8, 3, 32, 32)


def test_stale_sidecar_is_refused_naming_file_and_rule(demo_dir, tmp_path):
    ds = tmp_path / "stale"
    shutil.copytree(demo_dir / "demo" / "agibot_g1_small", ds)
    side = ds / "meta" / "rhinovla.json"
    doc = json.loads(side.read_text())
    doc["norm_stats"]["0"]["action"]["count"][2] -= 1
    side.write_text(json.dumps(doc))
    mix = load_mixture(_one(tmp_path, ds))
    with pytest.raises(StatsError) as err:
        MixtureDataset(mix)
    assert str(err.value) == (
        f"{side}: norm_stats.0.action.count disagrees with the data at slots [2] "
        "(rule: stats must match the data; stale sidecar, recompute with rhinovla-stats)"
    )
    counts = read_vector_columns(ds, ["mask.action"])["mask.action"].sum(axis=0)
    assert counts[2] == doc["norm_stats"]["0"]["action"]["count"][2] + 1


def _one(tmp_path: Path, root: Path) -> Path:
    p = tmp_path / "one.yaml"
    p.write_text(yaml.safe_dump({"views": ["head_rgb"], "datasets": [{"path": str(root)}]}))
    return p
