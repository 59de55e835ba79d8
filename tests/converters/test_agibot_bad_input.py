"""Bad raw input: each bad episode is quarantined with a reason naming file and rule; the rest convert."""

from __future__ import annotations

import json
import tracemalloc
from pathlib import Path

import h5py
import pytest

from converters.agibot import convert as convert_tree
from converters.fixtures.agibot import small_episode as small
from converters.fixtures.agibot import write_raw_tree
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.schema import schema_dir
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.write.shards import RunOptions

BAD = {
    "corrupt_mp4": small(4001, corrupt_video="hand_left_color"),
    "missing_key": small(4002, drop_keys=("state/joint/position",)),
    "empty_required": small(4003, empty_datasets=("state/joint/position",)),
    "action_longer": small(4004, action_extra_rows=3),
    "frame_mismatch": small(4005, video_extra_frames={"head_color": 2}),
    "not_in_task_info": small(4006, in_task_info=False),
    "no_timestamp": small(4007, drop_keys=("timestamp",)),
    # issue 17 item 1: media damage a header check does not see (the stream would be copied as is)
    "truncated_faststart": small(4008, damaged_video=("head_color", "truncate_faststart")),
    "flipped_packet": small(4009, damaged_video=("hand_right_color", "flip_packet")),
}
GOOD = [small(4100), small(4101, sparse_actions=True)]


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    raw = write_raw_tree(tmp / "raw", GOOD + list(BAD.values()))
    summary = convert_tree(raw, tmp / "out")
    quarantine = json.loads((tmp / "out" / "meta" / "quarantine.json").read_text())
    reasons = {q["episode"]: " ".join(q["reasons"]) for q in quarantine["episodes"]}
    return summary, quarantine, reasons, tmp


def reason(result, case: str) -> str:
    ep = BAD[case]
    return result[2][f"task_{ep.task_id}/episode_{ep.episode_id}"]


def test_good_episodes_convert_and_every_bad_one_is_quarantined(result):
    summary, quarantine, reasons, tmp = result
    assert summary.episodes == len(GOOD)
    assert quarantine["count"] == len(BAD) == len(reasons)
    assert validate_dataset(tmp / "out").ok
    for q in quarantine["episodes"]:
        assert q["file"] and q["reasons"], q


# each bad raw input -> its episode is quarantined with a reason naming the file and the rule
REASONS = {
    "corrupt_mp4": "observations/327/4001/videos/hand_left_color.mp4: corrupt or unreadable video",
    "empty_required": "required field missing: tried state/joint/position (empty (0,))",
    "action_longer": "field action/joint/position: 15 rows but the episode has 12 frames (action length exceeds state length)",
    "frame_mismatch": "videos/head_color.mp4: frame count mismatch: video has 14 frames, proprio has 12",
    "not_in_task_info": "task_info/task_327.json: task_info has no entry for episode 4006",
    "no_timestamp": "field timestamp: missing or empty",
    "truncated_faststart": "observations/327/4008/videos/head_color.mp4: corrupt or truncated video: 7 frames decode, the episode has 12",
    "flipped_packet": "observations/327/4009/videos/hand_right_color.mp4: corrupt",
}


@pytest.mark.parametrize("case", sorted(REASONS))
def test_bad_input_is_quarantined_with_its_reason(result, case):
    assert REASONS[case] in reason(result, case)


def test_hdf5_with_a_missing_key(result):
    r = reason(result, "missing_key")
    assert "state[left_arm]: required field missing: tried state/joint/position (absent)" in r
    assert "state[right_arm]" in r  # every problem of the episode is reported at once


def test_quarantine_is_in_the_cli_summary(tmp_path, capsys):
    raw = write_raw_tree(tmp_path / "raw", [small(4200), BAD["corrupt_mp4"]])
    code = convert_main(["agibot", str(raw), "--out", str(tmp_path / "out"), "--quiet"])
    out = capsys.readouterr().out
    assert code == 0
    assert "quarantined task_327/episode_4001" in out and "corrupt or unreadable video" in out
    assert "| agibot_g1" in out and "VALID" in out
    assert convert_main(["agibot", str(raw), "--out", str(tmp_path / "out2"), "--quiet", "--strict"]) == 1


def test_a_mapping_error_stops_before_any_writing(tmp_path, capsys):
    raw = write_raw_tree(tmp_path / "raw", [small(4300)])
    bad = tmp_path / "bad_robot.yaml"
    text = (schema_dir() / "robots" / "agibot_g1.yaml").read_text().replace("slots: [gripper_0]", "slots: [reserved_61]", 1)
    bad.write_text(text)
    code = convert_main(["agibot", str(raw), "--robot", str(bad), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert f"{bad}: state[left_gripper].slots[0]: 'reserved_61' is reserved" in err
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".out*"))


@pytest.mark.parametrize("case", ["missing_key", "flipped_packet"])  # refused before / after the episode began writing
def test_overwrite_never_replaces_a_dataset_with_an_empty_one(tmp_path, case):
    good = write_raw_tree(tmp_path / "good", [small(4400)])
    bad = write_raw_tree(tmp_path / "bad", [BAD[case]])
    convert_tree(good, tmp_path / "out", options=RunOptions(progress=False))
    summary = convert_tree(bad, tmp_path / "out", options=RunOptions(overwrite=True, progress=False))
    assert summary.episodes == 0 and len(summary.quarantined) == 1
    assert validate_dataset(tmp_path / "out").ok  # the earlier dataset is intact


