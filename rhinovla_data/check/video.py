"""Validation rules on the video files: each mp4 opens at the dataset's fps, and (full mode) every
frame of every episode decodes at the timestamp LeRobotDataset will ask for.

Full mode decodes every packet with PyAV (the decoder lerobot falls back to) and checks, per
episode and frame, that a decoded frame lies within lerobot's `tolerance_s` of
`from_timestamp + frame / fps`; a frame lost to a corrupt packet mid-GOP (which the default
first/last-frame decode does not reach) is named with its episode and frame. The
meta/episodes rows are streamed; one video file's frame times are held at a time.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from rhinovla_data.check.meta import FPS_DATA, TOLERANCE_S, episode_rows
from rhinovla_data.check.report import ValidationReport

VIDEO_OPENS = "video files open"
DECODES = "every video frame decodes"


def _groups(root: Path, key: str) -> Iterator[tuple[tuple[Any, Any], list[tuple[int, float, int]]]]:
    """((chunk, file), [(episode, from_timestamp, length), ...]) per run of episodes stored in one file."""
    cols = ["episode_index", "length", f"videos/{key}/chunk_index", f"videos/{key}/file_index", f"videos/{key}/from_timestamp"]
    current, eps = None, []
    for row in episode_rows(root, cols):
        where = (row.get(cols[2]), row.get(cols[3]))
        if where != current and eps:
            yield current, eps
            eps = []
        current = where
        eps.append((row.get("episode_index"), row.get(cols[4]), row.get("length")))
    if eps:
        yield current, eps


def _decode_times(path: Path) -> tuple[np.ndarray, str | None]:
    """Presentation times (s) of every frame that decodes, and the error that stopped decoding (or None)."""
    import av

    from rhinovla_data.sources.frames import settled

    times: list[float] = []
    try:
        with av.open(str(path)) as c:
            stream = c.streams.video[0]
            stream.thread_type = "AUTO"
            with settled(stream):  # a decode error mid-file must not leave frame threads running into the free (deadlock)
                for frame in c.decode(stream):
                    times.append(float(frame.time) if frame.time is not None else float("nan"))
    except (av.error.FFmpegError, OSError, ValueError, IndexError) as err:
        return np.sort(np.asarray(times)), f"decoding stopped after {len(times)} frames ({type(err).__name__}: {err})"
    return np.sort(np.asarray(times)), None


def _nearest(times: np.ndarray, want: np.ndarray) -> np.ndarray:
    """For each wanted time, the nearest of the sorted `times` (inf when there is none)."""
    if not times.size:
        return np.full(len(want), np.inf)
    right = np.clip(np.searchsorted(times, want), 0, times.size - 1)
    left = np.clip(right - 1, 0, times.size - 1)
    return np.where(np.abs(times[left] - want) < np.abs(times[right] - want), times[left], times[right])


def check_videos(report: ValidationReport, root: Path, info: dict[str, Any], fps: int | None, *, full: bool, progress: bool = False) -> None:
    """Every video file of meta/episodes opens at `fps`; with `full`, every episode frame decodes."""
    pattern = info.get("video_path")
    keys = [k for k, ft in info.get("features", {}).items() if isinstance(ft, dict) and ft.get("dtype") == "video"]
    if not pattern or not keys:
        return
    import av

    t0, frames = time.perf_counter(), 0
    bar = tqdm(desc="validate: decode every frame", unit="frame", total=info.get("total_frames", 0) * len(keys),
               disable=not (progress and full), leave=False)
    for key in keys:
        for (chunk, file), eps in _groups(root, key):
            try:
                rel = pattern.format(video_key=key, chunk_index=chunk, file_index=file)
            except (KeyError, ValueError, IndexError) as err:
                report.add(VIDEO_OPENS, f"meta/info.json video_path {pattern!r}", f"cannot name the file of {key} ({err})")
                return
            path = root / rel
            first = f"episode {eps[0][0]}" + (f"-{eps[-1][0]}" if len(eps) > 1 else "")
            try:
                with av.open(str(path)) as c:
                    s = c.streams.video[0]
                    rate = s.average_rate or s.guessed_rate
            except (av.error.FFmpegError, OSError, IndexError) as err:
                report.add(VIDEO_OPENS, rel, f"{key} of {first} cannot be opened ({type(err).__name__}: {err})")
                continue
            if fps is not None and rate is not None and rate != fps:
                report.add(FPS_DATA, rel, f"the stream runs at {float(rate):g} fps, the dataset at {fps}")
            if not full:
                continue
            times, error = _decode_times(path)
            frames += len(times)
            bar.update(len(times))
            if error:
                report.add(DECODES, rel, error)
            if fps is None:
                continue
            for e, start, length in eps:
                if start is None or length is None:
                    continue  # "video spans match episodes" names it
                want = float(start) + np.arange(int(length)) / fps
                near = _nearest(times, want)
                miss = np.abs(near - want) > TOLERANCE_S
                report.add_many(DECODES, miss, lambda i, e=e, want=want, near=near, rel=rel: (
                    f"episode {e} frame {i[0]} ({key})",
                    f"no decodable frame at {want[i[0]]:.4f}s of {rel} (nearest {near[i[0]]:.4f}s); LeRobotDataset fails on it"))
    bar.close()
    if full:
        report.decoded_frames += frames
        report.decode_seconds += time.perf_counter() - t0
