"""rhinovla-inspect: .rrd files written from a real converted dataset, read back with rerun's own reader."""

from __future__ import annotations

import json
import re
import tomllib
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from rerun.chunk import RrdReader

from converters.agibot import convert
from converters.fixtures.agibot import small_episode, write_raw_tree
from rhinovla_cli.inspect import main
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.files import read_vector_columns
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.tools.inspect import COMPARE_ENTITY, compare_datasets, hamming_matrix, inspect_dataset, open_dataset, slot_entity
from rhinovla_data.write.shards import RunOptions

S = slot_space()
G0 = S.index("gripper_0")
CLEAN, INVERTED = 0, 1  # episode indices in the gripper dataset (conversion keeps source order)
VIEWS = ["views/head_rgb", "views/left_wrist_rgb", "views/right_wrist_rgb", "views/head_depth"]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("inspect")
    g1 = tmp / "g1"
    raw = write_raw_tree(tmp / "raw_g1", [small_episode(1001), small_episode(1005, gripper_state="inverted")])
    convert(raw, g1, options=RunOptions(progress=False))
    dex = tmp / "g1_dex"
    raw = write_raw_tree(tmp / "raw_dex", [small_episode(2001, effector="dexhand")])
    convert(raw, dex, options=RunOptions(progress=False), robot="agibot_g1_dexhand")
    return tmp, g1, dex


def episode_masks(root: Path, episode: int) -> dict[str, np.ndarray]:
    cols = read_vector_columns(root, ["mask.state", "mask.action"])
    ep = np.concatenate([pq.read_table(f, columns=["episode_index"]).column(0).to_numpy() for f in sorted((root / "data").glob("chunk-*/file-*.parquet"))])
    rows = ep == episode
    return {"state": cols["mask.state"][rows].astype(bool), "action": cols["mask.action"][rows].astype(bool)}


class Rrd:
    """What a recording holds, per entity path, read back with rerun.chunk.RrdReader."""

    def __init__(self, path: Path, recording: int = 0):
        reader = RrdReader(path)
        self.recordings = reader.recordings()
        self.blueprints = reader.blueprints()
        self.rows: dict[str, int] = defaultdict(int)  # temporal rows per entity
        self.temporal: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))  # temporal components
        self.static: dict[str, dict[str, list]] = defaultdict(dict)  # static components per entity
        self.columns: dict[str, set[str]] = defaultdict(set)
        for chunk in reader.stream(store=self.recordings[recording]).to_chunks():
            path_, batch = chunk.entity_path.lstrip("/"), chunk.to_record_batch()
            comps = [n for n in batch.schema.names if ":" in n]
            self.columns[path_].update(comps)
            if chunk.is_static:
                for n in comps:
                    self.static[path_][n] = batch.column(n).to_pylist()
            else:
                assert {"frame", "time"} <= set(chunk.timeline_names), chunk.entity_path
                self.rows[path_] += chunk.num_rows
                for n in comps:
                    self.temporal[path_][n] += batch.column(n).to_pylist()
        self.entities = set(self.columns)
        names = []
        if self.blueprints:
            for chunk in reader.stream(store=self.blueprints[0]).to_chunks():
                batch = chunk.to_record_batch()
                if "ViewBlueprint:display_name" in batch.schema.names:
                    names += [v[0] if isinstance(v, list) else v for v in batch.column("ViewBlueprint:display_name").to_pylist()]
        self.view_names = set(names)

    def tensor(self, entity: str) -> tuple[np.ndarray, list[str]]:
        (data,) = self.static[entity]["Tensor:data"]
        value = data[0] if isinstance(data, list) else data
        return np.asarray(value["buffer"]).reshape(value["shape"]), list(value["names"])

    def series_names(self) -> dict[str, str]:
        out = {}
        for e, comps in self.static.items():
            if "SeriesLines:names" in comps:
                (v,) = comps["SeriesLines:names"]
                out[e] = v[0] if isinstance(v, list) else v
        return out


@pytest.fixture(scope="module")
def saved(datasets):
    tmp, g1, _ = datasets
    out = {}
    for ep in (CLEAN, INVERTED):
        rows, _, _ = inspect_dataset(g1, [ep], save=tmp / f"ep{ep}.rrd")
        assert [r.episode for r in rows] == [ep]
        out[ep] = Rrd(tmp / f"ep{ep}.rrd")
    return out


