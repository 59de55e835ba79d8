"""Training a user can run and judge (issue 30, item 6): held-out episodes, EMA, retention, what a run records,
trackers (TensorBoard, W&B offline), log_every, and `rhinovla-train eval` against two baselines.

One short run (3 steps of the tiny preset on the demo mixture) is shared; whether a longer run beats the
baselines is bench/train_eval.py (too slow for the default suite on 2 cores).
"""

from __future__ import annotations

import json
import logging
import random

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from rhinovla_cli.train import main
from rhinovla_model.checkpoint import resolve_checkpoint
from rhinovla_model.split import episode_split, held_out_episodes
from rhinovla_model.train import TrainOptions, run

REPO = __import__("pathlib").Path(__file__).resolve().parents[2]
MIX = REPO / "configs" / "mix.yaml"


def _opts(out, demo_data_dir, **kw) -> TrainOptions:
    base = dict(mix=str(MIX), preset="tiny", out=str(out), data_dir=str(demo_data_dir), batch_size=2, progress=False, val_every=1000)
    return TrainOptions(**{**base, **kw})


@pytest.fixture(scope="module")
def judged(tmp_path_factory, demo_data_dir):
    """A 3-step run with both trackers (W&B offline), log_every 2, a checkpoint every step, only the newest kept."""
    mp = pytest.MonkeyPatch()
    base = tmp_path_factory.mktemp("judge")
    mp.setenv("WANDB_MODE", "offline")
    mp.setenv("WANDB_SILENT", "true")
    mp.setenv("WANDB__SERVICE_WAIT", "300")  # wandb-core's start-up on a loaded machine (30 s by default; once not enough here)
    mp.setenv("WANDB_CACHE_DIR", str(base / "wandb-cache"))
    mp.setenv("WANDB_CONFIG_DIR", str(base / "wandb-config"))
    out = base / "run"
    s = run(_opts(out, demo_data_dir, max_steps=3, save_every=1, keep_last=1, log_every=2, log_with=("tensorboard", "wandb"),
                  warmup_steps=1))
    mp.undo()
    return out, s


def test_split_is_deterministic_and_by_episode():
    eps = list(range(10))
    held = held_out_episodes("g1", eps, 0.2)
    assert len(held) == 2 and held == held_out_episodes("g1", random.Random(3).sample(eps, 10), 0.2)  # order does not matter
    assert held_out_episodes("other", eps, 0.2) == held_out_episodes("other", eps[::-1], 0.2)  # another name: its own, stable rank
    assert held_out_episodes("g1", [4], 0.5) == [] and held_out_episodes("g1", [1, 2], 0.01) != []  # one episode: none; two: one
    assert held_out_episodes("g1", eps, 0.0) == [] and len(held_out_episodes("g1", eps, 0.95)) == 9  # one always left to train on
    for n in range(2, 12):  # the class: several sizes and fractions
        for f in (0.1, 0.2, 0.5):
            assert 1 <= len(held_out_episodes("d", list(range(n)), f)) <= n - 1


def test_the_trainer_never_draws_a_held_out_episode(judged, demo_data_dir):
    from rhinovla_data.train.loader import MixtureDataset
    from rhinovla_data.train.sampler import MixtureSampler
    from rhinovla_model.split import RowSubset
    from rhinovla_model.train import StepBatches, open_mixture

    out, s = judged
    state = json.loads((resolve_checkpoint(out) / "trainer_state.json").read_text())
    assert state["holdout"] == s["holdout"] and state["holdout"]["fraction"] == 0.2
    assert all(len(v) == 1 for v in state["holdout"]["held_out_episodes"].values())  # 6, 4, 2, 3 episodes -> one each
    ds = MixtureDataset(open_mixture(str(MIX), str(demo_data_dir)))
    split = episode_split(ds, 0.2)
    assert split.held_out == state["holdout"]["held_out_episodes"]
    sub = RowSubset(ds, split.train_rows)
    sampler = MixtureSampler(sub.sizes, ds.mix.alpha, [d.weight for d in ds.mix.datasets], seed=ds.mix.seed)
    for step in range(50):
        for k in StepBatches(sampler, 4, 0, 50).indices(step):
            i, row = ds.locate(int(sub.rows[k]))
            assert int(ds.tables[i].episode[row]) not in split.held_out[ds.tables[i].mix.name]
    val = [json.loads(ln) for ln in (out / "val.jsonl").read_text().splitlines()]
    assert val[-1]["on"] == "held-out episodes"


