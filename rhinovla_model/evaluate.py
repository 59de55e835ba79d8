"""Open-loop evaluation of a training run on its held-out episodes: `rhinovla-train eval RUN --mix configs/mix.yaml`.

    rep = evaluate("out/runs/t", "configs/mix.yaml", builder=build_demo)   # writes RUN/eval/{metrics.json, metrics.md, chunks.png}
    rep["overall"]["model"]["mae_norm"], rep["beats_baselines"]

Episodes: the run's held-out split (trainer_state.json `holdout`: the episodes rhinovla_model.split held out of
training; the mixture must yield the same split, or this refuses). Chunk starts: every `stride`-th frame of
every held-out episode. For each chunk the model samples an action chunk (fixed noise, the run's Euler steps)
and two baselines predict the same chunk, in the same run:
    hold_last   the current state held for the whole chunk, on the slots whose state is present; the
                dataset's mean action on slots with no state (e.g. base velocity commands)
    mean        the dataset's mean action per slot (its training statistics), at every step
Scored entries: the chunk's supervised entries (loss_mask and a non-zero loss weight: the robot's action
slots, frames padded past the episode's end excluded). Per slot group: MAE and MSE in slot units (rad, m,
closed ratio, m/s: one unit per group) and in the normalized units the model is trained in (comparable
across groups); `overall` pools every group in normalized units. `beats_baselines` = the model's overall
normalized MAE is below both baselines'. chunks.png: for a few held-out episodes, the true action of up to
three of its most moving slots over the episode, with the model's and the hold-last chunks at the starts.
The model weights are the EMA's when the run kept one (ema=False: the raw weights).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rhinovla_data.contract.atomic import write_text_atomic
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.train.loader import MixtureDataset, collate
from rhinovla_model import checkpoint as ck
from rhinovla_model.errors import ModelError
from rhinovla_model.loss import sample_actions
from rhinovla_model.model import RhinoVLA
from rhinovla_model.split import episode_split

METHODS = ("model", "hold_last", "mean")


class EvalError(ModelError):
    """The run and the mixture given to `rhinovla-train eval` do not fit together."""


def chunk_starts(ds: MixtureDataset, rows: np.ndarray, stride: int) -> list[int]:
    """The held-out rows (MixtureDataset flat indices) at frames 0, stride, 2 stride, ... of their episode."""
    out = []
    for flat in rows.tolist():
        i, row = ds.locate(int(flat))
        t = ds.tables[i]
        if (row - t.ep_from[int(t.episode[row])]) % stride == 0:
            out.append(int(flat))
    return out


def baselines(ds: MixtureDataset, flat: int) -> dict[str, np.ndarray]:
    """{"hold_last", "mean"}: (H, 72) slot-unit predictions of one chunk (see the module docstring)."""
    i, raw = ds.raw(flat)
    mean = np.asarray(ds.tables[i].mix.norm_stats["action"]["mean"], dtype=np.float32)  # (72,) slot units
    h = raw.actions.shape[0]
    hold = np.where(raw.state_mask, raw.state, mean).astype(np.float32)  # (72,)
    return {"hold_last": np.broadcast_to(hold, (h, 72)).copy(), "mean": np.broadcast_to(mean, (h, 72)).copy()}


def _load(run: str | Path, ema: bool) -> tuple[RhinoVLA, Path, dict[str, Any], str]:
    ckpt = ck.resolve_checkpoint(run)
    cfg, doc = ck.read_config(ckpt)
    vlm = doc.get("vlm_path")
    model = RhinoVLA(cfg, tuple(doc["instance_ids"]), vlm)
    which = ck.load_model_weights(model, ckpt, vlm_from_path=vlm is not None, ema=ema)
    return model.eval(), ckpt, ck.read_json(ckpt, "trainer_state.json"), which


def evaluate(run: str | Path, mix_path: str | Path, *, data_dir: str | None = None, builder=None, out: str | Path | None = None,
             stride: int = 5, batch_size: int = 8, plot_episodes: int = 3, ema: bool = True, seed: int = 0,
             progress: bool = False) -> dict[str, Any]:
    from rhinovla_model.train import open_mixture

    if stride < 1 or batch_size < 1:
        raise EvalError(f"--stride and --batch-size must be >= 1, got {stride}, {batch_size}")
    model, ckpt, state, which = _load(run, ema)
    mix = open_mixture(str(mix_path), data_dir, builder)
    ds = MixtureDataset(mix)
    rec = state.get("holdout")
    if rec is None or not any(rec["held_out_episodes"].values()):
        raise EvalError(f"{ckpt / 'trainer_state.json'}: no `holdout` record: this run did not hold out episodes, so there is "
                        "nothing it has not trained on to evaluate (rule: train with --holdout > 0)")
    split = episode_split(ds, float(rec["fraction"]))
    if split.held_out != rec["held_out_episodes"]:
        raise EvalError(f"{mix_path}: its episodes split as {split.held_out}, the run held out {rec['held_out_episodes']} "
                        "(rule: evaluate on the mixture the run trained on, e.g. RUN/mix.yaml)")
    starts = [f for rows in split.held_rows for f in chunk_starts(ds, rows, stride)]
    if not starts:
        raise EvalError(f"{mix_path}: the held-out split {split.held_out} has no frames")
    space = slot_space()
    groups = [g for g in space.groups if g != space.reserved_group]
    group_of = np.array([s.group for s in space.slots])
    acc = {m: {g: np.zeros(5) for g in groups} for m in METHODS}  # sum |e| units, sum e^2 units, sum |e| norm, sum e^2 norm, n
    chunks: dict[int, dict[str, np.ndarray]] = {}
    g = torch.Generator().manual_seed(seed)
    from tqdm import tqdm

    for k in tqdm(range(0, len(starts), batch_size), desc="rhinovla-train eval", disable=not progress):
        idx = starts[k : k + batch_size]
        batch = collate([ds[f] for f in idx])
        with torch.no_grad():
            pred_n = sample_actions(model, batch, model.cfg.loss.num_steps, generator=g).cpu().numpy()  # (B, H, 72) normalized
        sel_all = (batch["loss_mask"] & (batch["loss_weight"] > 0)).numpy()  # (B, H, 72) scored entries
        for b, flat in enumerate(idx):
            i, raw = ds.raw(flat)
            norm = ds.tables[i].normalizer
            am = np.broadcast_to(raw.action_mask.any(0), raw.actions.shape)
            truth_n = batch["actions"][b].numpy()
            preds_u = {"model": norm.unnormalize("action", pred_n[b], am), **baselines(ds, flat)}
            sel = sel_all[b]
            for m, pu in preds_u.items():
                pn = pred_n[b] if m == "model" else norm.normalize("action", pu, am)
                eu, en = (pu - raw.actions)[sel], (pn - truth_n)[sel]
                for grp in groups:
                    gsel = group_of[np.nonzero(sel)[1]] == grp
                    if gsel.any():
                        acc[m][grp] += [np.abs(eu[gsel]).sum(), (eu[gsel] ** 2).sum(), np.abs(en[gsel]).sum(), (en[gsel] ** 2).sum(),
                                        gsel.sum()]
            chunks[flat] = {"model": preds_u["model"], "hold_last": preds_u["hold_last"]}
    per_group = {m: {grp: dict(zip(("mae", "mse", "mae_norm", "mse_norm"), (a[:4] / a[4]).tolist(), strict=True)) | {"n": int(a[4])}
                     for grp, a in acc[m].items() if a[4]} for m in METHODS}
    overall = {}
    for m in METHODS:
        tot = sum(acc[m].values())
        overall[m] = {"mae_norm": float(tot[2] / tot[4]), "mse_norm": float(tot[3] / tot[4]), "n": int(tot[4])}
    beats = all(overall["model"]["mae_norm"] < overall[b]["mae_norm"] for b in ("hold_last", "mean"))
    rep = {"run": str(ckpt), "weights": which, "mix": str(mix_path), "step": int(state["step"]), "holdout": split.to_dict(),
           "chunks": len(starts), "stride": stride, "seed": seed, "per_group": per_group, "overall": overall, "beats_baselines": beats,
           "beats_per_group": {grp: all(per_group["model"][grp]["mae_norm"] < per_group[b][grp]["mae_norm"] for b in ("hold_last", "mean"))
                               for grp in per_group["model"]}}
    out_dir = Path(out) if out is not None else Path(run) / "eval"
    out_dir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out_dir / "metrics.json", json.dumps(rep, indent=1))
    write_text_atomic(out_dir / "metrics.md", markdown(rep))
    plot_chunks(ds, split, chunks, out_dir / "chunks.png", plot_episodes)
    rep["files"] = [str(out_dir / n) for n in ("metrics.json", "metrics.md", "chunks.png")]
    return rep


def markdown(rep: dict[str, Any]) -> str:
    lines = [f"open-loop evaluation of {rep['run']} ({rep['weights']} weights, step {rep['step']}) on {rep['chunks']} chunks of the "
             f"held-out episodes {rep['holdout']['held_out_episodes']}", "",
             "| slot group | model MAE | hold-last MAE | mean MAE | model MSE | hold-last MSE | mean MSE | model MAE (norm) | "
             "hold-last (norm) | mean (norm) | entries |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    pg = rep["per_group"]
    for grp, r in pg["model"].items():
        h, m = pg["hold_last"][grp], pg["mean"][grp]
        lines.append(f"| {grp} | {r['mae']:.4f} | {h['mae']:.4f} | {m['mae']:.4f} | {r['mse']:.4f} | {h['mse']:.4f} | {m['mse']:.4f} | "
                     f"{r['mae_norm']:.4f} | {h['mae_norm']:.4f} | {m['mae_norm']:.4f} | {r['n']} |")
    o = rep["overall"]
    lines += [f"| all (normalized) | | | | | | | {o['model']['mae_norm']:.4f} | {o['hold_last']['mae_norm']:.4f} | "
              f"{o['mean']['mae_norm']:.4f} | {o['model']['n']} |", "",
              f"beats both baselines (overall normalized MAE): {'yes' if rep['beats_baselines'] else 'NO'}", ""]
    return "\n".join(lines)


def plot_chunks(ds: MixtureDataset, split, chunks: dict[int, dict[str, np.ndarray]], path: Path, episodes: int) -> None:
    """True action over a few held-out episodes (up to 3 of their most moving slots) with the predicted chunks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eps = [(i, e) for i, t in enumerate(ds.tables) for e in split.held_out[t.mix.name]][:max(1, episodes)]
    fig, axes = plt.subplots(len(eps), 3, figsize=(13, 2.8 * len(eps)), squeeze=False)
    names = [s.name for s in slot_space().slots]
    for r, (i, e) in enumerate(eps):
        t = ds.tables[i]
        lo, hi = t.ep_from[e], t.ep_to[e]
        true = np.where(t.action_mask[lo:hi], t.action[lo:hi], np.nan)  # (T, 72) slot units, gaps where masked
        active = np.flatnonzero(t.action_mask[lo:hi].any(0))
        slots = active[np.argsort(-np.nanstd(true[:, active], axis=0))][:3] if len(active) else []
        for c in range(3):
            ax = axes[r][c]
            if c >= len(slots):
                ax.axis("off")
                continue
            d = slots[c]
            ax.plot(np.arange(hi - lo), true[:, d], color="black", lw=2, label="true")
            for flat, pr in chunks.items():
                j, row = ds.locate(flat)
                if j != i or not lo <= row < hi:
                    continue
                h = np.arange(row - lo, min(row - lo + len(pr["model"]), hi - lo))
                ax.plot(h, pr["model"][: len(h), d], color="tab:blue", lw=1, label="model chunk")
                ax.plot(h, pr["hold_last"][: len(h), d], color="tab:orange", lw=1, ls="--", label="hold last")
            ax.axhline(t.mix.norm_stats["action"]["mean"][d], color="tab:green", lw=1, ls=":", label="dataset mean")
            ax.set_title(f"{t.mix.name} episode {e}: {names[d]}", fontsize=9)
            ax.set_xlabel("frame")
            if r == 0 and c == 0:
                handles, labels = ax.get_legend_handles_labels()
                seen = dict(zip(labels, handles, strict=False))
                ax.legend(seen.values(), seen.keys(), fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