def test_rrd_has_the_views_masks_and_text_entities(saved):
    rrd = saved[CLEAN]
    assert len(rrd.recordings) == 1 and rrd.recordings[0].application_id == "rhinovla-inspect"
    for e in [*VIEWS, "masks/state", "masks/action", "task", "subtasks", "summary"]:
        assert e in rrd.entities, f"{e} missing; got {sorted(rrd.entities)}"
    # rgb: the episode's span of the dataset's mp4 once (static AssetVideo) + a frame reference per frame; no pixels re-logged
    assert {"AssetVideo:blob", "VideoFrameReference:timestamp"} <= rrd.columns["views/head_rgb"]
    assert "Image:buffer" not in rrd.columns["views/head_rgb"]
    assert "EncodedDepthImage:blob" in rrd.columns["views/head_depth"] and rrd.static["views/head_depth"] == {}
    assert rrd.static["views/left_wrist_rgb/label"]["TextDocument:text"] == [["[left_wrist | rgb]"]]
    assert rrd.static["views/head_depth/label"]["TextDocument:text"] == [["[head | depth]"]]
    assert rrd.rows["task"] == 1 and rrd.rows["subtasks"] == 2  # the fixture's two sub-task segments


def test_one_frame_reference_per_frame_and_depth_at_its_stride(saved):
    n = small_episode(1001).n_frames
    for rrd in saved.values():
        for e in VIEWS[:3]:
            assert rrd.rows[e] == n, e
        assert rrd.rows["views/head_depth"] == -(-n // 10)  # --depth-every 10 (the default)


def test_frame_references_point_into_the_copy_of_the_episodes_span(datasets, saved):
    """Issue 28 item 5: only the episode's span of the shared v3.0 mp4 is in its recording."""
    import rerun as rr

    from rhinovla_data.tools.video_span import episode_span

    _, g1, _ = datasets
    for ep, rrd in saved.items():  # episode 1 is the second episode of the shared file
        row = pq.read_table(next((g1 / "meta" / "episodes").rglob("*.parquet"))).to_pylist()[ep]
        for view in ("head_rgb", "left_wrist_rgb", "right_wrist_rgb"):
            key = f"observation.images.{view}"
            (blob,) = rrd.static[f"views/{view}"]["AssetVideo:blob"]
            blob = bytes(blob[0] if isinstance(blob[0], list) else blob)
            mp4 = g1 / "videos" / key / "chunk-000" / "file-000.mp4"
            seg = episode_span(mp4, row[f"videos/{key}/from_timestamp"], row[f"videos/{key}/to_timestamp"])
            assert blob == seg.data and len(blob) < mp4.stat().st_size
            ts = np.asarray(rrd.temporal[f"views/{view}"]["VideoFrameReference:timestamp"], dtype=np.int64).reshape(-1)
            frames = np.sort(rr.AssetVideo(contents=blob, media_type="video/mp4").read_frame_timestamps_nanos())
            # frame j of the episode is the copy's (lead + j)-th frame (tests/rhinovla_data/tools/test_video_span.py decodes them)
            np.testing.assert_array_equal(ts, frames[seg.lead:seg.lead + row["length"]])


def own_video_bytes(root: Path, episode: int) -> int:
    """What an episode's frames take in the dataset's mp4s (every view)."""
    from rhinovla_data.tools.video_span import episode_span

    row = next(r for f in sorted((root / "meta" / "episodes").rglob("*.parquet")) for r in pq.read_table(f).to_pylist() if r["episode_index"] == episode)
    keys = [k for k, v in json.loads((root / "meta" / "info.json").read_text())["features"].items() if v["dtype"] == "video"]
    return sum(episode_span(root / "videos" / k / f"chunk-{row[f'videos/{k}/chunk_index']:03d}" / f"file-{row[f'videos/{k}/file_index']:03d}.mp4",
                            row[f"videos/{k}/from_timestamp"], row[f"videos/{k}/to_timestamp"]).own_bytes for k in keys)


BOUND = lambda own: own * 1.2 + 512 * 1024  # noqa: E731 - issue 28 item 5


def test_each_episodes_rrd_is_bounded_by_its_own_video_bytes(demo_dir, datasets, tmp_path):
    """Several episodes and views (three rgb + depth) of shared files."""
    for root in (demo_dir / "demo" / "agibot_g1", demo_dir / "demo" / "galbot_g1", datasets[1]):
        n = json.loads((root / "meta" / "info.json").read_text())["total_episodes"]
        for ep in sorted({0, n // 2, n - 1}):
            out = tmp_path / f"{root.name}_{ep}.rrd"
            inspect_dataset(root, [ep], save=out)
            assert out.stat().st_size <= BOUND(own_video_bytes(root, ep)), (root.name, ep, out.stat().st_size, own_video_bytes(root, ep))


def test_rrd_size_on_a_real_dataset_and_against_rerun_s_own_lerobot_reader(real_data, tmp_path, capsys):
    """A real SO-101 dataset (5 episodes of ~380 frames in one 3.5 MB AV1 file): each episode's
    recording holds its own span, not the file (was: the whole file per episode)."""
    from rerun.experimental import LeRobotReader

    root = real_data / "lerobot_v30_so101"
    mp4 = sum(f.stat().st_size for f in (root / "videos").rglob("*.mp4"))
    reader = LeRobotReader(root)
    for ep in (0, 1, 4):
        out = tmp_path / f"so101_{ep}.rrd"
        assert main([str(root), "--episode", str(ep), "--save", str(out)]) == 0
        own = own_video_bytes(root, ep)
        assert out.stat().st_size <= BOUND(own) and out.stat().st_size < mp4 / 2, (ep, out.stat().st_size, own, mp4)
        theirs = tmp_path / f"lerobot_reader_{ep}.rrd"
        reader.stream(ep).write_rrd(str(theirs), application_id="lerobot", recording_id=f"episode_{ep}")
        # the same order of size (ours adds a blueprint, mask tensors and slot names: a constant)
        assert out.stat().st_size <= theirs.stat().st_size + 256 * 1024, (ep, out.stat().st_size, theirs.stat().st_size)
    rrd = Rrd(tmp_path / "so101_1.rrd")
    assert rrd.rows["views/wrist_rgb"] == 386
    names = json.loads((root / "meta" / "info.json").read_text())["features"]["observation.state"]["names"]["motors"]  # nested names
    assert {f"state/{n}" for n in names} <= rrd.entities and rrd.series_names()[f"state/{names[0]}"] == names[0]
    assert "masks/state" not in rrd.entities  # a plain LeRobot dataset has no slot masks


def test_only_active_slots_have_series_named_by_slot_label(datasets, saved):
    _, g1, _ = datasets
    for ep, rrd in saved.items():
        masks = episode_masks(g1, ep)
        names = rrd.series_names()
        for kind in ("state", "action"):
            active = masks[kind].any(axis=0)
            for d in range(S.dim):
                e = slot_entity(kind, d)
                if active[d]:
                    assert names.get(e) == S.slots[d].label, e
                    assert rrd.rows[e] == masks[kind][:, d].sum(), f"{e}: masked frames must be gaps"
                else:
                    assert e not in rrd.entities, f"{e} logged but never active"
    assert "state/grippers/gripper_0" in saved[CLEAN].entities
    assert saved[CLEAN].series_names()["state/grippers/gripper_0"] == "D14 gripper_0 closed_ratio"
    assert "state/grippers/gripper_0" not in saved[INVERTED].entities  # state gripper masked (polarity)
    assert "action/grippers/gripper_0" in saved[INVERTED].entities
    for rrd in saved.values():
        assert not any(e.startswith(("state/hand_0", "action/hand_0")) for e in rrd.entities)


def test_mask_tensors_equal_the_dataset_masks(datasets, saved):
    _, g1, _ = datasets
    for ep, rrd in saved.items():
        masks = episode_masks(g1, ep)
        for kind in ("state", "action"):
            tensor, dims = rrd.tensor(f"masks/{kind}")
            assert dims == ["slot", "frame"]
            assert tensor.shape == (72, masks[kind].shape[0])
            np.testing.assert_array_equal(tensor.astype(bool), masks[kind].T)
    assert rrd.tensor("masks/state")[0][G0].sum() == 0  # INVERTED: gripper state masked in every frame


def test_blueprint_lays_out_views_series_masks_and_text(saved):
    rrd = saved[CLEAN]
    assert len(rrd.blueprints) == 1
    assert {"[head | rgb]", "[left_wrist | rgb]", "[right_wrist | rgb]", "[head | depth]"} <= rrd.view_names
    assert {"state grippers", "action grippers", "action base", "state mask (slot x frame)", "action mask (slot x frame)"} <= rrd.view_names
    assert {"task / sub-tasks", "summary"} <= rrd.view_names
    assert "state grippers" not in saved[INVERTED].view_names and not any("hand_0" in n for n in rrd.view_names)


def test_cli_saves_one_recording_per_episode_with_the_same_paths(datasets, capsys):
    tmp, g1, _ = datasets
    out = tmp / "both.rrd"
    assert main([str(g1), "--episode", "0", "1", "--save", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "task_327/episode_1001" in printed and "task_327/episode_1005" in printed and "state slots" in printed
    ids = sorted(r.recording_id for r in RrdReader(out).recordings())
    assert ids == ["agibot_g1/g1/episode_0", "agibot_g1/g1/episode_1"]
    second = Rrd(out, recording=[r.recording_id for r in RrdReader(out).recordings()].index("agibot_g1/g1/episode_1"))
    assert set(VIEWS) <= second.entities and "state/grippers/gripper_0" not in second.entities


def test_compare_hamming_matrix_and_png(datasets, capsys):
    tmp, g1, dex = datasets
    png, rrd_path = tmp / "cmp.png", tmp / "cmp.rrd"
    assert main(["--compare", str(g1), str(dex), "--png", str(png), "--save", str(rrd_path)]) == 0
    assert "agibot_g1_dexhand" in capsys.readouterr().out
    union = [read_vector_columns(r, ["mask.action"])["mask.action"].astype(bool).any(axis=0) for r in (g1, dex)]
    differing = int((union[0] != union[1]).sum())
    assert differing > 0
    rrd = Rrd(rrd_path)
    h, dims = rrd.tensor(COMPARE_ENTITY)
    assert h.shape == (2, 2) and len(dims) == 2
    np.testing.assert_array_equal(h, h.T)
    assert (np.diag(h) == 0).all() and h[0, 1] == differing
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 1000
    cmp, _, _ = compare_datasets([g1, dex])
    assert cmp.names == ["agibot_g1", "agibot_g1_dexhand"]
    np.testing.assert_array_equal(cmp.hamming, h)
    assert hamming_matrix(np.array([[1, 0, 1], [0, 0, 1], [1, 1, 0]], bool)).tolist() == [[0, 1, 2], [1, 0, 3], [2, 3, 0]]


def test_error_folder_that_is_no_dataset(datasets, capsys):
    tmp, _, _ = datasets
    bare = tmp / "bare"
    (bare / "meta").mkdir(parents=True)
    msg = f"{bare}: neither meta/rhinovla.json nor meta/info.json; not a LeRobot dataset"
    with pytest.raises(RhinoVLAError, match=re.escape(msg)):
        open_dataset(bare)
    assert main([str(bare), "--save", str(tmp / "x.rrd")]) == 2
    assert capsys.readouterr().err == f"error: {msg}\n"
    assert not (tmp / "x.rrd").exists()


def test_error_unknown_schema_version(datasets, capsys):
    tmp, g1, _ = datasets
    other = tmp / "future"
    (other / "meta").mkdir(parents=True)
    sidecar = json.loads((g1 / "meta" / "rhinovla.json").read_text())
    sidecar["slot_schema_version"] = S.version + 1
    (other / "meta" / "rhinovla.json").write_text(json.dumps(sidecar))
    msg = f"{other}/meta/rhinovla.json: schema version {S.version + 1} not known, this toolkit knows {S.version}"
    with pytest.raises(RhinoVLAError, match=re.escape(msg)):
        open_dataset(other)
    assert main(["--compare", str(g1), str(other), "--png", str(tmp / "y.png")]) == 2
    assert capsys.readouterr().err == f"error: {msg}\n"


def test_error_episode_out_of_range(datasets, capsys):
    tmp, g1, _ = datasets
    msg = f"{g1}: episode 2 out of range; valid episode indices: 0..1"
    with pytest.raises(RhinoVLAError, match=re.escape(msg)):
        inspect_dataset(g1, [2], save=tmp / "z.rrd")
    assert main([str(g1), "--episode", "0", "2", "--save", str(tmp / "z.rrd")]) == 2
    assert capsys.readouterr().err == f"error: {msg}\n"
    assert not (tmp / "z.rrd").exists()


def test_usage_errors_exit_2(datasets, capsys):
    _, g1, _ = datasets
    with pytest.raises(SystemExit) as exc:
        main([str(g1)])  # no output chosen
    assert exc.value.code == 2
    assert main(["--compare", str(g1), "--png", "x.png"]) == 2
    assert "at least two datasets" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0 and "examples:" in capsys.readouterr().out
    pyproject = tomllib.loads((Path(__file__).resolve().parents[3] / "pyproject.toml").read_text())
    assert pyproject["project"]["scripts"]["rhinovla-inspect"] == "rhinovla_cli.inspect:main"
