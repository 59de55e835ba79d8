"""The optional `diffusion` extra: what lerobot's diffusion policy needs (diffusers), not a default dependency.

The extra is `lerobot[diffusion]`, so diffusers comes at lerobot's own pin; uv.lock holds it, so
`uv sync --extra diffusion` installs the same version everywhere. With the extra installed,
lerobot's trainer runs its diffusion policy on a demo dataset (one CPU step, small sizes).
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
from importlib.metadata import requires
from pathlib import Path

import pytest
from packaging.requirements import Requirement

REPO = Path(__file__).resolve().parents[2]
LEROBOT_TRAIN = Path(sys.executable).with_name("lerobot-train")


def test_the_extra_is_lerobots_diffusion_extra_locked_and_not_a_default_dependency():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    (req,) = map(Requirement, project["optional-dependencies"]["diffusion"])
    assert req.name == "lerobot" and req.extras == {"diffusion"}
    assert not any(Requirement(d).name == "diffusers" or "diffusion" in Requirement(d).extras for d in project["dependencies"])
    lock = tomllib.loads((REPO / "uv.lock").read_text())
    pkgs = {p["name"]: p for p in lock["package"]}
    assert [d["name"] for d in pkgs["rhinovla"]["optional-dependencies"]["diffusion"]] == ["lerobot"]
    # the locked diffusers satisfies lerobot's own requirement of it
    want = next(Requirement(r) for r in requires("lerobot") if r.startswith("diffusers"))
    assert want.specifier.contains(pkgs["diffusers"]["version"]), (want, pkgs["diffusers"]["version"])


def test_lerobot_trains_its_diffusion_policy_with_the_extra(demo_dir, tmp_path):
    pytest.importorskip("diffusers", reason="the optional extra is not installed here: uv sync --extra diffusion")
    root = demo_dir / "demo" / "galbot_g1"  # rgb views only (a depth view needs --policy.input_features, see the README)
    cmd = [
        str(LEROBOT_TRAIN), "--policy.type=diffusion", f"--dataset.repo_id=rhinovla/{root.name}", f"--dataset.root={root}",
        "--dataset.video_backend=pyav", "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false",
        "--policy.pretrained_backbone_weights=null", "--policy.down_dims=[32, 64]", "--policy.diffusion_step_embed_dim=32",
        "--policy.horizon=8", "--policy.n_action_steps=4", "--policy.n_obs_steps=2", "--policy.crop_shape=[48, 64]",
        "--steps=1", "--batch_size=2", "--num_workers=0", "--save_checkpoint=false", "--log_freq=1", f"--output_dir={tmp_path / 'diffusion'}",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, (r.stdout + r.stderr)[-4000:]
    assert "End of training" in r.stdout + r.stderr
