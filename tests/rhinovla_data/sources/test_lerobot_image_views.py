"""LeRobot `dtype: image` features read as views (rhinovla_data.sources.lerobot_images.ImageColumn):
the pixels lerobot itself returns, every image kind real exports store (PNG, JPEG, 16-bit depth,
grey, RGBA, rows stored by path), and the image-bomb rule: an image is decoded only at the size
info.json declares, and a declared size past MAX_IMAGE_PIXELS is refused before anything is opened.
"""

from __future__ import annotations

import dataclasses
import io
import struct
import zlib

import numpy as np
import pyarrow as pa
import pytest
from PIL import Image

from converters.fixtures.lerobot import encode_image, image_column
from converters.fixtures.lerobot_layouts import V30_DATA, V30_VIDEO, _color, layout, write_layout
from rhinovla_data.sources.frames import FrameSourceError
from rhinovla_data.sources.lerobot import LeRobotSource
from rhinovla_data.sources.lerobot_images import MAX_IMAGE_PIXELS, ImageColumn

PIPER = layout("piper_openpi_images_v21")


def _v30(lay):
    info = {**lay.info, "codebase_version": "v3.0", "data_path": V30_DATA, "video_path": V30_VIDEO}
    return dataclasses.replace(lay, info=info)


@pytest.mark.parametrize("fmt", ["PNG", "JPEG"])
def test_image_rows_are_the_pixels_lerobot_returns(tmp_path, fmt):
    """A v3.0 dataset with image features (PNG, or JPEG as RLDS ports store them): every row's frame
    equals what LeRobotDataset returns for that row (both decode with Pillow)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    w = write_layout(tmp_path / "d", dataclasses.replace(_v30(PIPER), image_format=fmt), n_episodes=2)
    ds = LeRobotDataset("t/t", root=w.root)
    with LeRobotSource(w.root) as src:
        assert src.image_keys == ["image", "wrist_image"] and src.video_keys == [] and src.view_keys == ["image", "wrist_image"]
        row = 0
        for ep in src.episodes:
            assert src.has_video(ep, "image")
            frames = list(src.video(ep, "wrist_image").frames())
            assert len(frames) == ep.length and src.video(ep, "wrist_image").probe().n_frames == ep.length
            for i, ours in enumerate(frames):
                theirs = (ds[row + i]["wrist_image"].numpy() * 255).round().astype(np.uint8).transpose(1, 2, 0)
                np.testing.assert_array_equal(ours, theirs)
            if fmt == "PNG":  # lossless: the generated colour exactly
                assert (frames[3] == np.array(_color(1, ep.index, 3), np.uint8)).all()
            row += ep.length


def _column(images, paths=None) -> pa.Array:
    return image_column(images, paths)


def _png_header(h: int, w: int) -> bytes:
    """A PNG whose header declares h x w and holds no pixels (what an image bomb's first bytes look like)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)) + chunk(b"IEND", b"")


def test_an_image_larger_than_declared_is_refused_before_decoding(monkeypatch):
    """Header 9000 x 9000 (under Pillow's own bomb limit), declared 48 x 64: refused from the header,
    no pixel decoded; a header past Pillow's limit (30000 x 30000) is refused by Pillow's guard, named."""
    good = encode_image(np.zeros((48, 64, 3), np.uint8))
    monkeypatch.setattr(Image.Image, "load", lambda self: pytest.fail("pixels decoded before the size check"))
    with pytest.raises(FrameSourceError, match=r"d\.parquet:cam: row 0: the image header says 9000x9000, info\.json declares 48x64"):
        ImageColumn("d.parquet:cam", _column([_png_header(9000, 9000)]), (48, 64, 3)).probe()
    with pytest.raises(FrameSourceError, match=r"row 0: not a readable image \(45 bytes: .*decompression bomb"):
        list(ImageColumn("d.parquet:cam", _column([_png_header(30000, 30000)]), (48, 64, 3)).frames())
    monkeypatch.undo()
    frames = ImageColumn("d.parquet:cam", _column([good, _png_header(9000, 9000), good]), (48, 64, 3)).frames()
    assert next(frames).shape == (48, 64, 3)
    with pytest.raises(FrameSourceError, match="row 1: the image header says 9000x9000"):
        next(frames)


@pytest.mark.parametrize("shape", [(20000, 20000, 3), (0, 64, 3), None])
def test_a_declared_size_past_the_cap_or_missing_is_refused_before_opening(shape):
    col = ImageColumn("d.parquet:cam", _column([_png_header(10, 10)]), shape)
    why = "declares no \\[height, width, channels\\] shape" if shape is None else f"outside 1..{MAX_IMAGE_PIXELS:,} pixels"
    with pytest.raises(FrameSourceError, match=why):
        col.probe()
    with pytest.raises(FrameSourceError, match=why):
        list(col.frames())


def _encode(img: Image.Image) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


def test_every_image_kind_exports_store():
    rgb = np.dstack([np.full((6, 8), v, np.uint8) for v in (10, 120, 240)])
    depth = np.arange(48, dtype=np.uint16).reshape(6, 8) * 1000
    cases = [
        (_encode(Image.fromarray(rgb)), rgb, (3, "uint8")),
        (_encode(Image.fromarray(rgb).convert("RGBA")), rgb, (3, "uint8")),
        (_encode(Image.fromarray(rgb[..., 1])), np.dstack([rgb[..., 1]] * 3), (3, "uint8")),  # 8-bit grey: shown as RGB
        (_encode(Image.fromarray(depth)), depth[..., None], (1, "uint16")),  # 16-bit grey: depth in mm
    ]
    for data, want, (channels, dtype) in cases:
        col = ImageColumn("d:cam", _column([data, data]), (6, 8, 3))
        p = col.probe()
        assert (p.n_frames, p.height, p.width, p.channels, p.dtype) == (2, 6, 8, channels, dtype)
        got = list(col.frames())
        assert len(got) == 2 and got[0].dtype == want.dtype
        np.testing.assert_array_equal(got[1], want)
    binary = ImageColumn("d:cam", pa.array([cases[0][0]], pa.binary()), (6, 8, 3))  # a plain binary column
    np.testing.assert_array_equal(next(binary.frames()), rgb)


def test_rows_stored_by_path_null_rows_and_garbage_are_named(tmp_path):
    img = encode_image(np.zeros((4, 4, 3), np.uint8))
    (tmp_path / "images").mkdir()
    (tmp_path / "images" / "f0.png").write_bytes(img)
    col = ImageColumn("d:cam", _column([None, img], ["images/f0.png", "f1.png"]), (4, 4, 3), str(tmp_path))
    assert [f.shape for f in col.frames()] == [(4, 4, 3)] * 2
    for cells, paths, why in (
        ([None], ["../outside.png"], "stores its image by path only \\('../outside.png'\\), and no such file is inside the dataset"),
        ([None], [None], "row 0 holds no image \\(null bytes and no path\\)"),
        ([b"not an image"], None, "row 0: not a readable image \\(12 bytes"),
    ):
        with pytest.raises(FrameSourceError, match=why):
            list(ImageColumn("d:cam", _column(cells, paths), (4, 4, 3), str(tmp_path)).frames())
    with pytest.raises(FrameSourceError, match="expected struct<bytes: binary, path: string> or binary"):
        ImageColumn("d:cam", pa.array([1.0]), (4, 4, 3)).probe()


def test_an_episode_without_its_image_column_is_quarantined_by_name(tmp_path):
    """One episode's parquet lacks the image column: that episode is quarantined naming the column;
    the others convert with their image view."""
    import json

    import pyarrow.parquet as pq
    import yaml

    from rhinovla_cli.convert import main as convert_main

    w = write_layout(tmp_path / "d", PIPER, n_episodes=3)
    f = w.root / "data/chunk-000/episode_000001.parquet"
    pq.write_table(pq.read_table(f).drop_columns(["image"]), f)
    with LeRobotSource(w.root) as src:
        assert [src.has_video(ep, "image") for ep in src.episodes] == [True, False, True]
    mapping = {
        "robot": "piper_images", "instance_id": 951, "converter": "lerobot", "slot_schema_version": 1, "fps": 10,
        "state": [{"name": "arm", "sources": [{"field": "state", "index": [0, 1, 2]}], "slots": ["arm0_joint0", "arm0_joint1", "arm0_joint2"], "unit": "rad"}],
        "action": [],
        "views": [{"camera": "image", "source": "image", "role": "front", "modality": "rgb"}],
    }
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(mapping))
    out = tmp_path / "out"
    assert convert_main(["lerobot", str(w.root), "--robot", str(tmp_path / "m.yaml"), "--out", str(out), "--quiet"]) == 0
    q = json.loads((out / "meta" / "quarantine.json").read_text())
    assert q["count"] == 1 and q["episodes"][0]["episode"].endswith("episode_000001")
    assert "episode_000001.parquet:image: column not found: image of episode 1 (required view)" in q["episodes"][0]["reasons"][0]
