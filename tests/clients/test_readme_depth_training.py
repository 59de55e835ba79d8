"""The README's `--policy.input_features` JSON for a dataset with a depth view, run by lerobot-train.

The command is read out of README.md ("Using a dataset with lerobot, ..."), not restated here,
and run on the demo AgiBot G1 dataset it names (tests/conftest.py builds it as the README says);
only the dataset root, the output dir and small ACT sizes (two CPU steps in seconds, not
minutes) are changed.
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
LEROBOT_TRAIN = Path(sys.executable).with_name("lerobot-train")
SMALL_ACT = ["--policy.dim_model=32", "--policy.dim_feedforward=64", "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1",
             "--policy.chunk_size=10", "--policy.n_action_steps=10", "--log_freq=1"]


def readme_command() -> list[str]:
    blocks = re.findall(r"```bash\n(.*?)```", (REPO / "README.md").read_text(encoding="utf-8"), flags=re.S)
    (block,) = [b for b in blocks if "--policy.input_features=" in b]
    (cmd,) = [c for c in block.replace("\\\n", " ").splitlines() if "lerobot-train" in c]
    return shlex.split(cmd)


def test_readme_input_features_train_act_on_a_dataset_with_a_depth_view(demo_dir, tmp_path):
    argv = readme_command()
    assert argv[:3] == ["uv", "run", "lerobot-train"]
    opts = dict(a.split("=", 1) for a in argv[3:])
    root = demo_dir / opts["--dataset.root"].removeprefix("data/")  # the README's data/demo/agibot_g1
    features = json.loads((root / "meta" / "info.json").read_text())["features"]
    wanted = json.loads(opts["--policy.input_features"])
    depth = [k for k, ft in features.items() if ft["dtype"] == "video" and (ft.get("info") or {}).get("is_depth_map")]
    assert depth and not set(depth) & set(wanted)  # the dataset has a depth view; the JSON leaves it out
    for key, ft in wanted.items():  # every listed feature is the dataset's, at its shape
        h, w, c = features[key]["shape"] if ft["type"] == "VISUAL" else (None, None, None)
        assert ft["shape"] == ([c, h, w] if ft["type"] == "VISUAL" else features[key]["shape"]), key
    opts |= {"--dataset.root": str(root), "--output_dir": str(tmp_path / "act")}
    cmd = [str(LEROBOT_TRAIN), *(f"{k}={v}" for k, v in opts.items()), *SMALL_ACT]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-4000:]
    assert "End of training" in out and "step:2" in out
