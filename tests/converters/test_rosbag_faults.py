"""ROS bags as they come (issue 26 §2, issue 29 bag classes): bare files, missing metadata.yaml,
malformed messages, all-optional mappings, `action: []`, gaps, clock jumps. Each class is tested
on several generated members (topics, storages, sizes) built by converters/fixtures/rosbag.py."""

from __future__ import annotations

import json
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from converters import rosbag
from converters.fixtures.rosbag import (
    MAPPING,
    T0_NS,
    FixtureBag,
    header_stamps,
    joint_truth,
    seconds,
    strip_metadata,
    topic_stamps,
    write_bag,
    write_mapping,
)
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.write.shards import RunOptions

S = slot_space()
ARM = [S.index(f"arm0_joint{j}") for j in range(3)]
G0 = S.index("gripper_0")
FPS = 10


def _mapping(tmp: Path, name: str = "m.yaml", **changes):
    return rosbag.load_mapping(write_mapping(tmp / name, **changes))


def _load_all(path: Path, mapping, settings=rosbag.Settings()):
    """Every episode a bag gives (split at its gaps as the converter does)."""
    refs = rosbag.segment_refs(rosbag.discover([path]), mapping, settings)
    return refs, [rosbag.load_episode(r, mapping, settings) for r in refs]


def _frame_times(ep) -> np.ndarray:
    """Every grid time (ns) of an episode from its metadata (first kept frame, grid size, fps): the
    kept frames are a subset, found by the test's own tolerance rule."""
    md = ep.metadata
    return md["start_ns"] + np.round(np.arange(md["grid_frames"]) * 1e9 / md["fps"]).astype(np.int64)


# -- bare ROS 2 MCAP files and bags without metadata.yaml --------------------------------------


@pytest.mark.parametrize("seed", [21, 22, 23])
def test_a_bare_ros2_mcap_file_reads_like_its_bag_directory(tmp_path, seed):
    """Issue 26 §2.1: a ROS 2 .mcap file without metadata.yaml (written by the mcap library alone,
    as PrismaX's collector does) is read by rosbags' AnyReader: the same slots as the bag dir."""
    m = _mapping(tmp_path)
    bag_dir = write_bag(tmp_path / "dirs", FixtureBag(f"b{seed}", storage="mcap", seed=seed))
    bare = write_bag(tmp_path / "bare", FixtureBag(f"b{seed}", storage="bare_mcap", seed=seed))
    assert bare.is_file() and bare.suffix == ".mcap" and not (bare.parent / "metadata.yaml").exists()
    (a,), (b,) = _load_all(bag_dir, m)[1], _load_all(bare, m)[1]
    assert a.n_frames == b.n_frames > 10
    np.testing.assert_array_equal(a.arrays.state, b.arrays.state)
    np.testing.assert_array_equal(a.arrays.action, b.arrays.action)
    assert not any("metadata.yaml" in w for w in b.warnings)  # a recorder's own MCAP file: bare by design
    assert b.source_id == f"b{seed}"


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("given", ["the bag dir", "its parent"])
def test_a_bag_dir_whose_metadata_yaml_is_missing_is_read_with_a_warning(tmp_path, storage, given):
    """Issue 29: metadata.yaml removed from a bag dir was converted from what was left without a
    word (or skipped inside a parent directory). Its storage file is read as a bare file, and the
    episode says so (with the fix)."""
    m = _mapping(tmp_path)
    bag_dir = strip_metadata(write_bag(tmp_path / "bags", FixtureBag("stripped", storage=storage, seed=5)))
    refs, (ep,) = _load_all(bag_dir if given == "the bag dir" else bag_dir.parent, m)
    (storage_file,) = [f for f in bag_dir.iterdir() if f.suffix in (".db3", ".mcap")]
    assert [r.path for r in refs] == [storage_file]
    note = next(w for w in ep.warnings if "no metadata.yaml" in w)
    assert f"{storage_file.name}: no metadata.yaml in {bag_dir}: read as a bare {storage_file.suffix[1:]} storage file" in note
    assert f"ros2 bag reindex {bag_dir}" in note
    assert ep.n_frames > 10 and ep.arrays.state_mask[:, ARM].all()


