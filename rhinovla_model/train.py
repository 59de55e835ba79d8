"""Training library of `rhinovla-train` (the command line lives in rhinovla_cli.train): TrainOptions -> run().

    from rhinovla_cli.demos import build_demo   # optional: builds missing `demo:` datasets
    summary = run(TrainOptions(mix="configs/mix.yaml", preset="tiny", max_steps=50), builder=build_demo)

Pre-training trains the VLM LoRA, the shared Action Expert and the routed instance LoRAs (the
Qwen3-VL base is frozen). Post-training (`post_train=True, instance=ID, from_ckpt=RUN`) trains only
the adapter of that instance; every dataset of the mixture must be that robot.

Determinism: the batch of step s is a pure function of (mixture seed, s) (the mixture sampler's
global draw sequence), and the flow noise / time of step s come from a generator seeded with
(seed, s, rank); with the weights and AdamW state saved in safetensors, `resume=True` continues
exactly where the run stopped: k steps + resume + (N - k) steps == N straight steps.
LR schedule: linear warmup then cosine to 10 % over `max_steps` (`stop_at` ends a run earlier
without changing the plan). The plan (total steps, warmup, lr) is stored in trainer_state.json; a
resume that would change it is refused (TrainError) unless `replan_schedule=True`, which re-plans
from the resumed step on.
Data parallel (torchrun / accelerate launch): DDP through accelerate, each rank its own shard of
the mixture draws; the loss is normalized by the GLOBAL masked numerator / denominator (summed
over ranks every step); at every checkpoint the ranks compare a fingerprint of their trainable
weights (RankMismatchError if they differ) and trainer_state.json records world_size and them.
Precision: "fp32", or "bf16" (accelerate's bf16 autocast; the frozen VLM parameters are stored in
bf16, trainable ones stay fp32). `grad_checkpointing` recomputes VLM and expert layers in backward.
Outputs: RUN_DIR/metrics.jsonl (one line per step: step, loss, fm, fm_base, residual, lr (global
batch under DDP), per_instance (rank 0's shard)), RUN_DIR/val.jsonl (validation: masked FM loss with fixed noise, and MAE per slot
group of the sampled chunk over the active slots, in normalized units), RUN_DIR/checkpoints/.
An existing RUN_DIR is never overwritten without resume; bad input raises a RhinoVLAError
subclass before anything is written.

This package never imports rhinovla_cli or converters: the demo dataset builder, if any, is
injected by the caller (`run(..., builder=...)`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler

from rhinovla_data.contract.schema import load_yaml, schema_dir, slot_space
from rhinovla_data.train.loader import MixtureDataset, collate
from rhinovla_data.train.mixture import Mixture, load_mixture
from rhinovla_data.train.sampler import MixtureSampler
from rhinovla_model import checkpoint as ck
from rhinovla_model.config import PRESETS, ModelConfig, get_preset
from rhinovla_model.ema import EMA
from rhinovla_model.errors import ModelError
from rhinovla_model.loss import GlobalSum, sample_actions, sample_time
from rhinovla_model.model import RhinoVLA
from rhinovla_model.runinfo import code_revision, record_invocation
from rhinovla_model.split import RowSubset, episode_split

log = logging.getLogger(__name__)


class TrainError(ModelError):
    """Bad training invocation; nothing was written."""


class RankMismatchError(ModelError):
    """The data-parallel ranks hold different weights after a step (a bug, not bad input)."""


PRECISIONS = ("fp32", "bf16")
TRACKERS = ("tensorboard", "wandb")


@dataclass
class TrainOptions:
    mix: str
    preset: str = "tiny"
    max_steps: int = 1000
    out: str | None = None
    resume: bool = False
    post_train: bool = False
    instance: int | None = None
    from_ckpt: str | None = None
    vlm_path: str | None = None
    data_dir: str | None = None
    batch_size: int | None = None
    num_workers: int | None = None
    lr: float | None = None
    seed: int = 0
    save_every: int | None = None
    val_every: int | None = None
    progress: bool = True
    warmup_steps: int | None = None  # None: the preset's train.warmup_steps
    stop_at: int | None = None  # stop after this step; the schedule still plans max_steps
    replan_schedule: bool = False  # resume: accept a changed schedule (re-planned from the resumed step)
    precision: str = "fp32"  # fp32 | bf16
    grad_checkpointing: bool = False
    log_with: tuple[str, ...] = ()  # accelerate trackers: tensorboard, wandb (WANDB_MODE=offline works without network)
    log_every: int | None = None  # None: the preset's train.log_every
    ema_decay: float | None = None  # None: the preset's train.ema_decay; 0: keep no EMA
    keep_last: int | None = None  # keep only the N newest checkpoints (None: all)
    holdout: float = 0.2  # fraction of each dataset's episodes held out of training (rhinovla_model.split)


# -- data --------------------------------------------------------------------------------------


# builder(name, out_dir) writes the demo dataset `name` into out_dir (rhinovla_cli.demos.build_demo)
DemoBuilder = Callable[[str, Path], Any]


def open_mixture(path: str, data_dir: str | None, builder: DemoBuilder | None = None) -> Mixture:
    """Load the mixture; missing `demo:` datasets are built with `builder` (None: they must exist already)."""
    return load_mixture(path, builder=builder, data_dir=data_dir)


def registered_instance_ids() -> set[int]:
    """instance_id of every robot YAML in schemas/robots/ (each gets an adapter slot at pre-training)."""
    out = set()
    for f in sorted((schema_dir() / "robots").glob("*.yaml")):
        doc = load_yaml(f)
        if isinstance(doc, dict) and isinstance(doc.get("instance_id"), int):
            out.add(doc["instance_id"])
    return out


def norm_payload(mix: Mixture) -> dict[str, Any]:
    """What inference needs to turn model outputs into robot units, per instance."""
    inst = {}
    for d in mix.datasets:
        st = d.norm_stats
        inst[str(d.instance_id)] = {
            "robot": d.robot,
            "stats": st,
            "action_mask": [int(c) > 0 for c in st["action"]["count"]],
            "state_mask": [int(c) > 0 for c in st["state"]["count"]],
        }
    return {"normalization": mix.normalization, "views": list(mix.views), "image_size": mix.image_size,
            "horizon": mix.horizon, "slot_schema_version": slot_space().version, "instances": inst}


class StepBatches(Sampler[list[int]]):
    """Batches of steps [start, stop): the batch of step s is this rank's draws [s*B, (s+1)*B)."""

    def __init__(self, sampler: MixtureSampler, batch_size: int, start: int, stop: int):
        self.s, self.bs, self.start, self.stop = sampler, batch_size, start, stop
        self.per_epoch = len(sampler)

    def indices(self, step: int) -> list[int]:
        q = np.arange(step * self.bs, (step + 1) * self.bs)
        e, k = np.divmod(q, self.per_epoch)
        g = e * self.s.num_samples + self.s.rank + k * self.s.world_size
        return [int(self.s.global_draws(int(x), int(x) + 1)[0]) for x in g]

    def __len__(self) -> int:
        return max(0, self.stop - self.start)

    def __iter__(self):
        for step in range(self.start, self.stop):
            yield self.indices(step)


