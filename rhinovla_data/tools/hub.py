"""Dataset names and the Hugging Face Hub, the way lerobot does them.

A dataset is named by a `repo_id` (`user/name`); without an explicit root it lives at
`$HF_LEROBOT_HOME/<repo_id>` (lerobot's own default, `~/.cache/huggingface/lerobot`).
Uploading goes through lerobot's own `LeRobotDataset.push_to_hub` (needs network and a token).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from rhinovla_data.contract.errors import RhinoVLAError

REPO_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[A-Za-z0-9][\w.-]*$")


def check_repo_id(repo_id: str) -> str:
    if not REPO_ID.match(repo_id or ""):
        raise RhinoVLAError(f"--repo-id {repo_id!r}: expected USER/NAME (letters, digits, '-', '_', '.'), as on the Hugging Face Hub")
    return repo_id


def lerobot_home() -> Path:
    """lerobot's dataset root, resolved as `lerobot.utils.constants.HF_LEROBOT_HOME` does (that module
    imports torch; huggingface_hub's HF_HOME is the same base without it)."""
    from huggingface_hub.constants import HF_HOME

    return Path(os.getenv("HF_LEROBOT_HOME", Path(HF_HOME) / "lerobot")).expanduser()


def default_root(repo_id: str) -> Path:
    return lerobot_home() / check_repo_id(repo_id)


def push_to_hub(root: str | Path, repo_id: str, *, private: bool | None = None) -> None:
    """Upload a finished dataset with lerobot's own uploader (our sidecar files travel with meta/)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from rhinovla_data.sources.media import video_backend

    ds = LeRobotDataset(check_repo_id(repo_id), root=Path(root), video_backend=video_backend())
    try:
        ds.push_to_hub(private=private)
    except Exception as err:  # network, auth, hub errors: all end the same way for the user
        raise RhinoVLAError(f"push of {root} to the Hub as {repo_id} failed ({type(err).__name__}: {err}); the local dataset is complete") from err