def test_ema_is_saved_and_used_unless_told_otherwise(judged):
    from rhinovla_model.policy import RhinoVLAPolicy

    out, _ = judged
    ck = resolve_checkpoint(out)
    raw, ema = load_file(str(ck / "model.safetensors")), load_file(str(ck / "ema.safetensors"))
    assert set(ema) <= set(raw) and any("lora_" in k for k in ema) and any(k.startswith("expert.") for k in ema)
    assert not any(k.startswith("backbone.vlm.") and "lora_" not in k for k in ema)  # trainable weights only
    assert any(not torch.equal(ema[k], raw[k]) for k in ema)  # the average lags the raw weights
    p = RhinoVLAPolicy.from_checkpoint(out)
    assert p.weights == "ema"
    params = dict(p.model.named_parameters())
    assert all(torch.equal(params[k].detach(), ema[k]) for k in ema)
    assert RhinoVLAPolicy.from_checkpoint(out, ema=False).weights == "raw"


def test_ema_is_the_decayed_average(tmp_path, demo_data_dir):
    """One step: ema = 0.99 * initial + 0.01 * updated, exactly (openpi's decay)."""
    from rhinovla_model.config import get_preset
    from rhinovla_model.model import RhinoVLA

    run(_opts(tmp_path / "r", demo_data_dir, max_steps=1, warmup_steps=0, holdout=0.2))
    ck = resolve_checkpoint(tmp_path / "r")
    ids = tuple(json.loads((ck / "config.json").read_text())["instance_ids"])
    torch.manual_seed(0)  # the run's seed: the same initial weights
    init = dict(RhinoVLA(get_preset("tiny"), ids).named_parameters())
    raw, ema = load_file(str(ck / "model.safetensors")), load_file(str(ck / "ema.safetensors"))
    for k in ema:
        assert torch.allclose(ema[k], 0.99 * init[k].detach() + 0.01 * raw[k], atol=1e-6), k


def test_retention_and_what_the_run_records(judged):
    out, _ = judged
    assert [p.name for p in (out / "checkpoints").glob("step_*")] == ["step_000003"]  # --keep-last 1, a checkpoint every step
    doc = json.loads((out / "run.json").read_text())
    inv = doc["invocations"][0]
    assert inv["options"]["max_steps"] == 3 and inv["options"]["keep_last"] == 1 and inv["start_step"] == 0
    assert inv["code"]["git_commit"] is None or len(inv["code"]["git_commit"]) == 40
    assert (out / "mix.yaml").read_text() == MIX.read_text() and inv["mix"]["path"] == str(MIX)
    state = json.loads((resolve_checkpoint(out) / "trainer_state.json").read_text())
    assert state["options"] == inv["options"] and state["code"] == inv["code"] and state["ema_decay"] == 0.99


def test_log_every_writes_window_means(judged):
    out, _ = judged
    recs = [json.loads(ln) for ln in (out / "metrics.jsonl").read_text().splitlines()]
    assert [(r["step"], r["steps"]) for r in recs] == [(2, 2), (3, 1)]  # every 2 steps, and the last one


def test_trackers_write_tensorboard_events_and_an_offline_wandb_run(judged):
    from tensorboardX.proto import event_pb2

    from rhinovla_data.sources.tfrecord import iter_records

    out, _ = judged
    events = sorted((out / "logs").rglob("events.out.tfevents.*"))
    tags = {}
    for f in events:
        for rec in iter_records(f, verify=True):
            e = event_pb2.Event.FromString(bytes(rec))
            for v in e.summary.value:
                tags.setdefault(v.tag, []).append(e.step)
    assert tags["train/loss"] == [2, 3] and "train/lr" in tags and "val/loss" in tags
    offline = list((out / "wandb").glob("offline-run-*"))
    assert offline and list(offline[0].glob("*.wandb")), sorted(p.name for p in (out / "wandb").iterdir())


def test_warmup_at_or_past_the_plan_is_warned(tmp_path, demo_data_dir, caplog):
    with caplog.at_level(logging.WARNING, logger="rhinovla_model.train"):
        run(_opts(tmp_path / "w", demo_data_dir, max_steps=2, warmup_steps=2, ema_decay=0.0))
    assert "warmup 2 steps >= total 2 steps" in caplog.text
    assert not (resolve_checkpoint(tmp_path / "w") / "ema.safetensors").exists()  # --ema-decay 0: no EMA kept


