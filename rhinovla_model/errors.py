"""Errors of the model package (one family, under the toolkit's RhinoVLAError)."""

from __future__ import annotations

from rhinovla_data.contract.errors import RhinoVLAError


class ModelError(RhinoVLAError):
    """Bad model input or configuration: says what, actual vs expected, and the rule."""


class CheckpointError(ModelError):
    """A checkpoint cannot be read, or belongs to another preset / mixture."""


class ArtifactError(CheckpointError):
    """A quantized deploy artifact cannot be loaded: a file or key is missing, or it serves another robot / preset."""
