"""RLDS / TFRecord sources as they come (issue 29 reader classes): a features.json that is not
JSON, empty (0-byte) shards, FIFOs and other non-regular files given as shards, and image
decompression bombs or wrongly sized images inside records. Several members of each class."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from converters import oxe
from converters.fixtures import oxe as fx
from converters.fixtures.images import jpeg_declaring, png_declaring
from rhinovla_cli.convert import main as cli_main
from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.contract.mapping import get_robot_mapping
from rhinovla_data.sources.tfrecord.scan import discover_rlds, find_rlds
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.write.shards import RunOptions

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real" / "rlds_bridge" / "1.0.0"


def _bridge_copy(tmp: Path) -> Path:
    d = tmp / "bridge" / "1.0.0"
    d.mkdir(parents=True)
    for f in REAL.iterdir():
        shutil.copy(f, d / f.name)
    return d


def _features_variants(good: bytes, rng) -> dict[str, bytes]:
    cuts = sorted({int(x) for x in rng.integers(1, len(good) - 1, 3)})
    return {
        "empty": b"",
        **{f"cut_at_{c}": good[:c] for c in cuts},
        "not_utf8": good[:40] + b"\xff\xfe" + good[40:],
        "a_list": b"[1, 2, 3]",
        "a_string": b'"features"',
        "bad_tree": b'{"featuresDict": [1, 2]}',
    }


@pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/real not present")
@pytest.mark.parametrize("seed", [0, 1])
def test_a_features_json_that_is_not_json_is_a_named_error(tmp_path, seed, capsys):
    """Issue 29: an RLDS features.json that is not JSON crashed with a traceback. Each damaged form
    is refused before anything is written, naming the file and what it is (exit 2)."""
    src = _bridge_copy(tmp_path)
    good = (src / "features.json").read_bytes()
    for name, data in _features_variants(good, np.random.default_rng(seed)).items():
        (src / "features.json").write_bytes(data)
        with pytest.raises(RhinoVLAError) as err:
            oxe.convert(src, tmp_path / f"out_{name}", "bridge", options=RunOptions(progress=False))
        text = str(err.value)
        assert text.startswith(str(src / "features.json")), (name, text)
        assert any(w in text for w in ("not JSON", "not UTF-8", "a JSON list", "a JSON str", "does not have the TFDS layout")), (name, text)
        assert not (tmp_path / f"out_{name}").exists()
    assert cli_main(["oxe", str(src), "--dataset", "bridge", "--out", str(tmp_path / "cli")]) == 2
    assert "features.json" in capsys.readouterr().err


@pytest.mark.parametrize("empty", [[0], [1, 3], [2]])
def test_an_empty_shard_is_quarantined_by_name(tmp_path, empty):
    """Issue 29: a 0-byte shard was skipped without a word (2 of 4 episodes missing)."""
    eps = [fx.OxeEpisode(seed=s, n_steps=3) for s in range(8)]
    src = fx.write_rlds(tmp_path / "toto", "toto", eps, shards=4)
    shards = sorted(src.glob("*.tfrecord-*"))
    for i in empty:
        shards[i].write_bytes(b"")
    refs, errors = discover_rlds(find_rlds(src))
    assert len(refs) == 2 * (4 - len(empty))
    assert sorted(e.episode for e in errors) == sorted(f"{shards[i].name}/*" for i in empty)
    assert all("empty shard (0 bytes): its episodes are missing" in e.reasons[0] for e in errors)


@pytest.mark.parametrize("kind", ["fifo", "dir", "socket"])
def test_a_shard_that_is_not_a_regular_file_is_refused_unopened(tmp_path, kind, monkeypatch):
    """Issue 29: a FIFO as a shard (it blocks a reader forever). Anything not a regular file with
    a shard's name is quarantined by name without being opened; a FIFO as SRC or as features.json
    is refused."""
    import socket

    src = fx.write_rlds(tmp_path / "toto", "toto", [fx.OxeEpisode(seed=s, n_steps=3) for s in range(2)])
    odd = src / "toto-train.tfrecord-00001-of-00002"
    if kind == "fifo":
        os.mkfifo(odd)
    elif kind == "dir":
        odd.mkdir()
    else:
        monkeypatch.chdir(src)  # AF_UNIX paths are short: bind by name
        sock = socket.socket(socket.AF_UNIX)
        sock.bind(odd.name)
        sock.close()
    refs, errors = discover_rlds(find_rlds(src))
    if kind == "dir":  # a directory is not a shard candidate at all
        assert len(refs) == 2 and not errors
        return
    assert len(refs) == 2
    (e,) = errors
    assert e.episode == f"{odd.name}/*" and f"{odd}: a {'FIFO' if kind == 'fifo' else 'socket'}, not a shard: not read" in e.reasons[0]
    if kind == "fifo":
        with pytest.raises(RhinoVLAError, match="a FIFO, not a shard or a directory"):
            find_rlds(odd)
        (src / "features.json").unlink()
        os.mkfifo(src / "features.json")
        with pytest.raises(RhinoVLAError, match="features.json: a FIFO, not a features.json file"):
            find_rlds(src)


# (camera step, bytes stored instead): bombs in both formats and a frame of another size
ODD_FRAMES = [
    (2, png_declaring(30000, 30000), "the PNG header declares 30000x30000"),
    (0, jpeg_declaring(30000, 30000), "the JPEG header declares 30000x30000"),
    (4, jpeg_declaring(12000, 9000), "the JPEG header declares 12000x9000"),
    (1, fx.encode_rgb(np.zeros((48, 64, 3), np.uint8), "jpeg"), "the JPEG header declares 48x64, the dataset declares 24x32"),
]


@pytest.mark.parametrize("step, data, reason", ODD_FRAMES, ids=["png_bomb", "jpeg_bomb", "jpeg_bomb2", "other_size"])
def test_a_tfrecord_image_is_checked_before_it_is_decoded(tmp_path, step, data, reason):
    """Issue 29 (unbounded): a TFRecord JPEG/PNG declaring 30000x30000 was decoded (>3 GB). The
    header is read first, against the cap and against the size features.json declares."""
    cam = fx.LAYOUTS["toto"].cameras[0]
    eps = [fx.OxeEpisode(seed=1, n_steps=6), fx.OxeEpisode(seed=2, n_steps=6, frame_bytes=(cam, step, data))]
    src = fx.write_rlds(tmp_path / "toto", "toto", eps)
    source = find_rlds(src)
    refs, _ = discover_rlds(source)
    mapping = get_robot_mapping("oxe_toto")
    good = oxe.load_rlds_episode(source.features, refs[0], mapping)
    assert len(list(good.views[0].source.frames())) == 6
    try:
        ep = oxe.load_rlds_episode(source.features, refs[1], mapping)
        list(ep.views[0].source.frames())
        pytest.fail("the odd frame was decoded")
    except EpisodeError as err:  # found while checking for blank placeholder frames (frames 0, 3, 5)
        text = " ".join(err.reasons)
    except Exception as err:
        text = str(err)
    assert f"#record1:steps/{cam} frame {step}: image: {reason}" in text, text


def test_one_run_quarantines_the_odd_records_and_shards(tmp_path):
    cam = fx.LAYOUTS["toto"].cameras[0]
    eps = [fx.OxeEpisode(seed=s, n_steps=4) for s in range(4)]
    eps[2] = fx.OxeEpisode(seed=11, n_steps=4, frame_bytes=(cam, 1, png_declaring(30000, 30000)))  # shard 0, record 1
    src = fx.write_rlds(tmp_path / "toto", "toto", eps, shards=2)
    first, shard = sorted(src.glob("*.tfrecord-*"))
    shard.write_bytes(b"")  # episodes 1 and 3
    summary = oxe.convert(src, tmp_path / "out", "toto", options=RunOptions(progress=False))
    q = {e.episode: " ".join(e.reasons) for e in summary.quarantined}
    assert summary.episodes == 1
    assert "empty shard (0 bytes)" in q[f"{shard.name}/*"]
    assert "a decompression bomb is not decoded" in q[f"{first.name}/episode_000001"]
    assert validate_dataset(tmp_path / "out").ok
    assert json.loads((tmp_path / "out" / "meta" / "quarantine.json").read_text())["count"] == 2
