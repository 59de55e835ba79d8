"""The one error of camera frame sources (its own module: frames.py and image_header.py both raise it)."""

from __future__ import annotations


class FrameSourceError(Exception):
    """A camera source cannot be read; the message names the file and what failed."""
