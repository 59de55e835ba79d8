"""Data-parallel training: every trainable parameter reaches the loss (DDP needs it), and a real
2-process run on CPU (torchrun, gloo) keeps the ranks' weights identical with a globally normalized loss."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import torch
from safetensors.torch import load_file

from rhinovla_model.checkpoint import resolve_checkpoint
from rhinovla_model.fakes import fake_batch
from rhinovla_model.loss import GlobalSum, sample_time
from rhinovla_model.model import RhinoVLA

REPO = Path(__file__).resolve().parents[2]
MIX = REPO / "configs" / "mix.yaml"


def test_every_trainable_parameter_gets_a_gradient(tiny_model, tiny_cfg):
    """DDP (find_unused_parameters=False) refuses a step where a trainable parameter is not in the graph."""
    params = tiny_model.trainable_parameters()
    lora = {n.split(".layers.")[1].split(".lora_")[0] for n in params if n.startswith("backbone.")}
    last = tiny_cfg.text.num_hidden_layers - 1  # the last layer the expert reads K/V from
    assert {m for m in lora if m.startswith(f"{last}.")} == {f"{last}.self_attn.k_proj", f"{last}.self_attn.v_proj"}
    assert f"{last - 1}.mlp.down_proj" in lora and "0.self_attn.q_proj" in lora
    b = fake_batch(tiny_cfg, 4, [0, 1, 0, 10])
    g = torch.Generator().manual_seed(1)
    tiny_model(b, torch.randn(b["actions"].shape, generator=g), sample_time(4, tiny_cfg.loss, g)).loss.backward()
    assert not [n for n, p in params.items() if p.grad is None]


def _rank_inputs(demo_data_dir, cfg, rank: int, bs: int):
    """What rank `rank` of a 2-process run trains on at step 0: its batch, noise and flow times."""
    from rhinovla_data.train.loader import MixtureDataset, collate
    from rhinovla_data.train.sampler import MixtureSampler
    from rhinovla_model.train import StepBatches, open_mixture, step_generator

    mix = open_mixture(str(MIX), str(demo_data_dir))
    sampler = MixtureSampler(mix.sizes, mix.alpha, [d.weight for d in mix.datasets], seed=mix.seed, rank=rank, world_size=2)
    ds = MixtureDataset(mix)
    batch = collate([ds[i] for i in StepBatches(sampler, bs, 0, 1).indices(0)])
    gen = step_generator(0, 0, rank)
    noise = torch.randn(batch["actions"].shape, generator=gen)
    return batch, noise, sample_time(bs, cfg.loss, gen)


def test_two_processes_on_cpu(demo_data_dir, tmp_path, tiny_cfg):
    out = tmp_path / "ddp"
    torchrun = Path(sys.executable).with_name("torchrun")
    env = {**os.environ, "RHINOVLA_DATA_DIR": str(demo_data_dir), "OMP_NUM_THREADS": "1"}
    cmd = [str(torchrun), "--standalone", "--nproc_per_node", "2", "-m", "rhinovla_cli.train", "--mix", str(MIX), "--preset", "tiny",
           "--max-steps", "3", "--batch-size", "2", "--val-every", "1000", "--holdout", "0", "--out", str(out), "--no-progress"]  # the whole mixture, as _rank_inputs reads it
    p = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    ck = resolve_checkpoint(out)
    state = json.loads((ck / "trainer_state.json").read_text())
    assert state["world_size"] == 2 and state["step"] == 3
    # both ranks hold the checkpoint's weights
    from rhinovla_model.train import weights_fingerprint

    saved = load_file(str(ck / "model.safetensors"))
    assert len(state["rank_fingerprints"]) == 2
    assert state["rank_fingerprints"] == [weights_fingerprint({n: saved[n] for n in state["param_names"]})] * 2
    # step 1's loss is the masked mean over BOTH ranks' batches (numerators and denominators summed)
    rec = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rec] == [1, 2, 3]
    torch.manual_seed(0)
    model = RhinoVLA(tiny_cfg, tuple(json.loads((ck / "config.json").read_text())["instance_ids"]))
    model.trainable_parameters()
    sent = []

    def record(x):  # numerators (FM, FM base, residual) and denominator this rank sends
        sent.append(x)
        return x

    with torch.no_grad():
        for r in range(2):
            model(*_rank_inputs(demo_data_dir, tiny_cfg, r, 2), reduce=GlobalSum(record, 1))
    num, den = (sent[0] + sent[1])[:-1], float(sent[0][-1] + sent[1][-1])
    lc = tiny_cfg.loss
    want = float(num[0] + lc.base_weight * num[1] + lc.residual_weight * num[2]) / (den + lc.eps)
    assert abs(rec[0]["loss"] - want) < 1e-4 * want, (rec[0]["loss"], want)
    per_rank = [float(s[0] + lc.base_weight * s[1] + lc.residual_weight * s[2]) / (float(s[-1]) + lc.eps) for s in sent]
    assert float(sent[0][-1]) != float(sent[1][-1]) and abs(rec[0]["loss"] - sum(per_rank) / 2) > 1e-3 * want
