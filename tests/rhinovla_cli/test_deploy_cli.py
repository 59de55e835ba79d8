"""`rhinovla-deploy` end to end: the console script, its files, its errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from rhinovla_cli.deploy import main

SCRIPT = Path(sys.executable).parent / "rhinovla-deploy"


def test_emulate_console_script(tmp_path):
    out = subprocess.run([str(SCRIPT), "emulate", "--hardware", "r1", "--model", "rhinovla", "--ladder",
                          "--json", str(tmp_path / "r1.json"), "--plot", str(tmp_path / "r1.png"),
                          "--markdown", str(tmp_path / "r1.md")], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    rep = json.loads((tmp_path / "r1.json").read_text())
    assert {"hardware", "model", "stages", "total_ms", "hz", "ladder", "vlm_op_shares", "ops"} <= set(rep)
    assert len(rep["ladder"]) == 4
    assert (tmp_path / "r1.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "r1.md").read_text()
    assert "| vision encoder |" in md and "paper (ms)" in md
    assert "| total |" in out.stdout


def test_emulate_bad_input_exit_2(tmp_path, capsys):
    assert main(["emulate", "--hardware", "tpu9", "--json", str(tmp_path / "x.json")]) == 2
    assert "known hardware: " in capsys.readouterr().err
    assert main(["emulate", "--model", "pi05", "--optimizations", "fp4", "--json", str(tmp_path / "x.json")]) == 2
    assert not (tmp_path / "x.json").exists()


def test_quantize_demo(tmp_path, capsys):
    out = tmp_path / "deploy"
    assert main(["quantize", "--demo", "--instance", "0", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "weight bytes" in printed
    assert "not loadable as a policy: " in printed and "norm_stats.json: missing" in printed  # --demo has no run statistics
    rep = json.loads((out / "quant_report.json").read_text())
    assert rep["instance_id"] == 0 and rep["action_error"]["per_group"]
    assert main(["quantize", "--demo", "--instance", "0", "--out", str(out)]) == 2  # refuses to overwrite


def test_quantize_bad_run_dir(tmp_path, capsys):
    assert main(["quantize", str(tmp_path), "--instance", "0", "--out", str(tmp_path / "d")]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_measure_a_run_and_its_artifact_on_the_same_inputs(tmp_path, capsys):
    """`measure --checkpoint` times a training run and its deploy artifact; the JSON is `measure --preset`'s."""
    import torch

    from rhinovla_model import checkpoint as ck
    from rhinovla_model.config import get_preset
    from rhinovla_model.model import RhinoVLA

    torch.manual_seed(0)
    cfg = get_preset("tiny")
    model = RhinoVLA(cfg, (0, 3))
    params = model.trainable_parameters()
    opt = torch.optim.AdamW(list(params.values()), lr=1e-3)
    ck.save_checkpoint(tmp_path / "run", 1, model=model, optimizer=opt, opt_names=list(params), trainer_state={"step": 1},
                       config={"format": ck.FORMAT, "model": cfg.to_dict(), "instance_ids": [0, 3], "vlm_path": None},
                       norm_stats={}, vlm_from_path=False)
    assert main(["quantize", str(tmp_path / "run"), "--instance", "0", "--out", str(tmp_path / "deploy")]) == 0
    common = ["--repeats", "1", "--steps", "2"]
    docs = {}
    for name in ("run", "deploy"):
        assert main(["measure", "--checkpoint", str(tmp_path / name), *common, "--json", str(tmp_path / f"{name}.json")]) == 0, name
        docs[name] = json.loads((tmp_path / f"{name}.json").read_text())["measured"]
    keys = {"preset", "device", "steps", "views", "repeats", "threads", "prefix_tokens", "prompt_tokens", "stages", "median", "spread"}
    assert keys <= set(docs["run"]) and keys <= set(docs["deploy"])  # measure_model's JSON, as `measure --preset` writes it
    assert set(docs["run"]["stages"]) == set(docs["deploy"]["stages"]) == {"vision_encoder", "prefill", "denoising_step", "total"}
    assert docs["run"]["prefix_tokens"] == docs["deploy"]["prefix_tokens"] == 281  # the same fixed inputs (3 views, 83 prompt bytes)
    assert docs["run"]["kind"].startswith("training checkpoint") and docs["deploy"]["kind"] == "deploy artifact (W8A16)"
    assert "tiles" in docs["deploy"]["w8a16_kernels"]
    assert main(["measure", "--preset", "tiny", "--checkpoint", str(tmp_path / "run")]) == 2
    assert main(["measure", "--checkpoint", str(tmp_path / "nothing")]) == 2
    assert "cannot load it" in capsys.readouterr().err