def test_a_non_regular_file_is_not_a_bag(tmp_path):
    import os

    fifo = tmp_path / "x.bag"
    os.mkfifo(fifo)
    with pytest.raises(RhinoVLAError, match="not a bag .expected a regular ROS 1 .bag file"):
        rosbag.discover([fifo])


# -- malformed messages ------------------------------------------------------------------------

# (topic, every k-th message malformed, required?) : different topics, types and densities
MALFORMED = [
    ("/joint_states", 1, True),
    ("/joint_states", 9, True),
    ("/arm_controller/command", 4, True),
    ("/camera/image_raw", 6, True),  # a view
    ("/gripper/width", 1, False),
    ("/gripper/width", 5, False),
]


@pytest.mark.parametrize("topic, every, required", MALFORMED, ids=[f"{t}-{k}" for t, k, _ in MALFORMED])
def test_a_malformed_message_names_bag_topic_index_and_rule(tmp_path, topic, every, required):
    """Issue 26 §2.2: messages that do not deserialize (bytes cut short, as the PrismaX *_lead
    topics) quarantined the whole bag as "unexpected AnyReaderError". A required topic or view now
    quarantines it naming bag, topic, first bad message and rule; a topic only optional entries
    read is masked with a warning and the bag converts."""
    m = _mapping(tmp_path)
    bag = FixtureBag("mal", seed=50 + every, malformed=((topic, every),))
    path = write_bag(tmp_path, bag)
    total = len(topic_stamps(bag)[topic])
    bad = len(range(0, total, every))
    if required:
        with pytest.raises(EpisodeError) as err:
            _load_all(path, m)
        text = " ".join(err.value.reasons)
        assert f"bag mal: topic {topic} message 0: does not decode as" in text
        assert f"{bad} of {total} message(s) malformed) (rule: every message decodes as its type)" in text
        assert "unexpected" not in text
        return
    (ep,) = _load_all(path, m)[1]
    w = next(w for w in ep.warnings if topic in w)
    assert f"topic {topic} message 0: does not decode as std_msgs/msg/Float64" in w and f"{bad} of {total}" in w
    assert "not read by state[gripper]: slot(s) gripper_0 masked" in w
    assert not ep.arrays.state_mask[:, G0].any() and ep.arrays.state_mask[:, ARM].all()


# -- mappings: every entry optional, `action: []` ----------------------------------------------


@pytest.mark.parametrize("drop", [(), ("/gripper/width",), ("/arm_controller/command", "/gripper/width")])
def test_a_mapping_whose_entries_are_all_optional_converts(tmp_path, drop):
    """Issue 26 §2.3: all entries `required: false` crashed (`max() iterable argument is empty`).
    The grid then spans every mapped stream; absent ones are masked."""
    state = [{**e, "required": False} for e in MAPPING["state"]]
    action = [{**e, "required": False} for e in MAPPING["action"]]
    m = _mapping(tmp_path, state=state, action=action, views=[])
    path = write_bag(tmp_path, FixtureBag("opt", seed=70, drop_topics=drop))
    (ep,) = _load_all(path, m)[1]
    assert ep.n_frames > 10 and ep.arrays.state_mask[:, ARM].all()
    assert ep.arrays.action_mask[:, ARM].any() == ("/arm_controller/command" not in drop)
    assert ep.arrays.state_mask[:, G0].any() == ("/gripper/width" not in drop)


def test_all_optional_with_nothing_recorded_is_a_named_refusal(tmp_path):
    state = [{"name": "x", "sources": [{"field": "/nope", "index": [0]}], "slots": ["arm0_joint0"], "unit": "rad", "required": False}]
    m = _mapping(tmp_path, state=state, action=[], views=[])
    path = write_bag(tmp_path, FixtureBag("none", seed=71))
    with pytest.raises(EpisodeError, match="no mapped field has a message"):
        _load_all(path, m)


