"""RhinoVLAPolicy on the quantized deploy artifact: loads, runs the fused W8A16 layers, and stays close
to the float policy on real validation samples of the demo mixture (fp32 and bf16 references)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from rhinovla_cli.deploy import main as deploy_main
from rhinovla_deploy.deploy import QUANT_PREFIXES
from rhinovla_deploy.quant import W8A16Config, W8A16Linear
from rhinovla_model.w8a16 import KERNELS
from rhinovla_model.errors import ArtifactError, ModelError
from rhinovla_model.policy import RhinoVLAPolicy
from rhinovla_model.train import TrainOptions, open_mixture, run

MIX = Path(__file__).resolve().parents[2] / "configs" / "mix.yaml"
INSTANCE = 0
N_VAL = 8  # validation observations
# Tolerance of W8A16 vs the fp32 policy, as a fraction of the fp32 actions' mean |value| over active
# slots (slot units). Measured on the tiny preset: W8A16 0.21 %, bf16 autocast 0.14 % (10 Euler steps).
REL_TOL = 0.01
SAME_ORDER = 10.0  # W8A16's error is within this factor of bf16's, either way


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, demo_data_dir):
    out = tmp_path_factory.mktemp("policy-w8a16") / "run"
    run(TrainOptions(mix=str(MIX), preset="tiny", out=str(out), data_dir=str(demo_data_dir), batch_size=2, max_steps=2, progress=False))
    return out


@pytest.fixture(scope="module")
def deploy_dir(run_dir):
    out = run_dir.parent / "deploy"
    assert deploy_main(["quantize", str(run_dir), "--instance", str(INSTANCE), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def val_observations(demo_data_dir):
    """Policy observations (slot units, raw frames) of the validation draws of instance 0's datasets."""
    from rhinovla_data.train.loader import MixtureDataset
    from rhinovla_data.train.sampler import MixtureSampler

    mix = open_mixture(str(MIX), str(demo_data_dir))
    ds = MixtureDataset(mix)
    vs = MixtureSampler(mix.sizes, mix.alpha, [d.weight for d in mix.datasets], seed=mix.seed + 7919)  # as train.validate
    obs = []
    for j in vs.global_draws(0, 400).tolist():
        _, raw = ds.raw(int(j))
        if raw.instance_id == INSTANCE:
            obs.append({"instance_id": raw.instance_id, "task": raw.task, "state": raw.state, "state_mask": raw.state_mask,
                        "images": dict(raw.frames)})
        if len(obs) == N_VAL:
            break
    assert len(obs) == N_VAL, f"only {len(obs)} validation draws of instance {INSTANCE}"
    return obs


