"""Errors of the deploy package (one family, under the toolkit's RhinoVLAError)."""

from __future__ import annotations

from rhinovla_data.contract.errors import RhinoVLAError


class DeployError(RhinoVLAError):
    """Bad deploy input (hardware spec, model name, run dir, option): says what, actual vs expected, the rule."""