@pytest.mark.parametrize("views", [[], MAPPING["views"][:1]])
def test_an_empty_action_list_is_derived_through_a_bag(tmp_path, views):
    """Issue 26 §2.4: `action: []` + action_from: next_state + derive_missing_actions wrote no
    action at all; the action of every state entry is derived (action[t] = state[t+1])."""
    m = _mapping(tmp_path, action=[], views=views, action_from="next_state", derive_missing_actions=True)
    (ep,) = _load_all(write_bag(tmp_path, FixtureBag("derive", seed=72)), m)[1]
    a = ep.arrays
    np.testing.assert_array_equal(a.action[:-1, ARM], a.state[1:, ARM])
    assert a.action_mask[:-1, ARM].all() and not a.action_mask[-1].any()
    assert {d["entry"] for d in a.checks["derived_actions"]} == {"arm", "gripper"}


# -- gaps --------------------------------------------------------------------------------------

# (silent topic, [a, b) s, gaps expected in the grid): several topics and lengths, one bag each
GAPS = [
    ("*", (0.7, 1.5), 1),  # the recorder stalled: every topic
    ("/joint_states", (0.5, 1.2), 1),  # one required numeric stream
    ("/camera/image_raw", (1.0, 1.8), 1),  # a view
    ("/arm_controller/command", (0.4, 1.0), 1),
    ("*", (0.62, 0.88), 0),  # 0.26 s + a period: under --max-gap-ms 500, frames dropped and spliced with a warning
    ("/gripper/width", (0.5, 1.6), 0),  # an optional stream: masked there, no gap
]


@pytest.mark.parametrize("topic, window, n_gaps", GAPS, ids=[f"{t}-{w[0]}-{w[1]}" for t, w, _ in GAPS])
def test_a_bag_is_split_at_its_gaps_and_never_spliced(tmp_path, topic, window, n_gaps):
    """Issue 26 §2.5: runs of dropped grid frames were spliced into one episode. A required stream
    silent for longer than --max-gap-ms splits the bag (one episode per segment, no frame inside
    the silence); shorter silences only drop frames, and the warning says frames were spliced."""
    m = _mapping(tmp_path)
    bag = FixtureBag("gappy", seed=80, duration_s=3.0, silences=((topic, *window),))
    refs, eps = _load_all(write_bag(tmp_path, bag), m)
    assert len(eps) == n_gaps + 1
    a, b = (T0_NS + int(x * 1e9) for x in window)
    st = header_stamps(bag)
    for ep, ref in zip(eps, refs, strict=True):
        assert ep.source_id == ("gappy" if n_gaps == 0 else f"gappy/segment_{ref.segment.index:02d}")
        grid = _frame_times(ep)
        # the kept frames' joint values are the nearest message's: the frames are real grid times
        js = st["/joint_states"]
        assert ep.arrays.state_mask[:, ARM].all()
        kept = np.array([g for g in grid if np.abs(js - g).min() <= 50e6 and np.abs(st["/camera/image_raw"] - g).min() <= 50e6
                         and np.abs(st["/wrist/image/compressed"] - g).min() <= 50e6 and np.abs(st["/arm_controller/command"] - g).min() <= 50e6])
        assert len(kept) == ep.n_frames
        near = js[np.abs(js[None, :] - kept[:, None]).argmin(axis=1)]
        np.testing.assert_allclose(ep.arrays.state[:, ARM], joint_truth(seconds(near)), atol=1e-6)
        if n_gaps:
            assert not ((kept > a + 50e6) & (kept < b - 50e6)).any()  # nothing from inside the silence
            assert "split at 1 gap(s) longer than --max-gap-ms 500" in ep.warnings[0]
    if n_gaps == 0 and topic == "*":
        assert any("spliced across" in w for w in eps[0].warnings)


def test_on_gap_quarantine_refuses_the_bag_naming_the_gap(tmp_path):
    m = _mapping(tmp_path)
    path = write_bag(tmp_path, FixtureBag("gappy", seed=81, duration_s=3.0, silences=(("*", 1.0, 2.1),)))
    settings = rosbag.Settings(on_gap="quarantine")
    refs = rosbag.segment_refs(rosbag.discover([path]), m, settings)
    assert [r.source_id for r in refs] == ["gappy"]
    with pytest.raises(EpisodeError) as err:
        rosbag.load_episode(refs[0], m, settings)
    text = " ".join(err.value.reasons)
    assert "1 gap(s) longer than --max-gap-ms 500 (longest 1." in text and "rule: frames are never spliced across a gap" in text


