"""Sharded conversion: stream copy, shards == single run, SIGKILL + --resume, worker crashes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import av
import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from converters.agibot import convert
from converters.fixtures.agibot import small_episode, write_raw_tree
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.files import read_vector_columns
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.write.shards import RunOptions

EPISODES = [small_episode(7000 + i, n_frames=10 + i) for i in range(6)]
COLS = ["observation.state", "mask.state", "action", "mask.action"]


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    return write_raw_tree(tmp_path_factory.mktemp("par") / "raw", EPISODES)


@pytest.fixture(scope="module")
def single(raw, tmp_path_factory):
    out = tmp_path_factory.mktemp("single") / "out"
    summary = convert(raw, out, options=RunOptions(progress=False, shard_size=100))
    assert summary.shards == 1
    return out


def decode(path, start_s=0.0, n=None):
    frames = []
    with av.open(str(path)) as c:
        for f in c.decode(c.streams.video[0]):
            if f.time + 1e-6 >= start_s:
                frames.append(f.to_ndarray(format="rgb24"))
            if n is not None and len(frames) == n:
                break
    return frames


def test_source_mp4s_are_stream_copied_and_equal_frame_for_frame(raw, single):
    info = json.loads((single / "meta" / "info.json").read_text())
    head = info["features"]["observation.images.head_rgb"]["info"]
    assert head["rhinovla.stream_copied"] is True and "video.crf" not in head
    assert "rhinovla.stream_copied" not in info["features"]["observation.images.head_depth"]["info"]
    ds = LeRobotDataset("rhinovla/single", root=single, video_backend="pyav")
    for i, ep in enumerate(EPISODES[:3]):
        src = decode(raw / f"observations/327/{ep.episode_id}/videos/hand_left_color.mp4")
        meta = ds.meta.episodes[i]
        assert len(src) == ep.n_frames == meta["length"]
        for k in (0, ep.n_frames // 2, ep.n_frames - 1):
            got = (ds[meta["dataset_from_index"] + k]["observation.images.left_wrist_rgb"] * 255).round().byte()
            np.testing.assert_array_equal(got.permute(1, 2, 0).numpy(), src[k], err_msg=f"episode {i} frame {k}")


def test_reencode_flag_decodes_and_encodes_instead(raw, tmp_path):
    convert(raw, tmp_path / "re", options=RunOptions(reencode=True, progress=False), episodes=[str(EPISODES[0].episode_id)])
    info = json.loads((tmp_path / "re" / "meta" / "info.json").read_text())
    assert "rhinovla.stream_copied" not in info["features"]["observation.images.head_rgb"]["info"]
    assert validate_dataset(tmp_path / "re").ok


def test_shards_from_two_workers_aggregate_to_the_single_run(raw, single, tmp_path):
    summary = convert(raw, tmp_path / "multi", options=RunOptions(workers=2, shard_size=2, progress=False))
    assert summary.shards == 3 and summary.episodes == len(EPISODES)
    report = validate_dataset(tmp_path / "multi")
    assert report.ok, report.format()
    a, b = read_vector_columns(single, COLS), read_vector_columns(tmp_path / "multi", COLS)
    for c in COLS:
        np.testing.assert_array_equal(a[c], b[c])
    sa = read_sidecar(single, episodes=True)
    sb = read_sidecar(tmp_path / "multi", episodes=True)
    assert [e["source"] for e in sa["episodes"]] == [e["source"] for e in sb["episodes"]]
    assert sa["norm_stats"] == sb["norm_stats"]
    da = LeRobotDataset("rhinovla/a", root=single, video_backend="pyav")
    db = LeRobotDataset("rhinovla/b", root=tmp_path / "multi", video_backend="pyav")
    for idx in (0, 25, len(da) - 1):
        for key in ("observation.images.head_rgb", "observation.images.head_depth"):
            np.testing.assert_array_equal(da[idx][key].numpy(), db[idx][key].numpy())


def test_an_unfinished_run_needs_resume(raw, tmp_path):
    work = tmp_path / ".out.work"
    (work / "shards").mkdir(parents=True)
    with pytest.raises(RhinoVLAError, match="an unfinished conversion is there; re-run the same command with --resume"):
        convert(raw, tmp_path / "out", options=RunOptions(progress=False))


def test_sigkill_mid_run_then_resume_finishes_every_episode_exactly_once(raw, tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "rhinovla_cli.convert", "agibot", str(raw), "--out", str(out), "--quiet", "--shard-size", "1"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    shards = tmp_path / ".out.work" / "shards"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(shards.glob("shard-*"))) < 2:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = sorted(p.name for p in shards.glob("shard-*"))
    assert 2 <= len(finished) < len(EPISODES), finished
    assert not out.exists()  # nothing half-written is visible as finished output
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"resuming: {len(finished)} of {len(EPISODES)} shards already finished" in r.stderr
    side = read_sidecar(out, episodes=True)
    sources = [e["source"] for e in side["episodes"]]
    assert sources == [f"task_327/episode_{e.episode_id}" for e in EPISODES]  # no duplicates, no gaps, in order
    assert validate_dataset(out).ok
    assert not (tmp_path / ".out.work").exists()


@pytest.mark.slow
def test_the_same_shards_run_on_a_local_ray_cluster(raw, single, tmp_path):
    ray = pytest.importorskip("ray")
    try:
        summary = convert(raw, tmp_path / "ray", options=RunOptions(workers=2, executor="ray", shard_size=2, progress=False))
    finally:
        ray.shutdown()
    assert summary.shards == 3 and summary.episodes == len(EPISODES)
    assert validate_dataset(tmp_path / "ray").ok
    a, b = read_vector_columns(single, COLS), read_vector_columns(tmp_path / "ray", COLS)
    for c in COLS:
        np.testing.assert_array_equal(a[c], b[c])


def test_an_output_location_that_cannot_be_written_is_a_clear_error(raw, tmp_path):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("")
    with pytest.raises(RhinoVLAError, match="not_a_dir: is a file, not a directory"):
        convert(raw, blocker / "out", options=RunOptions(progress=False))


def test_skipping_lerobots_noop_image_embedding_writes_identical_parquet(raw, single, tmp_path, monkeypatch):
    import pyarrow.parquet as pq

    import rhinovla_data.write.writer as writer

    monkeypatch.setattr(writer, "SKIP_NOOP_IMAGE_EMBEDDING", False)  # lerobot's writer exactly as it ships, against ours
    convert(raw, tmp_path / "lerobot_path", options=RunOptions(shard_size=100, progress=False, writer="lerobot"))
    name = "data/chunk-000/file-000.parquet"
    a, b = pq.read_table(single / name), pq.read_table(tmp_path / "lerobot_path" / name)
    assert a.equals(b)  # same schema, same values
    meta_a, meta_b = (json.loads(t.schema.metadata[b"huggingface"]) for t in (a, b))
    meta_b.pop("fingerprint")  # a random id of datasets' map() cache, different on every lerobot run
    assert meta_a == meta_b


def test_a_second_run_on_the_same_output_is_refused_while_the_first_holds_it(raw, tmp_path):
    """One writer per OUT_DIR (issue 17 item 2): a run, or a --resume, on an output another run is
    writing exits before touching anything, naming the holder; once released, the run proceeds."""
    from rhinovla_data.write.lock import lock_path, output_lock

    out = tmp_path / "out"
    holder = subprocess.Popen(
        [sys.executable, "-c", f"import sys, time; from rhinovla_data.write.lock import output_lock\n"
         f"with output_lock({str(out)!r}):\n    print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        for resume in (False, True):
            with pytest.raises(RhinoVLAError, match=rf"another conversion is writing this output \(pid {holder.pid}, lock"):
                convert(raw, out, options=RunOptions(progress=False, resume=resume))
        assert not out.exists() and not (tmp_path / ".out.work").exists()
    finally:
        holder.kill()
        holder.wait()
    summary = convert(raw, out, options=RunOptions(progress=False))  # the kernel released the dead holder's lock
    assert summary.episodes == len(EPISODES) and not lock_path(out).exists()
    with output_lock(out), pytest.raises(RhinoVLAError, match="another conversion is writing"):  # a second open file: refused too
        with output_lock(out):
            pass
