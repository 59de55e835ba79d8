"""LeRobot `dtype: image` features read as views: one encoded image per data row, in the parquet.

lerobot stores an image feature as a Hugging Face `datasets.Image()` column (lerobot 0.6
datasets/feature_utils.py `get_hf_features_from_features`, embedded by io_utils.embed_images):
parquet `struct<bytes: binary, path: string>` per row, the bytes a PNG (its own writer) or a JPEG
(openpi's LIBERO / DROID ports write `image` features through the same writer), `path` a bare
file name. A column of plain `binary` is read the same way. `ImageColumn` is a FrameSource over
one episode's rows of such a column.

Image bombs: an encoded image can declare any size in its header. Every image's header size
(read without decoding) must equal the feature's declared shape in info.json before its pixels
are decoded, and a declared shape above MAX_IMAGE_PIXELS is refused outright; so no image larger
than what info.json promised is ever decompressed.

Pixels are decoded with Pillow, as `datasets.Image` decodes them for LeRobotDataset: 8-bit colour
(RGB, RGBA, palette, grey) -> (H, W, 3) uint8 RGB; 16-bit grey -> (H, W, 1) uint16 (depth in mm).
"""

from __future__ import annotations

import io
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rhinovla_data.contract.lazy import lazy_import
from rhinovla_data.sources.frames import FrameSourceError, Probe

pa = lazy_import("pyarrow")
PIL_Image = lazy_import("PIL.Image")

MAX_IMAGE_PIXELS = 50_000_000  # a declared image above this (e.g. 8K x 6K) is refused before anything is decoded
DEPTH_MODES = ("I;16", "I;16B", "I;16L", "I;16N", "I")  # 16-bit grey: depth in mm


def image_cells(column: Any) -> tuple[pa.Array, pa.Array | None]:
    """(per-row encoded bytes, per-row paths or None) of an image column (struct {bytes, path} or
    plain binary); raises FrameSourceError for any other column type."""
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    t = arr.type
    if pa.types.is_struct(t):
        names = [t.field(i).name for i in range(t.num_fields)]
        if "bytes" not in names:
            raise FrameSourceError(f"image column of type {t}: no `bytes` field (lerobot writes struct<bytes, path>)")
        return arr.field("bytes"), (arr.field("path") if "path" in names else None)
    if pa.types.is_binary(t) or pa.types.is_large_binary(t):
        return arr, None
    raise FrameSourceError(f"image column of type {t}: expected struct<bytes: binary, path: string> or binary")


@dataclass(frozen=True)
class ImageColumn:
    """One episode's rows of a LeRobot image feature as a FrameSource.

    `path` names the column for errors (`<data file>:<feature>`); `shape` is the declared
    (height, width, channels) of info.json; `root` is the dataset root, where a row stored by
    relative path only (no bytes: an unfinished lerobot dataset) is looked up.
    """

    path: str
    column: Any = field(repr=False, compare=False)  # pa.ChunkedArray / pa.Array of the episode's rows
    shape: tuple[int, int, int] | None
    root: str | None = None

    def _declared(self) -> tuple[int, int, int]:
        """The declared (H, W, C), refused when absent or above MAX_IMAGE_PIXELS (checked before any image is opened)."""
        if self.shape is None:
            raise FrameSourceError(f"{self.path}: the image feature declares no [height, width, channels] shape in info.json")
        h, w, c = self.shape
        if h <= 0 or w <= 0 or h * w > MAX_IMAGE_PIXELS:
            raise FrameSourceError(
                f"{self.path}: declared image shape {h}x{w} is outside 1..{MAX_IMAGE_PIXELS:,} pixels (rule: no image bombs)"
            )
        return h, w, c

    def _encoded(self, i: int, data: pa.Array, paths: pa.Array | None) -> bytes:
        b = data[i].as_py()
        if b:
            return b
        rel = paths[i].as_py() if paths is not None else None
        if not rel:
            raise FrameSourceError(f"{self.path}: row {i} holds no image (null bytes and no path)")
        p = Path(rel)
        root = Path(self.root) if self.root else None
        target = (root / p).resolve() if root is not None and not p.is_absolute() else None
        if target is None or not target.is_relative_to(root.resolve()) or not target.is_file():
            raise FrameSourceError(
                f"{self.path}: row {i} stores its image by path only ({rel!r}), and no such file is inside the dataset "
                "(lerobot embeds images into the parquet when a dataset is finalized)"
            )
        return target.read_bytes()

    def _open(self, i: int, data: pa.Array, paths: pa.Array | None):
        """The row's image, opened (header parsed, pixels not decoded) and checked against the declared size."""
        buf = self._encoded(i, data, paths)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", PIL_Image.DecompressionBombWarning)
                img = PIL_Image.open(io.BytesIO(buf))
        except (OSError, ValueError, PIL_Image.DecompressionBombWarning, PIL_Image.DecompressionBombError) as err:
            raise FrameSourceError(f"{self.path}: row {i}: not a readable image ({len(buf)} bytes: {err})") from err
        h, w, _ = self._declared()
        if (img.height, img.width) != (h, w):
            raise FrameSourceError(
                f"{self.path}: row {i}: the image header says {img.height}x{img.width}, info.json declares {h}x{w} "
                "(rule: an image is decoded only at its declared size; no image bombs)"
            )
        return img

    @staticmethod
    def _kind(img) -> tuple[int, str]:
        return (1, "uint16") if img.mode in DEPTH_MODES else (3, "uint8")

    def probe(self) -> Probe:
        """Row count and the first image's size and kind (its header only)."""
        h, w, c = self._declared()
        data, paths = image_cells(self.column)
        n = len(data)
        if n == 0:
            return Probe(0, h, w, c, "uint8")
        img = self._open(0, data, paths)
        channels, dtype = self._kind(img)
        return Probe(n, img.height, img.width, channels, dtype)

    def frames(self) -> Iterator[np.ndarray]:
        self._declared()
        data, paths = image_cells(self.column)
        first = None
        for i in range(len(data)):
            img = self._open(i, data, paths)
            kind = self._kind(img)
            first = first or kind
            if kind != first:
                raise FrameSourceError(f"{self.path}: row {i} is a {img.mode} image, row 0 was {'16-bit grey' if first[0] == 1 else 'colour'}")
            try:
                if kind[0] == 1:
                    raw = np.asarray(img)
                    if raw.dtype != np.uint16 and (raw.min(initial=0) < 0 or raw.max(initial=0) > 65535):
                        raise FrameSourceError(f"{self.path}: row {i}: {img.mode} image values outside 0..65535 (not 16-bit depth)")
                    out = raw.astype(np.uint16).reshape(img.height, img.width, 1)
                else:
                    out = np.asarray(img.convert("RGB"), dtype=np.uint8)
            except (OSError, ValueError) as err:
                raise FrameSourceError(f"{self.path}: row {i}: image fails to decode ({err})") from err
            yield out