def test_max_gap_ms_is_the_threshold(tmp_path):
    m = _mapping(tmp_path)
    path = write_bag(tmp_path, FixtureBag("gappy", seed=82, duration_s=3.0, silences=(("*", 1.0, 1.7),)))
    assert len(_load_all(path, m)[0]) == 2
    assert len(_load_all(path, m, rosbag.Settings(max_gap_ms=1000))[0]) == 1


def test_tolerance_may_not_bridge_the_gap_limit():
    with pytest.raises(RhinoVLAError, match="--tolerance-ms 400 is more than half of --max-gap-ms 500"):
        rosbag.Settings(tolerance_ms=400).check()


def test_the_cli_splits_a_bag_and_the_dataset_validates(tmp_path, capsys):
    path = write_bag(tmp_path / "bags", FixtureBag("gappy", seed=83, duration_s=3.0, silences=(("*", 1.0, 1.8),)))
    mapping = write_mapping(tmp_path / "m.yaml")
    out = tmp_path / "out"
    assert convert_main(["rosbag", str(path), "--mapping", str(mapping), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "gappy/segment_00" in printed and "gappy/segment_01" in printed
    side = read_sidecar(out, episodes=True)
    assert [e["source"] for e in side["episodes"]] == ["gappy/segment_00", "gappy/segment_01"]
    assert [e["metadata"]["segment"]["count"] for e in side["episodes"]] == [2, 2]
    assert validate_dataset(out).ok
    out2 = tmp_path / "out2"
    assert convert_main(["rosbag", str(path), "--mapping", str(mapping), "--out", str(out2), "--quiet", "--on-gap", "quarantine"]) == 1
    q = json.loads(Path(str(out2) + ".quarantine.json").read_text())
    assert "gap(s) longer than --max-gap-ms" in q["episodes"][0]["reasons"][0]


# -- clock jumps -------------------------------------------------------------------------------

JUMPS = [("/joint_states", 1.0, -4.0), ("/joint_states", 0.5, -0.8), ("/camera/image_raw", 1.2, -30.0), ("*", 0.9, -2.0)]


@pytest.mark.parametrize("topic, at, jump", JUMPS, ids=[f"{t}{j}" for t, _, j in JUMPS])
def test_a_clock_jump_backwards_is_named(tmp_path, topic, at, jump):
    """Issue 29: a header clock that jumps back kept 10 of 21 frames without a word. The first
    message stamped more than --max-gap-ms before an earlier one of its topic is named."""
    m = _mapping(tmp_path)
    bag = FixtureBag("back", seed=90, clock_jump=(topic, at, jump))
    with pytest.raises(EpisodeError) as err:
        _load_all(write_bag(tmp_path, bag), m)
    text = " ".join(err.value.reasons)
    st = header_stamps(bag)
    first = sorted(st) if topic == "*" else [topic]
    named = [t for t in first if f"topic {t} message " in text]
    assert named, text
    t = named[0]
    i = int(np.argmax(np.diff(st[t]) < 0)) + 1
    back = (int(st[t][:i].max()) - int(st[t][i])) / 1e9
    assert f"topic {t} message {i}: the header clock jumps back {back:.3f} s (stamp {st[t][i] / 1e9:.6f} s" in text
    assert "--stamps log uses the recorder clock" in text
    # the recorder's clock ran forward: with --stamps log the bag converts
    (ep,) = _load_all(write_bag(tmp_path / "again", bag), m, rosbag.Settings(stamps="log"))[1]
    assert ep.n_frames > 10


def test_a_backward_jump_in_an_optional_topic_masks_it(tmp_path):
    state = [{**MAPPING["state"][0], "required": False}, MAPPING["state"][1]]
    m = _mapping(tmp_path, state=state)
    (ep,) = _load_all(write_bag(tmp_path, FixtureBag("back", seed=91, clock_jump=("/joint_states", 1.0, -3.0))), m)[1]
    assert not ep.arrays.state_mask[:, ARM].any()
    assert any("topic /joint_states message" in w and "clock jumps back" in w and "not read by state[arm]" in w for w in ep.warnings)


STEPS = [("mcap", "*", 0.9, -0.9), ("sqlite3", "*", 1.2, -1.5), ("ros1", "/joint_states", 0.7, -0.6), ("bare_mcap", "*", 1.0, -3.0)]


@pytest.mark.parametrize("storage, topic, at, jump", STEPS, ids=[f"{s}{t}{j}" for s, t, _, j in STEPS])
def test_bag_order_reads_log_times_as_written(tmp_path, storage, topic, at, jump):
    """The write order of each storage (MCAP message indexes, sqlite3 row ids, ROS 1 index
    entries) gives back every topic's log times exactly as the fixture wrote them, steps included."""
    from converters.fixtures.rosbag import written_log_times
    from rhinovla_data.sources.bag_order import log_times_in_write_order

    bag = FixtureBag(f"order_{storage}", storage=storage, seed=95, clock_jump=(topic, at, jump), jump_log=True)
    path = write_bag(tmp_path, bag)
    want = written_log_times(bag)
    assert any((np.diff(w) < 0).any() for w in want.values())  # the step is in the written order
    got = log_times_in_write_order(path, set(want))
    assert set(got) == set(want)
    for t in want:
        np.testing.assert_array_equal(got[t], want[t], err_msg=t)


@pytest.mark.parametrize("storage, topic, at, jump", STEPS, ids=[f"{s}{t}{j}" for s, t, _, j in STEPS])
@pytest.mark.parametrize("stamps", ["header", "log"])
def test_a_recorder_clock_that_steps_back_with_the_header_clock_is_named(tmp_path, storage, topic, at, jump, stamps):
    """Issue 29: when the recorder's clock and the header stamps both step back, a log-time reader
    interleaves the messages after the step with the earlier ones and both clocks look monotonic:
    the bag converted from two moments at once. The step is found in write order and named."""
    m = _mapping(tmp_path)
    bag = FixtureBag(f"step_{storage}", storage=storage, seed=96, clock_jump=(topic, at, jump), jump_log=True)
    with pytest.raises(EpisodeError) as err:
        _load_all(write_bag(tmp_path, bag), m, rosbag.Settings(stamps=stamps))
    text = " ".join(err.value.reasons)
    assert "in write order: the recorder (log) clock jumps back" in text, text
    from converters.fixtures.rosbag import written_log_times

    written = written_log_times(bag)
    named = [t for t in sorted(written) if f"topic {t} message " in text]
    assert named and (topic == "*" or named == [topic]), text
    w = written[named[0]]
    i = int(np.argmax(np.maximum.accumulate(w)[:-1] - w[1:] > 0)) + 1
    back = (int(w[:i].max()) - int(w[i])) / 1e9
    assert f"topic {named[0]} message {i} in write order: the recorder (log) clock jumps back {back:.3f} s" in text, text


def test_a_recorder_clock_step_in_an_optional_topic_masks_it(tmp_path):
    state = [{**MAPPING["state"][0], "required": False}, MAPPING["state"][1]]
    m = _mapping(tmp_path, state=state)
    bag = FixtureBag("step_opt", seed=97, clock_jump=("/joint_states", 1.0, -0.8), jump_log=True)
    (ep,) = _load_all(write_bag(tmp_path, bag), m)[1]
    assert not ep.arrays.state_mask[:, ARM].any()
    assert any("topic /joint_states message" in w and "recorder (log) clock jumps back" in w and "not read by state[arm]" in w
               for w in ep.warnings), ep.warnings


def test_a_clean_bag_has_no_step_in_write_order_on_any_storage(tmp_path):
    """The write-order check is quiet on clean bags of every storage (jitter reorders within --max-gap-ms)."""
    m = _mapping(tmp_path)
    for storage in ("mcap", "sqlite3", "ros1", "bare_mcap"):
        (ep,) = _load_all(write_bag(tmp_path / storage, FixtureBag(f"clean_{storage}", storage=storage, seed=98)), m)[1]
        assert ep.n_frames > 10 and not any("write order" in w for w in ep.warnings), (storage, ep.warnings)


@pytest.mark.parametrize("jump_s", [1e6, 20 * 24 * 3600.0])
def test_a_forward_clock_jump_is_a_gap_and_a_tolerance_bridging_it_is_bounded(tmp_path, jump_s):
    """Issue 29 (unbounded): a +1e6 s jump with a huge tolerance built a 3 GB grid. The jump is a
    gap (two segments); a tolerance and gap limit wide enough to bridge it are refused before any
    frame array is built (memory stays small)."""
    m = _mapping(tmp_path)
    path = write_bag(tmp_path, FixtureBag("jump", seed=92, clock_jump=("*", 1.0, jump_s), jump_log=True))
    refs, eps = _load_all(path, m)
    assert [r.source_id for r in refs] == ["jump/segment_00", "jump/segment_01"] and all(e.n_frames > 3 for e in eps)
    huge = rosbag.Settings(tolerance_ms=jump_s * 1000, max_gap_ms=jump_s * 3000)
    tracemalloc.start()
    try:
        with pytest.raises(EpisodeError, match="lie within the tolerance of a message of .*more than 1000000"):
            _load_all(path, m, huge)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 200 << 20, f"{peak / 2**20:.0f} MiB"


# -- images: decompression bombs and depth bit depth ------------------------------------------

DEPTH_VIEW = {"camera": "/depth/compressed", "source": "/depth/compressed", "role": "front", "modality": "depth"}


@pytest.mark.parametrize("size", [(30000, 30000), (9000, 9000), (40000, 1700)])
def test_a_compressed_image_bomb_is_refused_undecoded(tmp_path, size):
    """Issue 29 (unbounded): a CompressedImage declaring 30000x30000 (>3 GB decoded) was decoded.
    Its PNG header is read first and the view refuses it naming topic, message and rule."""
    m = _mapping(tmp_path)
    (ep,) = _load_all(write_bag(tmp_path, FixtureBag("bomb", seed=96, compressed_size=size)), m)[1]
    with pytest.raises(Exception) as err:
        ep.views[1].source.probe()
    text = str(err.value)
    assert "bag bomb: topic /wrist/image/compressed message 0" in text
    assert f"the PNG header declares {size[0]}x{size[1]}" in text and "a decompression bomb is not decoded" in text


def test_one_run_converts_a_masked_bag_and_quarantines_only_the_bomb(tmp_path):
    bags = [write_bag(tmp_path / "bags", FixtureBag("masked", seed=95, malformed=(("/gripper/width", 2),))),
            write_bag(tmp_path / "bags", FixtureBag("bomb", seed=96, compressed_size=(30000, 30000)))]
    summary = rosbag.convert(bags, tmp_path / "out", write_mapping(tmp_path / "m.yaml"), options=RunOptions(progress=False))
    assert summary.episodes == 1 and [q.episode for q in summary.quarantined] == ["bomb"]
    assert "a decompression bomb is not decoded" in " ".join(summary.quarantined[0].reasons)
    assert validate_dataset(tmp_path / "out").ok
    (e,) = read_sidecar(tmp_path / "out", episodes=True)["episodes"]
    assert e["source"] == "masked" and any("/gripper/width message 0: does not decode" in w for w in e["warnings"])


@pytest.mark.parametrize("seed", [97, 98])
def test_a_depth_view_takes_16_bit_millimetres_and_refuses_8_bit_pngs(tmp_path, seed):
    """Issue 29: an 8-bit PNG in a depth view was read as millimetres. compressedDepth / PNG
    depth must be 16-bit; the 16-bit one converts to the recorded millimetres."""
    from converters.fixtures.rosbag import depth_truth

    m = _mapping(tmp_path, views=[DEPTH_VIEW])
    (ep,) = _load_all(write_bag(tmp_path / "a", FixtureBag("d16", seed=seed, depth_png="16UC1")), m)[1]
    frames = list(ep.views[0].source.frames())
    assert all(f.dtype == np.uint16 and f.shape[2] == 1 for f in frames)
    assert {int(f[0, 0, 0]) for f in frames} <= {depth_truth(k) for k in range(40)}
    (ep8,) = _load_all(write_bag(tmp_path / "b", FixtureBag("d8", seed=seed, depth_png="8bit")), m)[1]
    with pytest.raises(Exception, match=r"compressed image \('16UC1; compressedDepth png', \d+ bytes\): a 24x32 8-bit PNG, a 16-bit image is needed"):
        ep8.views[0].source.probe()