def test_replan_is_recorded(tmp_path, demo_data_dir):
    out = tmp_path / "rp"
    run(_opts(out, demo_data_dir, max_steps=4, stop_at=1, warmup_steps=1, ema_decay=0.0))
    run(_opts(out, demo_data_dir, max_steps=6, stop_at=2, warmup_steps=1, ema_decay=0.0, resume=True, replan_schedule=True))
    state = json.loads((resolve_checkpoint(out) / "trainer_state.json").read_text())
    assert state["replan_schedule"] is True
    assert [(h["step"], h["from"]["total_steps"], h["to"]["total_steps"]) for h in state["schedule_history"]] == [(1, 4, 6)]
    assert len(json.loads((out / "run.json").read_text())["invocations"]) == 2


def test_bad_options_are_refused_before_anything_is_written(tmp_path, demo_data_dir):
    from rhinovla_model.train import TrainError

    for kw, msg in ((dict(log_with=("mlflow",)), "--log-with mlflow: unknown"), (dict(keep_last=0), "--keep-last must be >= 1"),
                    (dict(holdout=1.0), "--holdout must be in"), (dict(ema_decay=1.0), "--ema-decay must be in"),
                    (dict(log_every=0), "--log-every must be >= 1")):
        with pytest.raises(TrainError, match=msg):
            run(_opts(tmp_path / "bad", demo_data_dir, max_steps=1, **kw))
        assert not (tmp_path / "bad").exists()


def test_eval_scores_the_model_against_both_baselines(judged, demo_data_dir, capsys):
    from rhinovla_data.train.loader import MixtureDataset
    from rhinovla_model.evaluate import baselines, chunk_starts
    from rhinovla_model.train import open_mixture

    out, _ = judged
    assert main(["eval", str(out), "--data-dir", str(demo_data_dir), "--no-progress", "--stride", "10"]) == 0
    printed = capsys.readouterr().out
    assert "| slot group | model MAE | hold-last MAE | mean MAE |" in printed and "beats both baselines" in printed
    rep = json.loads((out / "eval" / "metrics.json").read_text())
    assert rep["weights"] == "ema" and set(rep["per_group"]) == {"model", "hold_last", "mean"}
    assert (out / "eval" / "chunks.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the mean baseline's arm_0 MAE, counted by hand from the tables (slot units, supervised unpadded entries)
    ds = MixtureDataset(open_mixture(str(out / "mix.yaml"), str(demo_data_dir)))
    split = episode_split(ds, 0.2)
    arm0 = list(range(7))
    errs = []
    starts = [f for rows in split.held_rows for f in chunk_starts(ds, rows, 10)]
    assert len(starts) == rep["chunks"]
    for flat in starts:
        i, row = ds.locate(flat)
        t = ds.tables[i]
        end = t.ep_to[int(t.episode[row])]
        rows = np.arange(row, min(row + ds.horizon, end))  # the unpadded steps of the chunk
        mean = np.asarray(t.mix.norm_stats["action"]["mean"])
        m = t.action_mask[rows][:, arm0]
        errs += np.abs(t.action[rows][:, arm0] - mean[arm0])[m].tolist()
        hold = baselines(ds, flat)["hold_last"]
        assert np.allclose(hold[0][t.state_mask[row]], t.state[row][t.state_mask[row]])  # the current state, held
    assert rep["per_group"]["mean"]["arm_0"]["mae"] == pytest.approx(float(np.mean(errs)), rel=1e-5)
    assert rep["per_group"]["mean"]["arm_0"]["n"] == len(errs)
    assert main(["eval", str(out), "--mix", str(out.parent / "absent.yaml")]) == 2  # a mixture file that is not there: exit 2


def test_eval_refuses_a_run_without_a_held_out_split(tmp_path, demo_data_dir, capsys):
    out = tmp_path / "nohold"
    run(_opts(out, demo_data_dir, max_steps=1, holdout=0.0, ema_decay=0.0))
    assert main(["eval", str(out), "--data-dir", str(demo_data_dir)]) == 2
    err = capsys.readouterr().err
    assert "did not hold out episodes" in err or "nothing it has not trained on" in err