def test_an_image_that_fails_mid_episode_quarantines_only_that_episode(tmp_path):
    eps = [small(4500), small(4501), small(4502)]
    raw = write_raw_tree(tmp_path / "raw", eps)
    (raw / "observations/327/4501/depth/head_depth_000005.png").write_bytes(b"not a png")
    summary = convert_tree(raw, tmp_path / "out", options=RunOptions(progress=False))
    assert summary.episodes == 2
    [q] = summary.quarantined
    assert q.episode == "task_327/episode_4501"
    assert "head_depth_000005.png: image fails to decode: not a PNG or JPEG (9 bytes" in q.reasons[0]
    report = validate_dataset(tmp_path / "out")
    assert report.ok, report.format()


def _declare_huge(h5: Path, key: str, rows: int = 10**8) -> None:
    """Replace `key` by a chunked dataset declaring `rows` rows that the file never stores (fill values)."""
    with h5py.File(h5, "a") as f:
        width = f[key].shape[1] if f[key].ndim > 1 else None
        del f[key]
        f.create_dataset(key, shape=(rows, width) if width else (rows,), dtype="float64", chunks=True)


def test_hdf5_datasets_declaring_more_than_the_file_holds_are_not_read(tmp_path):
    """Issue 17 item 8: a 38 KB file declaring 10^8 rows peaked at 3.3 GB. Declared sizes are checked
    against the file before reading: a required field quarantines, an optional one is masked."""
    raw = write_raw_tree(tmp_path / "raw", [small(4600), small(4601), small(4602)])
    h5 = lambda e: raw / f"proprio_stats/327/{e}/proprio_stats.h5"  # noqa: E731
    _declare_huge(h5(4600), "state/joint/position")
    _declare_huge(h5(4601), "state/head/position")
    assert h5(4600).stat().st_size < 200_000
    tracemalloc.start()
    try:
        summary = convert_tree(raw, tmp_path / "out", options=RunOptions(progress=False))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 300 << 20, f"peak traced memory {peak / 2**20:.0f} MiB"
    assert summary.episodes == 2
    [q] = summary.quarantined
    assert q.episode == "task_327/episode_4600"
    assert "field state/joint/position: declares shape (100000000, 14) (10681 MiB), more than the" in " ".join(q.reasons)
    side = read_sidecar(tmp_path / "out", episodes=True)
    [ep] = [e for e in side["episodes"] if e["source"] == "task_327/episode_4601"]
    assert any("field state/head/position: declares shape (100000000, 2)" in w for w in ep["warnings"]), ep["warnings"]


# -- depth PNGs: bombs, 8-bit files, frames of another size (issue 29) -------------------------


def _depth(raw: Path, eid: int, frame: int) -> Path:
    return raw / f"observations/327/{eid}/depth/head_depth_{frame:06d}.png"


def _odd_depth_pngs():
    import cv2
    import numpy as np

    from converters.fixtures.images import png_declaring

    def png(img) -> bytes:
        return cv2.imencode(".png", img)[1].tobytes()

    return [  # (frame, bytes written instead, reason)
        (5, png_declaring(30000, 30000, bits=16, colour=0), "the PNG header declares 30000x30000 = 900 Mpx"),
        (0, png_declaring(20000, 20000, bits=16, colour=0), "the PNG header declares 20000x20000 = 400 Mpx"),
        (3, png(np.full((48, 64), 200, np.uint8)), "a 48x64 8-bit PNG, a 16-bit image is needed (rule: depth in millimetres is 16-bit"),
        (0, png(np.full((48, 64), 90, np.uint8)), "a 48x64 8-bit PNG, a 16-bit image is needed"),
        (7, png(np.full((24, 32), 700, np.uint16)), "the PNG header declares 24x32, frame 0 of the sequence is 48x64"),
        (2, png(np.full((96, 128), 700, np.uint16)), "the PNG header declares 96x128, frame 0 of the sequence is 48x64"),
    ]


def test_odd_depth_pngs_quarantine_their_episode_undecoded(tmp_path):
    """Depth PNGs are read header first (rhinovla_data.sources.image_header): a decompression
    bomb, an 8-bit PNG (no millimetres in it) and a frame of another size than the episode's are
    refused naming the file; the other episodes convert and validate."""
    odd = _odd_depth_pngs()
    eps = [small(4600 + k) for k in range(len(odd))] + [small(4699)]
    raw = write_raw_tree(tmp_path / "raw", eps)
    for k, (frame, data, _) in enumerate(odd):
        _depth(raw, 4600 + k, frame).write_bytes(data)
    summary = convert_tree(raw, tmp_path / "out", options=RunOptions(progress=False))
    assert summary.episodes == 1
    q = {e.episode: " ".join(e.reasons) for e in summary.quarantined}
    for k, (frame, _, reason) in enumerate(odd):
        text = q[f"task_327/episode_{4600 + k}"]
        assert f"head_depth_{frame:06d}.png: image: {reason}" in text, text
    assert validate_dataset(tmp_path / "out").ok


def test_a_depth_view_of_another_size_in_every_frame_is_resized_with_a_warning(tmp_path):
    """The README's view rule: an episode whose frames all have another size than the dataset's
    is resized (nearest neighbour for depth: no value that was not measured) with a warning."""
    eps = [small(4700), small(4701, height=96, width=128)]
    raw = write_raw_tree(tmp_path / "raw", eps)
    out = tmp_path / "out"
    assert convert_main(["agibot", str(raw), "--out", str(out), "--quiet", "--reencode"]) == 0
    side = read_sidecar(out, episodes=True)
    assert len(side["episodes"]) == 2 and validate_dataset(out).ok
    assert any("head_depth_{frame:06d}.png: frame size 96x128 differs from the dataset's 48x64" in w for w in side["episodes"][1]["warnings"])