def lr_at(step: int, base: float, warmup: int, total: int) -> float:
    """Linear warmup then cosine decay to 10 % of base."""
    if step < warmup:
        return base * (step + 1) / warmup
    frac = min(1.0, (step - warmup) / max(1, total - warmup))
    return base * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * frac)))


def step_generator(seed: int, step: int, rank: int) -> torch.Generator:
    return torch.Generator().manual_seed((seed * 1_000_003 + step) * 1009 + rank)


def plan_schedule(total: int, warmup: int, lr: float) -> dict[str, Any]:
    """The LR schedule as stored in trainer_state.json (what lr_at is called with)."""
    return {"kind": "linear-warmup-cosine-to-0.1", "total_steps": int(total), "warmup_steps": int(warmup), "lr": float(lr)}


def _show_schedule(d: dict[str, Any] | None) -> str:
    return "none stored" if d is None else f"total {d['total_steps']} steps, warmup {d['warmup_steps']}, lr {d['lr']:g}"


def check_schedule(stored: dict[str, Any] | None, planned: dict[str, Any], where: Path, replan: bool) -> None:
    """Refuse a resume whose schedule differs from the stored one, unless replan."""
    if stored == planned:
        return
    if replan:
        log.info("%s: LR schedule re-planned: %s -> %s", where, _show_schedule(stored), _show_schedule(planned))
        return
    raise TrainError(f"{where / 'trainer_state.json'}: the run's LR schedule is {_show_schedule(stored)}; this resume would make it "
                     f"{_show_schedule(planned)} (--max-steps / --warmup-steps / --lr), which changes the LR of every remaining step "
                     "(rule: --resume continues the stored schedule; end a run early with --stop-at, or pass --replan-schedule "
                     "to re-plan from the resumed step)")


