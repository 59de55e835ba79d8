"""What every console script shares: `--log-level` and the quiet media libraries."""

from __future__ import annotations

import argparse
import logging
import sys

LOG_LEVELS = ("debug", "info", "warning", "error")


def add_log_level(p: argparse.ArgumentParser, default: str = "warning") -> None:
    p.add_argument(
        "--log-level", choices=LOG_LEVELS, default=default,
        help=f"messages shown on stderr (default {default}); debug also shows libav/FFmpeg and torchcodec output",
    )


def setup_logging(level: str, fmt: str = "%(levelname)s %(name)s: %(message)s") -> None:
    """Python logging at `level`; libav, SVT-AV1 and lerobot's torchcodec probe silent unless debug."""
    from rhinovla_data.sources.media import quiet_media_logs

    logging.basicConfig(level=getattr(logging, level.upper()), format=fmt, stream=sys.stderr, force=True)
    quiet_media_logs(verbose=level == "debug")


def add_repo_id(p: argparse.ArgumentParser) -> None:
    """`--repo-id USER/NAME` (repeatable): a dataset named as lerobot names it, beside DATASET_DIRs."""
    p.add_argument(
        "--repo-id", action="append", default=[], metavar="USER/NAME",
        help="a dataset by its lerobot name: $HF_LEROBOT_HOME/USER/NAME, where rhinovla-convert --repo-id writes it (repeatable)",
    )


def dataset_dirs(args: argparse.Namespace) -> list[str]:
    """The DATASET_DIRs, then each --repo-id resolved through HF_LEROBOT_HOME (as convert resolves it).
    Raises RhinoVLAError for a --repo-id that is not USER/NAME."""
    from rhinovla_data.tools.hub import default_root

    return [*args.datasets, *(str(default_root(r)) for r in args.repo_id)]
