"""lerobot's frame-time tolerance, the one number every reader and check of frame times shares.

lerobot 0.6 loads a frame only when a decoded frame lies within `tolerance_s` of the time asked
for (`LeRobotDataset(tolerance_s=1e-4)`, datasets/video_utils.py `decode_video_frames_pyav`;
its dataset checks compare `timestamp` with `frame_index / fps` with the same tolerance). A row
time closer than this to its grid time is on the grid; a frame further than this does not load.
"""

from __future__ import annotations

TOLERANCE_S = 1e-4  # seconds: lerobot's default `tolerance_s`
