from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from rhinovla_cli.train import main
from rhinovla_model.checkpoint import resolve_checkpoint
from rhinovla_model.errors import CheckpointError
from rhinovla_model.fakes import fake_batch
from rhinovla_model.loss import sample_time
from rhinovla_model.train import TrainError, TrainOptions, lr_at, run

REPO = Path(__file__).resolve().parents[2]
MIX = REPO / "configs" / "mix.yaml"


def _opts(out, demo_data_dir, **kw) -> TrainOptions:
    base = dict(mix=str(MIX), preset="tiny", out=str(out), data_dir=str(demo_data_dir), batch_size=2, progress=False, val_every=1000)
    return TrainOptions(**{**base, **kw})


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, demo_data_dir):
    out = tmp_path_factory.mktemp("runs") / "tiny3"
    run(_opts(out, demo_data_dir, max_steps=3))
    return out


def test_overfits_one_fixed_batch_by_10x(tiny_model, tiny_cfg):
    b = fake_batch(tiny_cfg, 4, [0, 1, 0, 10])
    g = torch.Generator().manual_seed(1)
    noise, t = torch.randn(b["actions"].shape, generator=g), sample_time(4, tiny_cfg.loss, g)
    opt = torch.optim.AdamW(tiny_model.trainable_parameters().values(), lr=3e-3)
    first = None
    for _ in range(60):
        out = tiny_model(b, noise, t)
        first = float(out.fm) if first is None else first
        out.loss.backward()
        opt.step()
        opt.zero_grad()
        if float(out.fm) * 10 <= first:
            break
    assert float(out.fm) * 10 <= first, (first, float(out.fm))


