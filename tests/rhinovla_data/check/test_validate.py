"""rhinovla-validate finds every contract violation in a dataset, and passes a clean one."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from converters.agibot import convert as convert_tree
from converters.fixtures.agibot import small_episode as small
from converters.fixtures.agibot import write_raw_tree
from rhinovla_cli.validate import main as validate_main
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.contract.manifest import MANIFEST


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("validate")
    raw = write_raw_tree(tmp / "raw", [small(5001), small(5002)])
    convert_tree(raw, tmp / "clean")
    return tmp / "clean"


@pytest.fixture
def copy(clean, tmp_path):
    """A copy without the integrity manifest: the tests here edit files to show the consistency
    rule that names each edit, which holds whether or not a manifest is there (the manifest's own
    rule on the same edits: test_tampering.py)."""
    dst = tmp_path / "ds"
    shutil.copytree(clean, dst)
    (dst / MANIFEST).unlink()
    return dst


def rewrite_column(root, column, fn):
    f = next((root / "data").glob("chunk-*/file-*.parquet"))
    table = pq.read_table(f)
    arr = np.array(table.column(column).to_pylist())
    arr = fn(arr)
    field = table.schema.field(column)
    table = table.set_column(table.schema.get_field_index(column), field, pa.array(arr.tolist(), type=field.type))
    pq.write_table(table, f)


def rules(report):
    return {v.rule for v in report.violations}


def test_a_clean_conversion_is_valid(clean, capsys):
    report = validate_dataset(clean)
    assert report.ok, report.format()
    assert validate_main([str(clean)]) == 0
    assert "VALID" in capsys.readouterr().out


def test_masked_slot_with_a_value_is_a_leak(copy, capsys):
    def leak(a):
        a[3, 20] = 0.5  # hand slot, masked for a gripper robot
        return a

    rewrite_column(copy, "action", leak)
    report = validate_dataset(copy)
    assert rules(report) == {"masked slots hold zero"}
    v = report.violations[0]
    assert v.where == "episode 0 frame 3 action[D20 hand0_index_abd rad]" and "carries 0.5" in v.detail
    assert validate_main([str(copy)]) == 1
    assert "INVALID" in capsys.readouterr().out


def test_reserved_active_gripper_out_of_range_nan_and_limits(copy):
    def mask(a):
        a[0, 65] = True
        return a

    def values(a):
        a[1, 14] = 1.5  # gripper closed ratio > 1
        a[2, 3] = np.nan
        a[4, 50] = 7.0  # head yaw beyond pi
        return a

    rewrite_column(copy, "mask.state", mask)
    rewrite_column(copy, "observation.state", values)
    report = validate_dataset(copy, decode_frames=False)
    assert {"reserved slots masked", "grippers in [0, 1]", "active slots finite", "values inside slot limits"} <= rules(report)
    text = report.format()
    assert "episode 0 frame 1 state[D14 gripper_0 closed_ratio]: closed ratio 1.5" in text
    assert "episode 0 frame 0 state[D65 reserved_65 none]: reserved slot is marked active" in text
    assert "norm stats over active slots" in rules(report)  # counts no longer match the sidecar


def test_missing_sidecar_and_view_map_mismatch(copy):
    side = copy / "meta" / "rhinovla.json"
    doc = json.loads(side.read_text())
    doc["view_map"]["observation.images.front_rgb"] = doc["view_map"].pop("observation.images.head_rgb")
    side.write_text(json.dumps(doc))
    report = validate_dataset(copy, decode_frames=False)
    text = report.format()
    assert "view map matches video features" in rules(report)
    assert "observation.images.front_rgb: no such video feature" in text
    assert "features.observation.images.head_rgb: video feature missing from the sidecar view map" in text
    side.unlink()
    report = validate_dataset(copy, decode_frames=False)
    assert "sidecar present and matching" in rules(report)


def test_a_real_lerobot_dataset_that_is_not_in_the_slot_contract(real_data):
    report = validate_dataset(real_data / "lerobot_v30_so101")
    text = report.format()
    assert "loadable by LeRobotDataset" not in rules(report)  # lerobot reads it fine
    assert "meta/info.json features.mask.state: missing" in text
    assert "features.observation.state: dtype float32 shape [6], expected float32 [72]" in text
    assert "features.observation.images.wrist: 'observation.images.wrist' is not observation.images.{role}_{modality}" in text
    assert "sidecar present and matching" in rules(report)


def test_counts_are_exact_when_more_violations_exist_than_are_listed(copy):
    def leak(a):
        a[:, 20] = 0.25  # every frame of a masked hand slot
        return a

    rewrite_column(copy, "action", leak)
    report = validate_dataset(copy, decode_frames=False)
    n = report.frames
    assert report.counts["masked slots hold zero"] == n
    assert sum(v.rule == "masked slots hold zero" for v in report.violations) == 5
    assert f"({n} violation(s))" in report.format() and f"... and {n - 5} more" in report.format()


# -- issue 17 item 6: each edit below is caught by a named rule ------------------------------------


def edit_json(path, fn):
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def test_edited_sidecar_mean_and_q99_and_lerobot_stats_are_recomputed_and_caught(copy):
    def edit(doc):
        block = doc["norm_stats"]["0"]
        block["state"]["mean"][0] += 0.05
        block["action"]["q99"][14] = 0.5
    edit_json(copy / "meta" / "rhinovla.json", edit)
    report = validate_dataset(copy, decode_frames=False)
    assert rules(report) == {"norm stats match the data"}
    text = report.format()
    assert "meta/rhinovla.json.norm_stats.0.state.mean[0]" in text and "meta/rhinovla.json.norm_stats.0.action.q99[14]: 0.5, the data gives" in text

    shutil.copy(copy / "meta" / "rhinovla.json", copy / "edited.json")
    edit_json(copy / "meta" / "rhinovla.json", lambda d: d["norm_stats"]["0"]["state"]["mean"].__setitem__(0, d["norm_stats"]["0"]["state"]["mean"][0] - 0.05)
              or d["norm_stats"]["0"]["action"]["q99"].__setitem__(14, None))
    assert "norm stats match the data" in rules(validate_dataset(copy, decode_frames=False))  # a value where the data has one -> None is caught too

    def unmask(doc):  # lerobot's stats.json: a never-active slot must hold the identity, an active one its masked stats
        doc["action"]["std"][20] = 0.3
        doc["observation.state"]["q01"][0] -= 1.0
    edit_json(copy / "meta" / "stats.json", unmask)
    report = validate_dataset(copy, decode_frames=False)
    assert "stats.json mask-aware" in rules(report)
    assert "meta/stats.json action.std[20]: 0.3, the data gives 1.0" in report.format()


@pytest.mark.parametrize("fps", [30.4, True, 0, "30"])
def test_info_fps_must_be_a_positive_integer(copy, fps):
    edit_json(copy / "meta" / "info.json", lambda d: d.__setitem__("fps", fps))
    report = validate_dataset(copy, decode_frames=False)
    assert "fps is a positive integer" in rules(report)
    assert f"meta/info.json fps: {fps!r} (rule: a positive integer" in report.format()


def test_a_wrong_fps_is_caught_against_timestamps_videos_and_sidecar(copy):
    edit_json(copy / "meta" / "info.json", lambda d: d.__setitem__("fps", 29))  # 29 on 2 x 12-frame episodes at 30 fps
    report = validate_dataset(copy, decode_frames=False)
    assert "fps matches timestamps and videos" in rules(report)
    text = report.format()
    assert "meta/rhinovla.json.fps: 30 != meta/info.json fps 29" in text
    assert "observation.images.head_rgb.info.video.fps: 30 != fps 29" in text
    # sidecar + 4 video features' video.fps + 4 mp4 streams + 22 timestamps (frames 1-11 of both episodes)
    assert report.counts["fps matches timestamps and videos"] == 1 + 4 + 4 + 22
    assert "video spans match episodes" not in rules(report)  # the old span check alone let this through

    edit_json(copy / "meta" / "info.json", lambda d: d.__setitem__("fps", 30))
    rewrite_column(copy, "timestamp", lambda a: a + (np.arange(len(a)) == 1) * 0.01)
    report = validate_dataset(copy, decode_frames=False)
    assert rules(report) == {"fps matches timestamps and videos"}
    assert "episode 0 frame 1: timestamp 0.04333s != frame_index / fps = 0.03333s (30 fps)" in report.format()


def test_sidecar_fps_lengths_and_mapping_are_compared_with_the_data(copy):
    side = copy / "meta" / "rhinovla.json"
    edit_json(side, lambda d: d.__setitem__("fps", 30.4))
    assert "fps is a positive integer" in rules(validate_dataset(copy, decode_frames=False))
    edit_json(side, lambda d: d.__setitem__("fps", 30))

    eps = copy / "meta" / "rhinovla_episodes.jsonl"
    lines = eps.read_text().splitlines()
    first = json.loads(lines[0])
    first["length"] = 13
    eps.write_text("\n".join([json.dumps(first)] + lines[1:]) + "\n")
    report = validate_dataset(copy, decode_frames=False)
    assert rules(report) == {"sidecar episodes match the data"}
    assert "meta/rhinovla_episodes.jsonl episode 0: length 13, the data holds 12 frames of it" in report.format()
    eps.write_text("\n".join(lines[:1]) + "\n")  # an entry missing
    assert "1 entries, the dataset has 2 episodes" in validate_dataset(copy, decode_frames=False).format()
    eps.write_text("\n".join(lines) + "\n")

    edit_json(side, lambda d: d["mapping"].__setitem__("sha256", "0" * 64))
    report = validate_dataset(copy, decode_frames=False)
    assert rules(report) == {"sidecar mapping matches provenance"}
    assert "meta/rhinovla.json.mapping.sha256: '0000" in report.format()


def test_quarantine_list_schema_is_checked(copy):
    q = copy / "meta" / "quarantine.json"
    q.write_text(json.dumps({"count": 2, "episodes": [{"episode": "task_1/episode_9", "file": None, "reasons": []}]}))
    report = validate_dataset(copy, decode_frames=False)
    assert rules(report) == {"quarantine list well-formed"}
    text = report.format()
    assert "meta/quarantine.json episodes[0].reasons: [] (rule: a non-empty list" in text
    assert "meta/quarantine.json.count: 2, the list holds 1 episodes" in text
    assert "meta/rhinovla.json.quarantined: 0, meta/quarantine.json lists 1 episodes" in text
    q.write_text("[1, 2")
    assert "not valid JSON" in validate_dataset(copy, decode_frames=False).format()


def test_a_truncated_data_parquet_is_a_named_violation_not_a_traceback(copy):
    f = next((copy / "data").glob("chunk-*/file-*.parquet"))
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    report = validate_dataset(copy)
    assert "data files readable" in rules(report)
    assert any(v.where == "data/chunk-000/file-000.parquet" and "cannot be read" in v.detail for v in report.violations)
    assert validate_main([str(copy), "--no-decode"]) == 1


# -- issue 17 item 1: --full decodes every frame ----------------------------------------------------


def corrupt_packet(mp4, which):
    """XOR the bytes of one (non-key) packet in the middle of the file: it still parses, that frame is lost."""
    import av

    with av.open(str(mp4)) as c:
        packets = [(p.pos, p.size, p.is_keyframe) for p in c.demux(c.streams.video[0]) if p.size]
    pos, size, key = packets[which]
    assert not key and 0 < which < len(packets) - 1
    b = bytearray(mp4.read_bytes())
    for i in range(pos + size // 4, pos + size - 1):
        b[i] ^= 0x5A
    mp4.write_bytes(bytes(b))


def test_full_decode_catches_a_corrupt_frame_mid_gop_that_first_last_decoding_misses(copy, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    corrupt_packet(next((copy / "videos" / "observation.images.head_rgb").glob("chunk-*/file-*.mp4")), 6)
    assert validate_dataset(copy).ok  # the default mode decodes only first/last frames
    report = validate_dataset(copy, full=True)
    assert rules(report) == {"every video frame decodes"}
    assert report.violations[0].where == "episode 0 frame 6 (observation.images.head_rgb)"
    assert report.decoded_frames == 4 * 24 - 1 and report.decode_seconds > 0
    with pytest.raises(Exception, match="tolerance"):  # what a training run would hit at that frame
        LeRobotDataset("rhinovla/ds", root=copy, video_backend="pyav")[6]
    assert validate_main([str(copy), "--full"]) == 1
    assert "per 1000 frames" in capsys.readouterr().out


@pytest.mark.timeout(120)
def test_full_decode_of_a_garbled_hevc_depth_packet_reports_instead_of_hanging(copy):
    """A whole garbled packet of the lossless-HEVC depth view made the frame-threaded decoder stop with
    an error; freeing it while its threads still ran deadlocked against PyAV's log callback (found
    by bench/attacks.py: `rhinovla-validate --full` never returned). Decoders are drained first."""
    from converters.fixtures.lerobot import damage_mp4

    damage_mp4(next((copy / "videos" / "observation.images.head_depth").glob("chunk-*/file-*.mp4")), "flip_packet")
    report = validate_dataset(copy, full=True)
    assert "every video frame decodes" in rules(report)
    assert any("observation.images.head_depth" in v.where for v in report.violations)


def test_a_clean_dataset_passes_full_decoding(clean):
    report = validate_dataset(clean, full=True)
    assert report.ok, report.format()
    assert report.decoded_frames == 4 * report.frames  # 4 views


# -- issue 17 item 1: --overwrite replaces a dataset only with one that validates ------------------


def test_overwrite_with_an_invalid_new_output_keeps_the_old_dataset(tmp_path, monkeypatch, capsys):
    import rhinovla_data.write.writer as writer
    from rhinovla_cli.convert import main as convert_main

    raw = write_raw_tree(tmp_path / "raw", [small(5001), small(5002)])
    out = tmp_path / "out"
    assert convert_main(["agibot", str(raw), "--out", str(out), "--quiet"]) == 0
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}

    real = writer.sidecar_stats

    def stale(full):  # a writer bug: the sidecar's statistics no longer describe the data
        stats = real(full)
        stats["state"]["mean"][0] += 1.0
        return stats

    monkeypatch.setattr(writer, "sidecar_stats", stale)
    code = convert_main(["agibot", str(raw), "--out", str(out), "--overwrite", "--quiet"])
    err = capsys.readouterr().err
    assert code != 0
    assert "norm stats match the data" in err and "NOT replaced, the old dataset is kept" in err
    assert f"{out}.rejected" in err and (tmp_path / "out.rejected" / "meta" / "info.json").is_file()
    assert f"The finished shards stay in {tmp_path / '.out.work'}: fix the cause, then re-run the same command with --resume" in err
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert validate_dataset(out).ok

    monkeypatch.setattr(writer, "sidecar_stats", real)  # a valid new output replaces it, validated once
    calls = []
    import rhinovla_data.check.validate as check_validate  # what rhinovla-convert imports when it validates

    real_validate = check_validate.validate_dataset
    monkeypatch.setattr(check_validate, "validate_dataset", lambda *a, **k: calls.append(a) or real_validate(*a, **k))
    assert convert_main(["agibot", str(raw), "--out", str(out), "--overwrite", "--resume", "--quiet"]) == 0  # the run's work dir is kept
    assert len(calls) == 1  # the gate's report was used, not a second validation


# -- issue 14 item 6: the per-episode entries live beside the sidecar; old datasets still read ------


def test_an_old_sidecar_with_inline_episodes_reads_validates_and_migrates(copy):
    from rhinovla_cli.stats import main as stats_main
    from rhinovla_data.contract.sidecar import EPISODES, LEGACY_SIDECAR_FORMAT, SIDECAR, read_episodes, read_sidecar

    side = read_sidecar(copy)
    assert "episodes" not in side and side["episode_count"] == 2  # the sidecar no longer grows with the episodes
    entries = read_episodes(copy)
    assert [e["source"] for e in entries] == ["task_327/episode_5001", "task_327/episode_5002"]
    legacy = {k: v for k, v in side.items() if k not in ("episodes_file", "episode_count")}
    (copy / SIDECAR).write_text(json.dumps({**legacy, "format": LEGACY_SIDECAR_FORMAT, "episodes": entries}))
    (copy / EPISODES).unlink()
    assert read_episodes(copy) == entries
    assert validate_dataset(copy, decode_frames=False).ok
    assert stats_main([str(copy), "--migrate"]) == 0
    assert (copy / EPISODES).is_file() and "episodes" not in read_sidecar(copy) and read_episodes(copy) == entries
    assert validate_dataset(copy, decode_frames=False).ok


@pytest.mark.parametrize("key", ["observation.images.head_rgb", "observation.images.head_depth"])
def test_default_decoding_names_a_lost_last_frame_through_our_reader(copy, key):
    """A cut mp4 whose index still declares every frame: the last episode's last frame is gone.
    The default mode decodes every episode's first and last frame with our own reader (lerobot
    only reads a sample), so it names the episode and frame, and the stream's frame count."""
    from converters.fixtures.lerobot import damage_mp4

    damage_mp4(next((copy / "videos" / key).glob("chunk-*/file-*.mp4")), "truncate_faststart")
    report = validate_dataset(copy)
    assert "first and last frames decode" in rules(report), report.format()
    assert any(v.where == f"episode 1 last frame ({key})" for v in report.violations if v.rule == "first and last frames decode"), report.format()
    assert not any(v.where.startswith("episode 0") for v in report.violations if v.rule == "first and last frames decode")