def _predict_all(policy: RhinoVLAPolicy, observations, bf16: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(N, H, 72) actions and (N, 72) masks; the policy's generator gives observation n the n-th noise draw."""
    acts, masks = [], []
    for o in observations:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            a, m = policy.predict(o)
        acts.append(a)
        masks.append(m)
    return np.stack(acts), np.stack(masks)


def _mae(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    sel = np.broadcast_to(mask[:, None, :], a.shape)  # (N, H, 72) active slots
    return float(np.abs(a - b)[sel].mean())


def test_quantize_run_carries_what_the_policy_needs(run_dir, deploy_dir):
    from rhinovla_model.checkpoint import resolve_checkpoint

    assert {p.name for p in deploy_dir.iterdir()} == {"model.safetensors", "quant_report.json", "config.json", "norm_stats.json"}
    ckpt = resolve_checkpoint(run_dir)
    assert json.loads((deploy_dir / "norm_stats.json").read_text()) == json.loads((ckpt / "norm_stats.json").read_text())
    doc = json.loads((deploy_dir / "config.json").read_text())
    assert doc["instance_id"] == INSTANCE and doc["vlm_path"] is None and doc["w8a16"] == W8A16Config().to_dict()


def test_policy_predicts_with_the_fused_w8a16_layers(deploy_dir, val_observations, monkeypatch):
    p = RhinoVLAPolicy.from_checkpoint(deploy_dir, seed=0)
    report = json.loads((deploy_dir / "quant_report.json").read_text())
    qlin = [m for m in p.model.modules() if isinstance(m, W8A16Linear)]
    assert len(qlin) == report["quantization"]["quantized_linears"] > 20
    assert not [n for n, m in p.model.named_modules() if isinstance(m, nn.Linear) and n.startswith(QUANT_PREFIXES)]
    assert not any("lora_" in n and t.numel() for n, t in p.model.named_parameters())  # adapters merged away
    assert all(m.qweight.dtype == torch.int8 for m in qlin)
    ran: dict[str, set] = {k: set() for k in KERNELS}
    for name, fn in list(KERNELS.items()):  # record which layer ran which kernel
        monkeypatch.setitem(KERNELS, name, lambda layer, x, name=name, fn=fn: ran[name].add(id(layer)) or fn(layer, x))
    monkeypatch.setattr(W8A16Linear, "dequantize", lambda self: pytest.fail("predict dequantized a whole W8A16 weight"))
    actions, mask = p.predict(val_observations[0])
    assert actions.shape == (30, 72) and np.isfinite(actions).all() and (actions[:, ~mask] == 0).all()
    assert mask.tolist() == p.norm["instances"][str(INSTANCE)]["action_mask"]
    assert set().union(*ran.values()) == {id(m) for m in qlin} and not ran["reference"]  # every layer ran an int8 kernel
    # the tiny preset's weights are all below gemv_min_weight: dispatch-bound, so every call takes the tiles
    assert {m.kernel_for(1) for m in qlin} == {"tiles"} and len(ran["tiles"]) == len(qlin)


def test_w8a16_policy_matches_fp32_and_bf16_on_validation_samples(run_dir, deploy_dir, val_observations):
    fp32, m32 = _predict_all(RhinoVLAPolicy.from_checkpoint(run_dir, seed=0), val_observations)
    bf16, m16 = _predict_all(RhinoVLAPolicy.from_checkpoint(run_dir, seed=0), val_observations, bf16=True)
    w8, m8 = _predict_all(RhinoVLAPolicy.from_checkpoint(deploy_dir, seed=0), val_observations)
    assert np.array_equal(m32, m8) and np.array_equal(m32, m16)
    assert (w8[~np.broadcast_to(m8[:, None, :], w8.shape)] == 0).all()
    scale = float(np.abs(fp32)[np.broadcast_to(m32[:, None, :], fp32.shape)].mean())
    e_w8, e_bf, e_w8_bf = _mae(w8, fp32, m32), _mae(bf16, fp32, m32), _mae(w8, bf16, m32)
    print(f"\nW8A16 policy vs fp32 on {N_VAL} validation samples of instance {INSTANCE} (slot units, active slots; "
          f"mean |fp32 action| {scale:.4f}): MAE W8A16-fp32 {e_w8:.3e} ({e_w8 / scale:.2%}), bf16-fp32 {e_bf:.3e} "
          f"({e_bf / scale:.2%}), W8A16-bf16 {e_w8_bf:.3e} ({e_w8_bf / scale:.2%})")
    assert 0 < e_w8 <= REL_TOL * scale, (e_w8, scale)
    assert 0 < e_bf and e_bf / SAME_ORDER <= e_w8 <= SAME_ORDER * e_bf, (e_w8, e_bf)
    assert e_w8_bf <= REL_TOL * scale


def test_demo_artifact_is_refused_naming_the_missing_statistics(tmp_path, capsys):
    out = tmp_path / "demo"
    assert deploy_main(["quantize", "--demo", "--instance", "0", "--out", str(out)]) == 0
    assert "not loadable as a policy" in capsys.readouterr().out
    with pytest.raises(ArtifactError, match=r"demo/norm_stats\.json: missing; without the run's normalization statistics"):
        RhinoVLAPolicy.from_checkpoint(out)


def test_artifact_errors_name_the_file_and_the_rule(deploy_dir, tmp_path):
    d = tmp_path / "copy"
    shutil.copytree(deploy_dir, d)
    with pytest.raises(ArtifactError, match=r"artifact is preset 'tiny', expected preset 'full'"):
        RhinoVLAPolicy.from_checkpoint(d, preset="full")
    p = RhinoVLAPolicy.from_checkpoint(d)
    with pytest.raises(ModelError, match=r"instance_id 1: this model has instance 0's adapter merged in and serves only it"):
        p.predict({"instance_id": 1, "state": np.zeros(72, np.float32)})
    norm = json.loads((d / "norm_stats.json").read_text())
    del norm["instances"][str(INSTANCE)]
    (d / "norm_stats.json").write_text(json.dumps(norm))
    with pytest.raises(ArtifactError, match=r"norm_stats\.json: no statistics for instance 0, the robot this artifact serves"):
        RhinoVLAPolicy.from_checkpoint(d)
    (d / "norm_stats.json").write_text("{}")
    with pytest.raises(ArtifactError, match=r"norm_stats\.json: lacks \['normalization', 'views', 'image_size', 'instances'\]"):
        RhinoVLAPolicy.from_checkpoint(d)
    from safetensors.torch import load_file, save_file

    shutil.copy(deploy_dir / "norm_stats.json", d / "norm_stats.json")
    t = load_file(str(d / "model.safetensors"))
    t.pop("expert.out.qweight")
    save_file(t, str(d / "model.safetensors"))
    unfit = r"model\.safetensors: does not fit the deploy graph .*'expert\.out\.weight'.*'expert\.out\.scales'"
    with pytest.raises(ArtifactError, match=unfit):
        RhinoVLAPolicy.from_checkpoint(d)
