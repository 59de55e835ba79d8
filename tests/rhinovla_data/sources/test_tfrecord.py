"""rhinovla_data.sources.tfrecord: TFRecord framing, CRC32C, tf.train.Example codec, RLDS episodes.

No mocks: the real BridgeData V2 RLDS shard in ../shared (skipped when absent) plus files
written with write_tfrecord / encode_example in tmp dirs.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.sources.tfrecord import (
    TFRecordError,
    crc32c,
    crc32c_py,
    encode_example,
    flatten_features_json,
    iter_records,
    load_features_json,
    masked_crc32c,
    parse_example,
    read_examples,
    read_rlds_episodes,
    rlds_episode,
    write_tfrecord,
)


def _find_bridge_dir() -> Path:
    """shared/ sits beside the repo root (tests/ is two levels below the root)."""
    here = Path(__file__).resolve()
    rel = Path("shared") / "data" / "real" / "rlds_bridge" / "1.0.0"
    for parent in here.parents:
        if (parent / rel).is_dir():
            return parent / rel
    return here.parents[4] / rel


BRIDGE = _find_bridge_dir()
SHARD = BRIDGE / "bridge_dataset-train.tfrecord-00000-of-00001"


@pytest.fixture(scope="module")
def shard() -> Path:
    if not SHARD.is_file():
        pytest.skip(f"{SHARD} not present")
    return SHARD


@pytest.fixture(scope="module")
def features_json(shard) -> dict:
    return load_features_json(BRIDGE / "features.json")


@pytest.fixture(scope="module")
def examples(shard) -> list[dict]:
    return list(read_examples(shard))


# ---------------------------------------------------------------------------------- CRC32C


def test_crc32c_known_vectors():
    assert crc32c(b"") == 0
    assert crc32c(b"123456789") == 0xE3069283
    # RFC 3720 (iSCSI) B.4 test vectors
    assert crc32c(bytes(32)) == 0x8A9136AA
    assert crc32c(b"\xff" * 32) == 0x62A8AB43
    assert crc32c(bytes(range(32))) == 0x46DD794E
    assert crc32c(bytes(range(31, -1, -1))) == 0x113FDB5C


@pytest.mark.parametrize("n", [1, 7, 8, 9, 4095, 8191, 8192, 8193, 65537, 300_001])
def test_crc32c_fast_path_matches_table_loop(n):
    data = np.random.default_rng(n).integers(0, 256, n, dtype=np.uint8).tobytes()
    assert crc32c(data) == crc32c_py(data)
    cut = n // 3
    assert crc32c(data[cut:], crc32c(data[:cut])) == crc32c(data)
    assert crc32c(bytes(n)) == crc32c_py(bytes(n))


def test_crc32c_blocked_long_input_matches_single_pass():
    from rhinovla_data.sources.tfrecord.crc import _NUMPY_BLOCK, _crc32c_lanes

    data = np.random.default_rng(1).integers(0, 256, _NUMPY_BLOCK + 12_345, dtype=np.uint8)
    assert crc32c(data.tobytes()) == _crc32c_lanes(data, 0)


def test_masked_crc_formula():
    c = crc32c(b"abc")
    assert masked_crc32c(b"abc") == ((((c >> 15) | (c << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF


# ---------------------------------------------------------------------------------- framing


def _write_records(tmp_path: Path, records: list[bytes], name: str = "x.tfrecord") -> Path:
    path = tmp_path / name
    assert write_tfrecord(path, records) == len(records)
    return path


def _offsets(records: list[bytes]) -> list[int]:
    out, off = [], 0
    for r in records:
        out.append(off)
        off += 16 + len(r)
    return out


def test_write_then_iter_records_round_trip(tmp_path):
    records = [b"", b"a", os.urandom(100), os.urandom(20_000)]
    path = _write_records(tmp_path, records)
    assert path.stat().st_size == sum(16 + len(r) for r in records)
    assert list(iter_records(path)) == records
    assert list(iter_records(path, verify=False)) == records
    # framing is byte-exact: header = len, masked crc of len; footer = masked crc of data
    raw = path.read_bytes()
    off = _offsets(records)[2]
    (length,) = struct.unpack_from("<Q", raw, off)
    assert length == 100
    assert struct.unpack_from("<I", raw, off + 8)[0] == masked_crc32c(raw[off : off + 8])
    assert struct.unpack_from("<I", raw, off + 12 + 100)[0] == masked_crc32c(records[2])


def test_empty_file_has_no_records(tmp_path):
    path = _write_records(tmp_path, [])
    assert list(iter_records(path)) == []


def test_corrupt_data_byte_raises_data_crc_error(tmp_path):
    records = [os.urandom(50), os.urandom(300), os.urandom(70)]
    path = _write_records(tmp_path, records)
    raw = bytearray(path.read_bytes())
    off = _offsets(records)[1]
    raw[off + 12 + 123] ^= 0x01
    path.write_bytes(bytes(raw))
    it = iter_records(path)
    assert next(it) == records[0]
    with pytest.raises(TFRecordError) as ei:
        next(it)
    msg = str(ei.value)
    assert "record 1" in msg and "data CRC" in msg
    assert f"byte offset {off}" in msg
    assert str(path) in msg
    assert "expected 0x" in msg and "actual 0x" in msg
    assert ei.value.record == 1 and ei.value.offset == off
    assert isinstance(ei.value, RhinoVLAError)
    # without verification the damaged bytes come through
    got = list(iter_records(path, verify=False))
    assert got[0] == records[0] and got[2] == records[2] and got[1] != records[1]


def test_corrupt_length_crc_raises_length_crc_error(tmp_path):
    records = [os.urandom(10), os.urandom(20), os.urandom(30)]
    path = _write_records(tmp_path, records)
    raw = bytearray(path.read_bytes())
    off = _offsets(records)[2]
    raw[off + 9] ^= 0x80  # a byte of record 2's length CRC
    path.write_bytes(bytes(raw))
    with pytest.raises(TFRecordError) as ei:
        list(iter_records(path))
    msg = str(ei.value)
    assert "record 2" in msg and "length CRC" in msg and f"byte offset {off}" in msg
    assert str(path) in msg


def test_corrupt_length_field_caught_by_length_crc(tmp_path):
    records = [os.urandom(10)]
    path = _write_records(tmp_path, records)
    raw = bytearray(path.read_bytes())
    raw[0] = 200  # length now 200: would otherwise read past the end
    path.write_bytes(bytes(raw))
    with pytest.raises(TFRecordError, match=r"record 0 at byte offset 0: length CRC"):
        list(iter_records(path))


@pytest.mark.parametrize("cut_into", ["data", "footer", "header"])
def test_truncated_file(tmp_path, cut_into):
    records = [os.urandom(40), os.urandom(60)]
    path = _write_records(tmp_path, records)
    raw = path.read_bytes()
    off = _offsets(records)[1]
    keep = {"data": off + 12 + 30, "footer": off + 12 + 60 + 2, "header": off + 5}[cut_into]
    path.write_bytes(raw[:keep])
    it = iter_records(path)
    assert next(it) == records[0]
    with pytest.raises(TFRecordError) as ei:
        next(it)
    msg = str(ei.value)
    assert "truncated" in msg and "record 1" in msg and f"byte offset {off}" in msg
    assert str(path) in msg
    # also without CRC checks
    with pytest.raises(TFRecordError, match="truncated"):
        list(iter_records(path, verify=False))


# ---------------------------------------------------------------------------------- Example codec


def test_encode_parse_round_trip(tmp_path):
    ints = np.array([0, 1, -1, 127, 128, -128, 300, -300, 2**31, -(2**31), 2**63 - 1, -(2**63)], dtype=np.int64)
    floats = np.array([0.0, -1.5, 3.25, 1e-30, np.inf, -np.inf], dtype=np.float32)
    feats = {
        "ints": ints,
        "floats": floats,
        "floats2d": np.arange(12, dtype=np.float32).reshape(3, 4),
        "bools": np.array([True, False, True]),
        "neg_list": [-5, -1, 0, 7],
        "float_list": [0.5, 2.0],
        "scalar_int": -42,
        "scalar_float": 1.25,
        "bytes": [b"\xff\xd8\xff", b"", b"abc"],
        "text": "pick up the cup",
        "str_list": ["a", "é"],
        "empty_bytes": [],
        "empty_floats": np.array([], dtype=np.float32),
        "empty_ints": np.array([], dtype=np.int64),
        "steps/observation/state": np.random.default_rng(0).normal(size=(5, 7)).astype(np.float32),
    }
    blob = encode_example(feats)
    path = _write_records(tmp_path, [blob, encode_example({"only": [1]})])
    got = list(read_examples(path))
    assert len(got) == 2 and got[1]["only"].tolist() == [1]
    ex = got[0]
    assert set(ex) == set(feats)
    assert ex["ints"].dtype == np.int64 and np.array_equal(ex["ints"], ints)
    assert ex["floats"].dtype == np.float32 and np.array_equal(ex["floats"], floats)
    assert np.array_equal(ex["floats2d"], np.arange(12, dtype=np.float32))
    assert ex["bools"].tolist() == [1, 0, 1]
    assert ex["neg_list"].tolist() == [-5, -1, 0, 7]
    assert ex["float_list"].dtype == np.float32 and ex["float_list"].tolist() == [0.5, 2.0]
    assert ex["scalar_int"].tolist() == [-42]
    assert ex["scalar_float"].tolist() == [1.25]
    assert ex["bytes"] == [b"\xff\xd8\xff", b"", b"abc"]
    assert ex["text"] == [b"pick up the cup"]
    assert ex["str_list"] == [b"a", "é".encode()]
    assert ex["empty_bytes"] == []
    assert isinstance(ex["empty_floats"], np.ndarray) and ex["empty_floats"].dtype == np.float32
    assert ex["empty_floats"].size == 0
    assert isinstance(ex["empty_ints"], np.ndarray) and ex["empty_ints"].dtype == np.int64
    assert ex["empty_ints"].size == 0
    assert np.array_equal(ex["steps/observation/state"], feats["steps/observation/state"].ravel())


def test_negative_int64_is_ten_byte_varint():
    blob = encode_example({"k": [-1]})
    assert b"\xff" * 9 + b"\x01" in blob


def _varint(v: int) -> bytes:
    v &= (1 << 64) - 1
    out = bytearray()
    while v >= 0x80:
        out.append(v & 0x7F | 0x80)
        v >>= 7
    out.append(v)
    return bytes(out)


def _ld(field: int, payload: bytes) -> bytes:
    return _varint(field << 3 | 2) + _varint(len(payload)) + payload


def _example(entries: dict[str, bytes]) -> bytes:
    return _ld(1, b"".join(_ld(1, _ld(1, k.encode()) + _ld(2, feat)) for k, feat in entries.items()))


def test_parse_unpacked_and_mixed_encodings():
    # FloatList with unpacked (wire type 5) values, then a packed run
    unpacked_f = b"".join(b"\x0d" + struct.pack("<f", x) for x in (1.5, -2.0))
    floats = _ld(2, unpacked_f + _ld(1, struct.pack("<2f", 3.0, 4.0)))
    # Int64List with unpacked varints (wire type 0), including a negative
    ints = _ld(3, b"".join(b"\x08" + _varint(v) for v in (5, -7, 2**40)))
    # Unknown field 9 (varint) in a Feature is skipped; an empty Feature gives []
    unknown = b"\x48\x01" + _ld(1, _ld(1, b"x"))
    data = _example({"f": floats, "i": ints, "u": unknown, "none": b""})
    ex = parse_example(data)
    assert ex["f"].dtype == np.float32 and ex["f"].tolist() == [1.5, -2.0, 3.0, 4.0]
    assert ex["i"].dtype == np.int64 and ex["i"].tolist() == [5, -7, 2**40]
    assert ex["u"] == [b"x"]
    assert ex["none"] == []


def test_malformed_example_raises(tmp_path):
    good = encode_example({"a": np.arange(5, dtype=np.float32), "b": [b"xyz"]})
    with pytest.raises(TFRecordError, match="malformed tf.train.Example"):
        parse_example(good[:-3])
    path = _write_records(tmp_path, [good, good[:-3]])
    it = read_examples(path)
    next(it)
    with pytest.raises(TFRecordError) as ei:
        next(it)
    assert "record 1" in str(ei.value) and f"byte offset {16 + len(good)}" in str(ei.value)


# ---------------------------------------------------------------------------------- RLDS


MINI_FEATURES = {
    "featuresDict": {
        "features": {
            "steps": {
                "sequence": {
                    "feature": {
                        "featuresDict": {
                            "features": {
                                "action": {"tensor": {"shape": {"dimensions": ["7"]}, "dtype": "float32", "encoding": "none"}},
                                "is_first": {"tensor": {"shape": {}, "dtype": "bool", "encoding": "none"}},
                                "language_instruction": {"text": {}},
                                "observation": {
                                    "featuresDict": {
                                        "features": {
                                            "image_0": {"image": {"shape": {"dimensions": ["4", "4", "3"]}, "dtype": "uint8", "encodingFormat": "png"}},
                                            "state": {"tensor": {"shape": {"dimensions": ["7"]}, "dtype": "float32", "encoding": "none"}},
                                            "depth": {"tensor": {"shape": {"dimensions": ["2", "2"]}, "dtype": "uint16", "encoding": "zlib"}},
                                        }
                                    }
                                },
                            }
                        }
                    },
                    "length": "-1",
                }
            },
            "episode_metadata": {
                "featuresDict": {
                    "features": {
                        "file_path": {"text": {}},
                        "episode_id": {"tensor": {"shape": {}, "dtype": "int32", "encoding": "none"}},
                    }
                }
            },
        }
    }
}


def _synthetic_episode(t: int) -> dict:
    import zlib

    png = cv2.imencode(".png", np.full((4, 4, 3), 7, np.uint8))[1].tobytes()
    depth = [zlib.compress(np.full((2, 2), i, np.uint16).tobytes()) for i in range(t)]
    return {
        "steps/action": np.arange(t * 7, dtype=np.float32),
        "steps/observation/state": -np.arange(t * 7, dtype=np.float32),
        "steps/observation/image_0": [png] * t,
        "steps/observation/depth": depth,
        "steps/is_first": np.array([1] + [0] * (t - 1), dtype=np.int64),
        "steps/language_instruction": ["stack the blocks"] * t,
        "episode_metadata/file_path": "/data/ep.npy",
        "episode_metadata/episode_id": np.array([-3], dtype=np.int64),
    }


def test_rlds_episode_synthetic_with_features(tmp_path):
    path = _write_records(tmp_path, [encode_example(_synthetic_episode(3)), encode_example(_synthetic_episode(1))])
    eps = list(read_rlds_episodes(path, MINI_FEATURES))
    assert [e["num_steps"] for e in eps] == [3, 1]
    ep = eps[0]
    s = ep["steps"]
    assert s["action"].shape == (3, 7) and s["action"].dtype == np.float32
    assert s["action"][1].tolist() == list(range(7, 14))
    assert s["observation/state"].shape == (3, 7)
    assert s["is_first"].dtype == np.bool_ and s["is_first"].tolist() == [True, False, False]
    assert s["language_instruction"] == ["stack the blocks"] * 3
    assert len(s["observation/image_0"]) == 3 and isinstance(s["observation/image_0"][0], bytes)
    assert cv2.imdecode(np.frombuffer(s["observation/image_0"][0], np.uint8), cv2.IMREAD_COLOR).shape == (4, 4, 3)
    assert s["observation/depth"].shape == (3, 2, 2) and s["observation/depth"].dtype == np.uint16
    assert s["observation/depth"][2].tolist() == [[2, 2], [2, 2]]
    assert ep["episode_metadata"] == {"file_path": "/data/ep.npy", "episode_id": -3}
    assert ep["episode_metadata"]["episode_id"].dtype == np.int32
    flat = flatten_features_json(MINI_FEATURES)
    assert flat["steps/observation/state"]["shape"] == (7,) and flat["steps/observation/state"]["sequence"]
    assert not flat["episode_metadata/file_path"]["sequence"]


def test_rlds_episode_without_features_json():
    ep = rlds_episode(parse_example(encode_example(_synthetic_episode(4))))
    s = ep["steps"]
    assert ep["num_steps"] == 4
    assert s["action"].shape == (4, 7) and s["is_first"].shape == (4,)
    assert s["language_instruction"] == ["stack the blocks"] * 4
    assert isinstance(s["observation/image_0"][0], bytes)
    assert ep["episode_metadata"]["file_path"] == "/data/ep.npy"


def test_rlds_episode_step_count_without_is_first():
    ex = parse_example(encode_example(_synthetic_episode(5)))
    del ex["steps/is_first"]
    ep = rlds_episode(ex, MINI_FEATURES)
    assert ep["num_steps"] == 5 and ep["steps"]["action"].shape == (5, 7)
    assert rlds_episode(ex)["num_steps"] == 5


def test_rlds_episode_zero_steps():
    ex = parse_example(encode_example({
        "steps/is_first": np.array([], np.int64), "steps/action": np.array([], np.float32),
        "steps/observation/state": [], "steps/language_instruction": [],
    }))
    ep = rlds_episode(ex, MINI_FEATURES)
    assert ep["num_steps"] == 0
    assert ep["steps"]["action"].shape == (0, 7) and ep["steps"]["observation/state"].shape == (0, 7)
    assert ep["steps"]["language_instruction"] == []


def test_rlds_episode_inconsistent_step_counts():
    ex = parse_example(encode_example(_synthetic_episode(3)))
    ex["steps/observation/state"] = ex["steps/observation/state"][:-7]  # only 2 steps of state
    ex["steps/language_instruction"] = ex["steps/language_instruction"][:2]
    with pytest.raises(EpisodeError) as ei:
        rlds_episode(ex, MINI_FEATURES)
    msg = str(ei.value)
    assert "steps/observation/state" in msg and "steps/language_instruction" in msg
    assert "episode -3" in msg


# ---------------------------------------------------------------------------------- real shard


def test_real_shard_reads_on_the_vectorised_crc_and_verifies(shard, monkeypatch):
    """Fast by construction, not by a clock (issue 30: tests time nothing): every record of 8 KiB or more is
    checksummed by the numpy lanes; the pure-Python byte loop sees only the short records and length fields."""
    from rhinovla_data.sources.tfrecord import crc as crc_mod

    seen = []
    loop = crc_mod.crc32c_py
    monkeypatch.setattr(crc_mod, "crc32c_py", lambda data, crc=0: seen.append(len(data)) or loop(data, crc))
    records = list(iter_records(shard, verify=True))
    assert len(records) == 25
    assert sum(16 + len(r) for r in records) == shard.stat().st_size
    big = [len(r) for r in records if len(r) >= crc_mod._NUMPY_MIN]
    assert big and sum(seen) == sum(len(r) for r in records if len(r) < crc_mod._NUMPY_MIN) + 8 * len(records)
    for r in records[:3]:  # the fast CRC agrees with the table loop on real data
        assert crc32c(r) == crc32c_py(r)


def test_real_shard_raw_examples(examples, features_json):
    assert len(examples) == 25
    specs = flatten_features_json(features_json)
    for i, ex in enumerate(examples):
        assert set(ex) == set(specs), f"episode {i}: keys differ from features.json"
        t = len(ex["steps/is_first"])
        assert t > 0
        for key, spec in specs.items():
            if not spec["sequence"]:
                assert len(ex[key]) == 1, (i, key)
                continue
            per = int(np.prod(spec["shape"])) if spec["kind"] == "tensor" else 1
            assert len(ex[key]) == t * per, (i, key, len(ex[key]), t, per)
            expect = list if spec["kind"] in ("image", "text") else np.ndarray
            assert isinstance(ex[key], expect), (i, key)


def test_real_shard_rlds_episodes(shard, examples, features_json):
    episodes = [rlds_episode(ex, features_json) for ex in examples]
    assert len(episodes) == 25
    with_text = 0
    for i, ep in enumerate(episodes):
        t = ep["num_steps"]
        s = ep["steps"]
        assert t > 0
        for key, value in s.items():
            assert len(value) == t, (i, key)
        assert s["observation/state"].shape == (t, 7) and s["observation/state"].dtype == np.float32
        assert s["action"].shape == (t, 7) and s["action"].dtype == np.float32
        assert s["language_embedding"].shape == (t, 512)
        for flag in ("is_first", "is_last", "is_terminal"):
            assert s[flag].shape == (t,) and s[flag].dtype == np.bool_
        assert s["is_first"][0] and not s["is_first"][1:].any()
        assert s["reward"].shape == (t,) and s["discount"].shape == (t,)
        assert np.isfinite(s["observation/state"]).all() and np.isfinite(s["action"]).all()
        instr = s["language_instruction"]
        assert all(isinstance(x, str) for x in instr)
        if instr[0].strip():
            with_text += 1
        for cam in ("image_0", "image_1", "image_2", "image_3"):
            frames = s[f"observation/{cam}"]
            assert len(frames) == t and all(isinstance(b, bytes) for b in frames)
        for j in (0, t - 1):
            img = cv2.imdecode(np.frombuffer(s["observation/image_0"][j], np.uint8), cv2.IMREAD_COLOR)
            assert img is not None and img.shape == (64, 64, 3), (i, j)
        meta = ep["episode_metadata"]
        assert isinstance(meta["file_path"], str) and meta["file_path"]
        assert meta["episode_id"].dtype == np.int32
        assert set(meta) == {"file_path", "episode_id", "has_language", "has_image_0", "has_image_1",
                             "has_image_2", "has_image_3"}
    assert with_text >= 20, f"only {with_text}/25 episodes have a language instruction"
    # the convenience reader picks up features.json beside the shard and gives the same result
    first = next(read_rlds_episodes(shard))
    assert first["num_steps"] == episodes[0]["num_steps"]
    assert np.array_equal(first["steps"]["observation/state"], episodes[0]["steps"]["observation/state"])


def test_real_shard_reencode_round_trip(tmp_path, shard, examples):
    path = _write_records(tmp_path, [encode_example(ex) for ex in examples[:3]])
    again = list(read_examples(path))
    for a, b in zip(examples[:3], again, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            if isinstance(a[k], list):
                assert a[k] == b[k], k
            else:
                assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k


@pytest.mark.parametrize("claimed", [2**60, 2**34, 10**6])
def test_a_length_field_is_checked_against_the_file_before_any_read(tmp_path, claimed):
    """A record claiming more bytes than the file holds (with a VALID length CRC) is refused by
    its size, before anything is allocated; the OXE scan quarantines the rest of the shard."""
    import struct
    import tracemalloc

    from rhinovla_data.sources.tfrecord.scan import scan_shard
    from rhinovla_data.sources.tfrecord import iter_records, masked_crc32c, write_tfrecord

    path = tmp_path / "x.tfrecord"
    write_tfrecord(path, [b"first record", b"second"])
    length = struct.pack("<Q", claimed)
    with open(path, "ab") as f:
        f.write(length + struct.pack("<I", masked_crc32c(length)) + b"tail")
    tracemalloc.start()
    with pytest.raises(TFRecordError, match=rf"record 2 at byte offset \d+: truncated file: record claims {claimed} data bytes, but only 4 bytes follow"):
        list(iter_records(path))
    refs, errors = scan_shard(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 10**6 and len(refs) == 2
    assert len(errors) == 1 and f"record claims {claimed} data bytes" in errors[0].reasons[0]
