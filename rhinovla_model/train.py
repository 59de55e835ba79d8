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

import hashlib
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
from rhinovla_model.errors import ModelError
from rhinovla_model.loss import GlobalSum, sample_actions, sample_time
from rhinovla_model.model import RhinoVLA

log = logging.getLogger(__name__)


class TrainError(ModelError):
    """Bad training invocation; nothing was written."""


class RankMismatchError(ModelError):
    """The data-parallel ranks hold different weights after a step (a bug, not bad input)."""


PRECISIONS = ("fp32", "bf16")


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
def validate(model: RhinoVLA, ds: MixtureDataset, mix: Mixture, cfg: ModelConfig, batches: int, bs: int, seed: int) -> dict[str, Any]:
    """Masked FM loss (fixed noise / t) and MAE per slot group over active slots of the sampled chunk.

    The validation draws are a fixed sample of the same mixture (sampler seed + 7919): the data
    contract has no held-out split yet, so this measures fit, not generalisation.
    """
    was = model.training
    model.eval()
    vs = MixtureSampler(mix.sizes, mix.alpha, [d.weight for d in mix.datasets], seed=mix.seed + 7919)
    space = slot_space()
    num, den = 0.0, 0.0
    err = {g: [0.0, 0] for g in space.groups if g != space.reserved_group}
    group_of = np.array([s.group for s in space.slots])
    for i in range(batches):
        idx = vs.global_draws(i * bs, (i + 1) * bs).tolist()
        batch = collate([ds[j] for j in idx])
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
    if resume_ckpt is not None:
        check_schedule(state.get("schedule"), schedule, resume_ckpt, o.replan_schedule)
    save_every = o.save_every or tc.save_every
    val_every = o.val_every or tc.val_every
    workers = tc.num_workers if o.num_workers is None else o.num_workers

    from accelerate import Accelerator

    accel = Accelerator(cpu=not torch.cuda.is_available(), mixed_precision="bf16" if o.precision == "bf16" else "no")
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
    if resume_ckpt is not None:
        ck.load_optimizer(opt, names, ck.load_tensors(resume_ckpt / "optimizer.safetensors"), resume_ckpt)
        start = int(state["step"])
    model, opt = accel.prepare(model, opt)
    raw_opt = getattr(opt, "optimizer", opt)
    core: RhinoVLA = accel.unwrap_model(model)
    world = accel.num_processes
    reduce = GlobalSum(lambda x: accel.reduce(x, reduction="sum"), world) if world > 1 else None

    ds = MixtureDataset(mix)
    sampler = MixtureSampler(mix.sizes, mix.alpha, [d.weight for d in mix.datasets], seed=mix.seed,
                             rank=accel.process_index, world_size=accel.num_processes)
    stop = max(start, o.stop_at or o.max_steps)
    loader = DataLoader(ds, batch_sampler=StepBatches(sampler, bs, start, stop), collate_fn=collate, num_workers=workers)
    out.mkdir(parents=True, exist_ok=True)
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
                  "world_size": world, "rank_fingerprints": prints, "precision": o.precision,
                  "sampler": sampler.state_dict(consumed=(step * bs) % len(sampler)) | {"epoch": (step * bs) // len(sampler)},
                  "post_train_instance": post, "param_names": names, "mix": str(o.mix),
                  "datasets": [{"name": d.name, "instance_id": d.instance_id, "samples": d.samples} for d in mix.datasets]}
        return ck.save_checkpoint(out, step, model=core, optimizer=raw_opt, opt_names=names, trainer_state=tstate,
                                  config=config_doc, norm_stats=norms, vlm_from_path=vlm_path is not None)

    from tqdm import tqdm

    bar = tqdm(total=stop, initial=start, desc=f"rhinovla-train {cfg.preset}", disable=not o.progress, dynamic_ncols=True)
    losses, t0, last_ckpt, saved, val = [], time.perf_counter(), None, False, None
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
        per_inst = {}
        for iid in sorted(set(batch["instance_id"].tolist())):
            sel = batch["instance_id"] == iid
            w = res.weight_sum[sel.to(res.weight_sum.device)]
            per_inst[str(iid)] = float((res.per_sample[sel.to(w.device)] * w).sum() / w.sum().clamp_min(1e-12))
        rec = {"step": step + 1, "loss": float(res.loss.detach()), "fm": float(res.fm), "fm_base": float(res.fm_base),
               "residual": float(res.residual), "lr": cur_lr, "per_instance": per_inst}
        losses.append(rec["loss"])
        if accel.is_main_process:
            _append(metrics, rec)
        bar.update(1)
        bar.set_postfix(loss=f"{rec['loss']:.4f}")
        done = step + 1
        if done % save_every == 0 or done == stop:  # every rank (save() compares them), the same steps on each
            last_ckpt, saved = save(done), True
        if accel.is_main_process and (done % val_every == 0 or done == stop):
            with accel.autocast():
                val = {"step": done, **validate(core, ds, mix, cfg, tc.val_batches, bs, o.seed)}
            _append(val_file, val)
    bar.close()
    elapsed = time.perf_counter() - t0
    if not saved:
        last_ckpt = save(stop)
    accel.wait_for_everyone()
    return {"run_dir": str(out), "steps": stop, "start": start, "first_loss": losses[0] if losses else None,
            "last_loss": losses[-1] if losses else None, "seconds": elapsed, "s_per_step": elapsed / max(1, len(losses)),
            "checkpoint": str(last_ckpt), "val": val, "world_size": world, "rank": accel.process_index}