def weights_fingerprint(tensors: dict[str, torch.Tensor]) -> str:
    """sha256 over (name, fp32 bytes) of the tensors in name order: equal iff the weights are."""
    h = hashlib.sha256()
    for n in sorted(tensors):
        h.update(n.encode())
        h.update(tensors[n].detach().float().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


# -- validation --------------------------------------------------------------------------------


@torch.no_grad()
def validate(model: RhinoVLA, ds, mix: Mixture, cfg: ModelConfig, batches: int, bs: int, seed: int) -> dict[str, Any]:
    """Masked FM loss (fixed noise / t) and MAE per slot group over active slots of the sampled chunk.

    `ds`: the held-out episodes (a RowSubset of the mixture: the trainer passes its split's), or the whole
    MixtureDataset. The draws are a fixed mixture sample of it (sampler seed + 7919), so every validation
    of a run sees the same chunks.
    """
    was = model.training
    model.eval()
    sizes = list(getattr(ds, "sizes", mix.sizes))
    keep = [i for i, n in enumerate(sizes) if n > 0]  # a dataset with no held-out episode takes no draws
    starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    kept = np.concatenate([[0], np.cumsum([sizes[i] for i in keep])]).astype(np.int64)
    vs = MixtureSampler([sizes[i] for i in keep], mix.alpha, [mix.datasets[i].weight for i in keep], seed=mix.seed + 7919)

    def flat(j: int) -> int:  # sampler index (over the kept datasets) -> index of ds
        d = int(np.searchsorted(kept, j, side="right") - 1)
        return int(starts[keep[d]] + j - kept[d])

    space = slot_space()
    num, den = 0.0, 0.0
    err = {g: [0.0, 0] for g in space.groups if g != space.reserved_group}
    group_of = np.array([s.group for s in space.slots])
    for i in range(batches):
        idx = vs.global_draws(i * bs, (i + 1) * bs).tolist()
        batch = collate([ds[flat(j)] for j in idx])
        g = torch.Generator().manual_seed(seed * 31 + i)
        out = model(batch, torch.randn(batch["actions"].shape, generator=g), sample_time(len(idx), cfg.loss, g))
        num += float((out.per_sample * out.weight_sum).sum())
        den += float(out.weight_sum.sum())
        pred = sample_actions(model, batch, cfg.loss.num_steps, generator=g).cpu()  # (B, H, 72)
        m = batch["loss_mask"].bool() & (batch["loss_weight"] > 0)
        diff = (pred - batch["actions"]).abs()
        for grp in err:
            sel = m[..., torch.from_numpy(group_of == grp)]
            if sel.any():
                err[grp][0] += float(diff[..., torch.from_numpy(group_of == grp)][sel].sum())
                err[grp][1] += int(sel.sum())
    model.train(was)
    return {"val_loss": num / max(den, 1e-12), "val_mae": {g: s / n for g, (s, n) in err.items() if n}}


# -- the run -----------------------------------------------------------------------------------


def window_record(window: list[dict[str, Any]]) -> dict[str, Any]:
    """One metrics.jsonl line for the steps of `window`: their mean losses, the last step and lr, mean per-instance FM."""
    last = window[-1]
    mean = lambda k: float(np.mean([r[k] for r in window]))  # noqa: E731
    inst: dict[str, list[float]] = {}
    for r in window:
        for k, v in r["per_instance"].items():
            inst.setdefault(k, []).append(v)
    return {"step": last["step"], "loss": mean("loss"), "fm": mean("fm"), "fm_base": mean("fm_base"), "residual": mean("residual"),
            "lr": last["lr"], "per_instance": {k: float(np.mean(v)) for k, v in sorted(inst.items())}, "steps": len(window)}


def tracker_values(rec: dict[str, Any]) -> dict[str, float]:
    """The scalars a tracker gets for one metrics record (train/loss, train/fm, ..., train/fm/instance_<id>)."""
    out = {f"train/{k}": rec[k] for k in ("loss", "fm", "fm_base", "residual", "lr")}
    out.update({f"train/fm/instance_{k}": v for k, v in rec["per_instance"].items()})
    return out


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested options -> flat {a.b: scalar} (what trackers take as a run's config)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v if isinstance(v, (int, float, str, bool)) or v is None else str(v)
    return out


def _append(path: Path, rec: dict[str, Any]) -> None:
    with path.open("a", encoding="utf-8") as f:
        f.write(json.dumps(rec) + "\n")


def _truncate_jsonl(path: Path, last_step: int) -> None:
    if path.is_file():
        keep = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip() and json.loads(ln)["step"] <= last_step]
        path.write_text("".join(k + "\n" for k in keep), encoding="utf-8")


def _plan(o: TrainOptions) -> tuple[Path, Path | None]:
    """Check the invocation before anything is written: (run dir, checkpoint to resume or None)."""
    if o.preset not in PRESETS:
        raise TrainError(f"--preset {o.preset!r}: unknown (known: {', '.join(PRESETS)})")
    if o.post_train and (o.instance is None or (o.from_ckpt is None and not o.resume)):
        raise TrainError("--post-train needs --instance ID and --from RUN_DIR (the pre-trained run), or --resume of a post-train run")
    if not o.resume and not o.post_train and o.vlm_path is None and get_preset(o.preset).tokenizer != "bytes":
        raise TrainError(f"--preset {o.preset} needs --vlm-path DIR: a local Qwen3-VL checkpoint (weights + tokenizer); nothing is downloaded")
    if o.max_steps < 1:
        raise TrainError(f"--max-steps must be >= 1, got {o.max_steps}")
    if o.stop_at is not None and not 1 <= o.stop_at <= o.max_steps:
        raise TrainError(f"--stop-at {o.stop_at}: must be in [1, --max-steps {o.max_steps}] "
                         "(rule: it ends a run early inside its schedule)")
    if o.warmup_steps is not None and o.warmup_steps < 0:
        raise TrainError(f"--warmup-steps must be >= 0, got {o.warmup_steps}")
    if o.precision not in PRECISIONS:
        raise TrainError(f"--precision {o.precision!r}: unknown (known: {', '.join(PRECISIONS)})")
    bad = [t for t in o.log_with if t not in TRACKERS]
    if bad:
        raise TrainError(f"--log-with {','.join(bad)}: unknown (known: {', '.join(TRACKERS)})")
    for t, mod in (("tensorboard", "tensorboardX"), ("wandb", "wandb")):
        if t in o.log_with and importlib.util.find_spec(mod) is None and not (t == "tensorboard" and importlib.util.find_spec("tensorboard")):
            raise TrainError(f"--log-with {t}: the {mod} package is not installed (pip install 'rhinovla[wandb]' for W&B)")
    if o.log_every is not None and o.log_every < 1:
        raise TrainError(f"--log-every must be >= 1, got {o.log_every}")
    if o.keep_last is not None and o.keep_last < 1:
        raise TrainError(f"--keep-last must be >= 1, got {o.keep_last} (rule: the newest checkpoint is always kept)")
    if o.ema_decay is not None and not 0.0 <= o.ema_decay < 1.0:
        raise TrainError(f"--ema-decay must be in [0, 1) (0: no EMA), got {o.ema_decay}")
    if not 0.0 <= o.holdout < 1.0:
        raise TrainError(f"--holdout must be in [0, 1), got {o.holdout}")
    out = Path(o.out) if o.out else Path("out/runs") / f"{o.preset}-{datetime.now(UTC):%Y%m%d-%H%M%S}"
    if o.resume:
        if not out.exists():
            raise TrainError(f"--resume: {out} does not exist (nothing to resume)")
        return out, ck.resolve_checkpoint(out)
    if out.exists() and any(out.iterdir()):
        raise TrainError(f"{out} exists and is not empty; pass --resume to continue that run or choose another --out (nothing was overwritten)")
    return out, None


def run(o: TrainOptions, builder: DemoBuilder | None = None) -> dict[str, Any]:
    """Train; returns a summary. Raises RhinoVLAError subclasses on bad input (before writing).

    `builder` builds missing `demo:` datasets of the mixture (the CLI passes rhinovla_cli.demos.build_demo);
    without one, every dataset must exist already.
    """
    out, resume_ckpt = _plan(o)
    mix = open_mixture(o.mix, o.data_dir, builder)
    mix_ids = sorted({d.instance_id for d in mix.datasets})
    state: dict[str, Any] = {}
    if resume_ckpt is not None:
        cfg, doc = ck.read_config(resume_ckpt, expect_preset=o.preset)
        instance_ids = tuple(doc["instance_ids"])
        state = ck.read_json(resume_ckpt, "trainer_state.json")
        if state.get("post_train_instance") != (o.instance if o.post_train else None):
            raise TrainError(f"{resume_ckpt}: run mode post_train_instance={state.get('post_train_instance')!r}, "
                             f"this invocation {o.instance if o.post_train else None!r} (resume with the same flags)")
        weights_from, vlm_path = resume_ckpt, doc.get("vlm_path") if o.vlm_path is None else o.vlm_path
    elif o.post_train:
        src = ck.resolve_checkpoint(o.from_ckpt)
        cfg, doc = ck.read_config(src, expect_preset=o.preset)
        instance_ids = tuple(doc["instance_ids"])
        weights_from, vlm_path = src, doc.get("vlm_path") if o.vlm_path is None else o.vlm_path
    else:
        cfg = get_preset(o.preset)
        instance_ids = tuple(sorted(set(mix_ids) | registered_instance_ids()))
        weights_from, vlm_path = None, o.vlm_path
    problems = []
    for d in mix.datasets:
        if d.instance_id not in instance_ids:
            problems.append(f"dataset {d.name!r} has instance_id {d.instance_id}, which has no adapter slot (slots: {list(instance_ids)})")
        if o.post_train and d.instance_id != o.instance:
            problems.append(f"dataset {d.name!r} is instance {d.instance_id}; post-training --instance {o.instance} takes only that robot's data")
    if o.post_train and o.instance not in instance_ids:
        problems.append(f"--instance {o.instance} has no adapter slot in the pre-trained checkpoint (slots: {list(instance_ids)})")
    if mix.horizon != cfg.expert.horizon:
        problems.append(f"mixture horizon {mix.horizon} != model horizon {cfg.expert.horizon}")
    if mix.image_size != cfg.image_size:
        problems.append(f"mixture image_size {mix.image_size} != model image_size {cfg.image_size}")
    if problems:
        raise TrainError(f"{o.mix}: " + "; ".join(problems))
    tc = cfg.train
    bs = o.batch_size or tc.batch_size
    lr = o.lr or tc.lr
    schedule = plan_schedule(o.max_steps, tc.warmup_steps if o.warmup_steps is None else o.warmup_steps, lr)
    if schedule["warmup_steps"] >= schedule["total_steps"]:
        log.warning("warmup %d steps >= total %d steps (--max-steps): the LR never leaves its warmup ramp and never decays "
                    "(pass --warmup-steps below --max-steps)", schedule["warmup_steps"], schedule["total_steps"])
    history = list(state.get("schedule_history", []))
    if resume_ckpt is not None:
        check_schedule(state.get("schedule"), schedule, resume_ckpt, o.replan_schedule)
        if state.get("schedule") != schedule:  # --replan-schedule accepted a change: say so in the checkpoints to come
            history.append({"step": int(state["step"]), "from": state.get("schedule"), "to": schedule})
    save_every = o.save_every or tc.save_every
    val_every = o.val_every or tc.val_every
    log_every = o.log_every or tc.log_every
    ema_decay = tc.ema_decay if o.ema_decay is None else o.ema_decay
    workers = tc.num_workers if o.num_workers is None else o.num_workers

    from accelerate import Accelerator
    from accelerate.utils import ProjectConfiguration

    accel = Accelerator(cpu=not torch.cuda.is_available(), mixed_precision="bf16" if o.precision == "bf16" else "no",
                        log_with=list(o.log_with) or None,
                        project_config=ProjectConfiguration(project_dir=str(out), logging_dir=str(out / "logs")))
    torch.manual_seed(o.seed)
    model = RhinoVLA(cfg, instance_ids, vlm_path)
    if weights_from is not None:
        ck.load_model_weights(model, weights_from, vlm_from_path=vlm_path is not None)
    post = o.instance if o.post_train else None
    params = model.trainable_parameters(post)
    if o.precision == "bf16":
        model.backbone.frozen_to_(torch.bfloat16)
    if o.grad_checkpointing:
        model.set_grad_checkpointing(True)
    if post is not None:  # only the target slot's rows of the stacked adapters learn
        slot = int(model.expert.slots(torch.tensor([post]))[0])
        for p in params.values():
            keep = torch.zeros(p.shape[0], *([1] * (p.dim() - 1)))
            keep[slot] = 1
            p.register_hook(lambda g, keep=keep: g * keep.to(g.device))
    decay = [n for n in params if "lora_" not in n and params[n].dim() >= 2]
    no_decay = [n for n in params if n not in decay]
    names = decay + no_decay
    opt = torch.optim.AdamW([{"params": [params[n] for n in decay], "weight_decay": tc.weight_decay},
                             {"params": [params[n] for n in no_decay], "weight_decay": 0.0}], lr=lr)
    start = 0
    ema_state = None
    if resume_ckpt is not None:
        ck.load_optimizer(opt, names, ck.load_tensors(resume_ckpt / "optimizer.safetensors"), resume_ckpt)
        start = int(state["step"])
        if ema_decay > 0 and (resume_ckpt / "ema.safetensors").is_file():
            ema_state = ck.load_tensors(resume_ckpt / "ema.safetensors")
    ema = EMA(params, ema_decay, ema_state) if ema_decay > 0 else None
    model, opt = accel.prepare(model, opt)
    raw_opt = getattr(opt, "optimizer", opt)
    core: RhinoVLA = accel.unwrap_model(model)
    world = accel.num_processes
    reduce = GlobalSum(lambda x: accel.reduce(x, reduction="sum"), world) if world > 1 else None

    full = MixtureDataset(mix)
    split = episode_split(full, state.get("holdout", {}).get("fraction", o.holdout) if resume_ckpt is not None else o.holdout)
    if resume_ckpt is not None and "holdout" in state and state["holdout"]["held_out_episodes"] != split.held_out:
        raise TrainError(f"{resume_ckpt}: the mixture's episodes changed since the run started: held out "
                         f"{state['holdout']['held_out_episodes']} then, {split.held_out} now (rule: a run trains on one split)")
    if any(len(r) == 0 for r in split.train_rows):
        raise TrainError(f"{o.mix}: a dataset has no training frames left after holding out {split.held_out} (lower --holdout)")
    ds = RowSubset(full, split.train_rows)  # the trainer never sees a held-out episode
    held = RowSubset(full, split.held_rows)
    sampler = MixtureSampler(ds.sizes, mix.alpha, [d.weight for d in mix.datasets], seed=mix.seed,
                             rank=accel.process_index, world_size=accel.num_processes)
    stop = max(start, o.stop_at or o.max_steps)
    loader = DataLoader(ds, batch_sampler=StepBatches(sampler, bs, start, stop), collate_fn=collate, num_workers=workers)
    out.mkdir(parents=True, exist_ok=True)
    if accel.is_main_process:
        record_invocation(out, o, o.mix, start)
    if o.log_with:
        accel.init_trackers(out.name, config=_flat({**dataclasses.asdict(o), "schedule": schedule, "ema_decay": ema_decay}),
                            init_kwargs={"wandb": {"dir": str(out), "name": out.name}})
    metrics, val_file = out / "metrics.jsonl", out / "val.jsonl"
    _truncate_jsonl(metrics, start)
    _truncate_jsonl(val_file, start)
    config_doc = {"format": ck.FORMAT, "model": cfg.to_dict(), "instance_ids": list(instance_ids), "vlm_path": vlm_path}
    norms = norm_payload(mix)
    if resume_ckpt is not None or o.post_train:  # keep the other robots' statistics of the source run
        old = ck.read_json(weights_from, "norm_stats.json")
        norms["instances"] = {**old.get("instances", {}), **norms["instances"]}

    def save(step: int) -> Path | None:
        """Every rank: compare weight fingerprints; the main process writes the checkpoint."""
        from accelerate.utils import gather_object

        prints = gather_object([weights_fingerprint(params)])  # one per rank
        if len(set(prints)) > 1:
            raise RankMismatchError(f"step {step}: the {world} ranks hold different trainable weights (fingerprints {prints}); "
                                    "rule: data-parallel ranks apply the same averaged update")
        if not accel.is_main_process:
            return None
        tstate = {"format": ck.FORMAT, "step": step, "seed": o.seed, "batch_size": bs, "lr": lr, "schedule": schedule,
                  "schedule_history": history, "replan_schedule": o.replan_schedule, "ema_decay": ema_decay,
                  "holdout": split.to_dict(), "options": dataclasses.asdict(o), "code": code_revision(),
                  "world_size": world, "rank_fingerprints": prints, "precision": o.precision,
                  "sampler": sampler.state_dict(consumed=(step * bs) % len(sampler)) | {"epoch": (step * bs) // len(sampler)},
                  "post_train_instance": post, "param_names": names, "mix": str(o.mix),
                  "datasets": [{"name": d.name, "instance_id": d.instance_id, "samples": d.samples} for d in mix.datasets]}
        return ck.save_checkpoint(out, step, model=core, optimizer=raw_opt, opt_names=names, trainer_state=tstate,
                                  config=config_doc, norm_stats=norms, vlm_from_path=vlm_path is not None,
                                  ema=None if ema is None else ema.tensors(), keep_last=o.keep_last)

    from tqdm import tqdm

    bar = tqdm(total=stop, initial=start, desc=f"rhinovla-train {cfg.preset}", disable=not o.progress, dynamic_ncols=True)
    losses, t0, last_ckpt, saved, val, window = [], time.perf_counter(), None, False, None, []
    model.train()
    for step, batch in zip(range(start, stop), loader, strict=True):
        cur_lr = lr_at(step, lr, schedule["warmup_steps"], schedule["total_steps"])
        for g in raw_opt.param_groups:
            g["lr"] = cur_lr
        gen = step_generator(o.seed, step, accel.process_index)
        noise = torch.randn(batch["actions"].shape, generator=gen)
        t = sample_time(noise.shape[0], cfg.loss, gen)
        res = model(batch, noise, t, reduce=reduce)
        accel.backward(res.loss)
        if tc.grad_clip > 0:
            accel.clip_grad_norm_(list(params.values()), tc.grad_clip)
        opt.step()
        opt.zero_grad(set_to_none=True)
        if ema is not None:
            ema.update(params)
        per_inst = {}
        for iid in sorted(set(batch["instance_id"].tolist())):
            sel = batch["instance_id"] == iid
            w = res.weight_sum[sel.to(res.weight_sum.device)]
            per_inst[str(iid)] = float((res.per_sample[sel.to(w.device)] * w).sum() / w.sum().clamp_min(1e-12))
        rec = {"step": step + 1, "loss": float(res.loss.detach()), "fm": float(res.fm), "fm_base": float(res.fm_base),
               "residual": float(res.residual), "lr": cur_lr, "per_instance": per_inst}
        losses.append(rec["loss"])
        window.append(rec)
        done = step + 1
        if done % log_every == 0 or done == stop:  # one record per log_every steps: the window's means
            rec = window_record(window)
            window = []
            if accel.is_main_process:
                _append(metrics, rec)
            if o.log_with:
                accel.log(tracker_values(rec), step=done)
        bar.update(1)
        bar.set_postfix(loss=f"{losses[-1]:.4f}")
        if done % save_every == 0 or done == stop:  # every rank (save() compares them), the same steps on each
            last_ckpt, saved = save(done), True
        if accel.is_main_process and (done % val_every == 0 or done == stop):
            with accel.autocast():
                val = {"step": done, **validate(core, held if len(held) else ds, mix, cfg, tc.val_batches, bs, o.seed)}
            val["on"] = "held-out episodes" if len(held) else "training episodes (--holdout 0)"
            _append(val_file, val)
            if o.log_with:
                accel.log({"val/loss": val["val_loss"], **{f"val/mae/{g}": v for g, v in val["val_mae"].items()}}, step=done)
    bar.close()
    if o.log_with:
        accel.end_training()
    elapsed = time.perf_counter() - t0
    if not saved:
        last_ckpt = save(stop)
    accel.wait_for_everyone()
    return {"run_dir": str(out), "steps": stop, "start": start, "first_loss": losses[0] if losses else None, "holdout": split.to_dict(),
            "last_loss": losses[-1] if losses else None, "seconds": elapsed, "s_per_step": elapsed / max(1, len(losses)),
            "checkpoint": str(last_ckpt), "val": val, "world_size": world, "rank": accel.process_index}