def test_resume_equals_straight_run(tmp_path, demo_data_dir, capsys):
    """Crossing the warmup (2 steps): 4 steps of a 6-step plan + resume to 6 == 6 straight steps.

    Step 4 (index 3) is past the warmup, where a 4-step plan's cosine would differ from the 6-step one.
    """
    straight = run(_opts(tmp_path / "a", demo_data_dir, max_steps=6, warmup_steps=2))
    run(_opts(tmp_path / "b", demo_data_dir, max_steps=6, warmup_steps=2, stop_at=4))
    resumed = run(_opts(tmp_path / "b", demo_data_dir, max_steps=6, warmup_steps=2, resume=True))
    assert resumed["start"] == 4 and straight["start"] == 0
    wa = load_file(str(resolve_checkpoint(tmp_path / "a") / "model.safetensors"))
    wb = load_file(str(resolve_checkpoint(tmp_path / "b") / "model.safetensors"))
    assert wa.keys() == wb.keys()
    assert all(torch.equal(wa[k], wb[k]) for k in wa), [k for k in wa if not torch.equal(wa[k], wb[k])][:5]
    oa = load_file(str(resolve_checkpoint(tmp_path / "a") / "optimizer.safetensors"))
    ob = load_file(str(resolve_checkpoint(tmp_path / "b") / "optimizer.safetensors"))
    assert all(torch.equal(oa[k], ob[k]) for k in oa)
    la = [json.loads(x) for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    lb = [json.loads(x) for x in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lb] == [1, 2, 3, 4, 5, 6]
    assert [r["loss"] for r in la] == [r["loss"] for r in lb]
    lr = [r["lr"] for r in lb]
    assert lr == [lr_at(s, 1e-3, 2, 6) for s in range(6)] and lr[0] < lr[1] == lr[2] > lr[3] > lr[5]  # warmup, then cosine
    assert lr[3] != lr_at(3, 1e-3, 2, 4)  # what a 4-step plan would have used
    state = json.loads((resolve_checkpoint(tmp_path / "b") / "trainer_state.json").read_text())
    assert state["schedule"] == {"kind": "linear-warmup-cosine-to-0.1", "total_steps": 6, "warmup_steps": 2, "lr": 1e-3}
    # a longer --max-steps would silently stretch the cosine: refused, nothing written
    before = _snapshot(tmp_path / "b")
    args = ["--mix", str(MIX), "--preset", "tiny", "--out", str(tmp_path / "b"), "--data-dir", str(demo_data_dir), "--batch-size", "2",
            "--warmup-steps", "2", "--max-steps", "12", "--resume"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "LR schedule is total 6 steps, warmup 2, lr 0.001; this resume would make it total 12 steps" in err
    assert "--replan-schedule" in err
    assert _snapshot(tmp_path / "b") == before


def test_resume_with_replan_schedule_continues_on_the_new_plan(tiny_run, demo_data_dir, tmp_path):
    run_dir = tmp_path / "r"
    shutil.copytree(tiny_run, run_dir)  # 3 steps of a 3-step plan, warmup 5 (the preset's)
    with pytest.raises(TrainError, match="LR schedule is total 3 steps, warmup 5"):
        run(_opts(run_dir, demo_data_dir, max_steps=5, resume=True))
    s = run(_opts(run_dir, demo_data_dir, max_steps=5, resume=True, replan_schedule=True))
    assert s["start"] == 3 and s["steps"] == 5
    rec = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rec] == [1, 2, 3, 4, 5] and [r["lr"] for r in rec[3:]] == [lr_at(3, 1e-3, 5, 5), lr_at(4, 1e-3, 5, 5)]
    state = json.loads((resolve_checkpoint(run_dir) / "trainer_state.json").read_text())
    assert state["schedule"]["total_steps"] == 5 and state["step"] == 5


def test_run_dir_outputs(tiny_run):
    ck = resolve_checkpoint(tiny_run)
    assert sorted(p.name for p in ck.iterdir()) == ["config.json", "ema.safetensors", "model.safetensors", "norm_stats.json",
                                                   "optimizer.safetensors", "trainer_state.json"]
    assert {p.name for p in tiny_run.iterdir()} >= {"run.json", "mix.yaml", "metrics.jsonl", "val.jsonl", "checkpoints"}
    rec = [json.loads(x) for x in (tiny_run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rec] == [1, 2, 3] and all(r["per_instance"] for r in rec)
    val = json.loads((tiny_run / "val.jsonl").read_text().splitlines()[-1])
    assert val["step"] == 3 and val["val_loss"] > 0 and "arm_0" in val["val_mae"] and "reserved" not in val["val_mae"]
    state = json.loads((ck / "trainer_state.json").read_text())
    assert state["step"] == 3 and state["sampler"]["format"] == "rhinovla-mixture-sampler/1"
    assert state["world_size"] == 1 and len(state["rank_fingerprints"]) == 1 and state["precision"] == "fp32"
    assert state["schedule"] == {"kind": "linear-warmup-cosine-to-0.1", "total_steps": 3, "warmup_steps": 5, "lr": 1e-3}


def _snapshot(d):
    return {p.relative_to(d): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_existing_run_dir_is_not_overwritten_without_resume(tiny_run, demo_data_dir, capsys):
    before = _snapshot(tiny_run)
    assert main(["--mix", str(MIX), "--preset", "tiny", "--out", str(tiny_run), "--data-dir", str(demo_data_dir), "--max-steps", "2"]) == 2
    assert "exists and is not empty; pass --resume" in capsys.readouterr().err
    assert _snapshot(tiny_run) == before


def test_checkpoint_from_another_preset_is_refused(tiny_run, demo_data_dir):
    from rhinovla_model.policy import RhinoVLAPolicy

    before = _snapshot(tiny_run)
    with pytest.raises(CheckpointError, match="checkpoint is preset 'tiny', this run is preset 'full'"):
        run(_opts(tiny_run, demo_data_dir, preset="full", max_steps=5, resume=True))
    with pytest.raises(CheckpointError, match="checkpoint is preset 'tiny', this run is preset 'full'"):
        RhinoVLAPolicy.from_checkpoint(tiny_run, preset="full")
    assert _snapshot(tiny_run) == before


def test_corrupted_safetensors_is_a_clear_error_and_nothing_is_overwritten(tiny_run, demo_data_dir, tmp_path):
    from rhinovla_model.policy import RhinoVLAPolicy

    bad = tmp_path / "bad"
    shutil.copytree(tiny_run, bad)
    f = resolve_checkpoint(bad) / "model.safetensors"
    f.write_bytes(f.read_bytes()[:100])
    before = _snapshot(bad)
    with pytest.raises(CheckpointError, match=r"model.safetensors: not a readable safetensors file .*damaged"):
        RhinoVLAPolicy.from_checkpoint(bad)
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        run(_opts(bad, demo_data_dir, max_steps=3, resume=True))  # the run's own schedule: the weights are read
    assert _snapshot(bad) == before


def test_mix_with_different_slot_schema_versions_is_refused(demo_data_dir, tmp_path, capsys):
    other = tmp_path / "data" / "old_g1"
    shutil.copytree(demo_data_dir / "demo" / "agibot_g1", other)
    side = other / "meta" / "rhinovla.json"
    doc = json.loads(side.read_text())
    doc["slot_schema_version"] = 99
    side.write_text(json.dumps(doc))
    mix = tmp_path / "mix.yaml"
    mix.write_text(f"data_dir: {tmp_path / 'data'}\ndatasets:\n  - {{path: {demo_data_dir / 'demo' / 'agibot_g1'}}}\n  - {{path: old_g1}}\n")
    out = tmp_path / "run"
    assert main(["--mix", str(mix), "--preset", "tiny", "--out", str(out), "--max-steps", "2"]) == 2
    err = capsys.readouterr().err
    assert "slot_schema_version 99 != 1" in err and "datasets of one mixture share the slot schema" in err
    assert not out.exists()


def test_post_train_instance_without_an_adapter_slot(tiny_run, demo_data_dir, tmp_path):
    with pytest.raises(TrainError, match=r"--instance 7 has no adapter slot in the pre-trained checkpoint \(slots: \[0, 1, 10"):
        run(_opts(tmp_path / "pt", demo_data_dir, max_steps=2, post_train=True, instance=7, from_ckpt=str(tiny_run)))
    assert not (tmp_path / "pt").exists()


@pytest.mark.slow
def test_cli_tiny_50_steps_with_falling_loss(demo_data_dir, tmp_path):
    env = {**os.environ, "RHINOVLA_DATA_DIR": str(demo_data_dir)}
    cmd = [sys.executable, "-m", "rhinovla_cli.train", "--mix", "configs/mix.yaml", "--preset", "tiny", "--max-steps", "50",
           "--out", str(tmp_path / "run"), "--no-progress"]
    p = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    loss = [json.loads(x)["loss"] for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert len(loss) == 50
    assert sum(loss[-10:]) / 10 < 0.8 * sum(loss[:10]) / 10, (loss[:10], loss[-10:])


def test_post_train_changes_only_that_robots_adapter(tiny_run, demo_data_dir, tmp_path):
    mix = tmp_path / "dex.yaml"
    mix.write_text(f"data_dir: {demo_data_dir}\nviews: [head_rgb, left_wrist_rgb, right_wrist_rgb]\ndatasets:\n  - {{path: demo/agibot_g1_dexhand}}\n")
    out = tmp_path / "pt"
    run(_opts(out, demo_data_dir, mix=str(mix), max_steps=2, post_train=True, instance=1, from_ckpt=str(tiny_run)))
    before = load_file(str(resolve_checkpoint(tiny_run) / "model.safetensors"))
    after = load_file(str(resolve_checkpoint(out) / "model.safetensors"))
    ids = json.loads((resolve_checkpoint(out) / "config.json").read_text())["instance_ids"]
    slot = ids.index(1)
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert changed and all(".lora_" in k and k.startswith("expert.") for k in changed), changed
    for k in changed:
        rest = [i for i in range(before[k].shape[0]) if i != slot]
        assert torch.equal(before[k][rest], after[k][rest])  # other robots' adapters untouched
    norms = json.loads((resolve_checkpoint(out) / "norm_stats.json").read_text())
    assert {"0", "1"} <= set(norms["instances"])  # keeps the pre-training robots' statistics


def test_full_preset_without_local_weights_is_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "f"
    assert main(["--mix", str(MIX), "--preset", "full", "--out", str(out), "--max-steps", "1"]) == 2
    assert "--preset full needs --vlm-path DIR" in capsys.readouterr().err
    assert not out.exists()
