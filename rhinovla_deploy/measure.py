"""Time the real model's forward passes on this machine, stage by stage (what the local emulator must predict).

    rep = measure_size("small", device="cpu", steps=5)     # {"stages": {vision_encoder, prefill, denoising_step, total} ms}
    rep = measure_checkpoint("out/runs/t")                 # a training run (its LATEST checkpoint) or a deploy artifact

The model is rhinovla_model.RhinoVLA at a sizes.py size (random init), or a trained checkpoint, adapters
merged (the deploy graph), or a quantized deploy artifact as it loads (W8A16 layers), always on the fixed
observation of deploy.fixed_batch (3 views, all slots active, seed 0): a run and its artifact are timed on
the same inputs, and the JSON is the same for all three. Stages, each timed
on its own with the real inputs of the previous one:
    vision_encoder  model.backbone.vlm.visual(pixel_values, grid_thw)      (the vision tower)
    prefill         the text decoder as Qwen3VLModel calls it (inputs_embeds, attention mask, M-RoPE
                    positions, the prefix cache)
    denoising_step  model.velocity(prefix, ...) + the sampler's Euler update (graphs.euler_update)
    total           rhinovla_model.loss.sample_actions(model, batch, steps): the whole inference
Every figure is the BEST of `repeats` round-robin rounds (each round times every stage back to back; the
calibration also keeps the best: microbench.best_time);
`spread` is (median - best) / best per stage: the noise of this machine while it ran.
"""

from __future__ import annotations

import statistics
import time

import torch

from rhinovla_deploy.microbench import sync


def round_robin(fns: dict, device: str, repeats: int, min_s: float) -> dict[str, list[float]]:
    """Seconds per call of each fn, `repeats` rounds; each round times every fn back to back (a burst of load
    from other processes then hits all of one round, and the best round of each is an idle one)."""
    calls = {}
    for k, fn in fns.items():  # the warm-up call also sizes the round (a warm-up is slower: never too many calls)
        t0 = time.perf_counter()
        fn()
        sync(device)
        calls[k] = max(1, int(min_s / max(time.perf_counter() - t0, 1e-7)))
    out: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(calls[k]):
                fn()
            sync(device)
            out[k].append((time.perf_counter() - t0) / calls[k])
    return out


def prompt_tokens_of(cfg, n_views: int = 3) -> int:
    """Text tokens of deploy.fixed_batch's prompt (ByteTokenizer), besides the image tokens."""
    from rhinovla_data.contract.schema import view_registry

    reg = view_registry()
    tags = [("head", "rgb"), ("left_wrist", "rgb"), ("right_wrist", "rgb")][:n_views]
    return len(reg.render_prompt("pick up the cup", tags).replace(reg.image_token, "").encode("utf-8"))


def measure_model(model, *, device: str = "cpu", steps: int = 5, repeats: int = 7, min_s: float = 0.03, n_views: int = 3) -> dict:
    from rhinovla_deploy.deploy import fixed_batch, merged_model
    from rhinovla_deploy.graphs import euler_update
    from rhinovla_model.backbone import _prefix_cache_class
    from rhinovla_model.loss import sample_actions

    m = merged_model(model, model.instance_ids[0]).to(device) if model.expert.merged_instance is None else model.to(device)
    batch = fixed_batch(m, model.instance_ids[0], n_views)
    bb, cfg = m.backbone, m.cfg
    vlm = bb.vlm
    with torch.no_grad():
        ids, attn, mm = bb.tokenize(list(batch["prompt"]), [n_views])
        ids, attn, mm = ids.to(device), attn.to(device), mm.to(device)
        views, depth, _ = m.views_of(batch)
        pv, grid = bb.pixels(views.to(device), depth.to(device))
        grid = grid.to(device)
        pos, _ = vlm.get_rope_index(ids, mm, image_grid_thw=grid, attention_mask=attn)
        emb = vlm.language_model.embed_tokens(ids)
        prefix = m.encode(batch)
        h, k = cfg.expert.horizon, cfg.expert.slot_dim
        x = torch.zeros(1, h, k, device=device)
        keep = batch["action_mask"].to(device)[:, None, :]
        t = torch.zeros(1, device=device)
        noise = torch.randn(1, h, k, generator=torch.Generator().manual_seed(0))

        def prefill():
            cache = _prefix_cache_class()(config=bb.hf_config)
            return vlm.language_model(inputs_embeds=emb, attention_mask=attn, position_ids=pos, cache=cache, use_cache=False)

        fns = {
            "vision_encoder": lambda: vlm.visual(pv, grid_thw=grid),
            "prefill": prefill,
            "denoising_step": lambda: euler_update(x, m.velocity(prefix, batch, x, t), keep, 0, 1.0 / steps),
            "total": lambda: sample_actions(m, batch, steps, noise=noise),
        }
        raw = round_robin(fns, device, repeats, min_s)
    best = {k: min(v) * 1e3 for k, v in raw.items()}
    return {"preset": cfg.preset, "device": device, "steps": steps, "views": n_views, "repeats": repeats,
            "threads": torch.get_num_threads(), "prefix_tokens": int(ids.shape[1]), "prompt_tokens": prompt_tokens_of(cfg, n_views),
            "stages": best, "median": {k: statistics.median(v) * 1e3 for k, v in raw.items()},
            "spread": {k: statistics.median(v) / min(v) - 1 for k, v in raw.items()}}


def measure_size(size: str, *, device: str = "cpu", steps: int = 5, repeats: int = 7, seed: int = 0, threads: int | None = 1) -> dict:
    from rhinovla_deploy.sizes import get_size
    from rhinovla_model.model import RhinoVLA

    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(seed)
    return measure_model(RhinoVLA(get_size(size), (0,)), device=device, steps=steps, repeats=repeats)


def load_for_measure(path) -> tuple[object, dict]:
    """(model, {"source", "kind"}) of a training run / checkpoint dir or a deploy artifact (rhinovla-deploy quantize)."""
    from pathlib import Path

    from rhinovla_deploy.errors import DeployError
    from rhinovla_model import checkpoint as ck
    from rhinovla_model.errors import ModelError

    try:
        ckpt = ck.resolve_checkpoint(path)
        doc = ck.read_json(ckpt, "config.json")
        from rhinovla_model.artifact import FORMAT, load_deploy_model

        if isinstance(doc, dict) and doc.get("format") == FORMAT:
            model, _ = load_deploy_model(ckpt)
            from rhinovla_deploy.deploy import kernel_plan
            from rhinovla_deploy.quant import W8A16Linear

            cfg = next(m.config for m in model.modules() if isinstance(m, W8A16Linear))
            return model, {"source": str(Path(ckpt)), "kind": "deploy artifact (W8A16)", "w8a16_kernels": kernel_plan(model, cfg)}
        from rhinovla_model.model import RhinoVLA

        cfg, doc = ck.read_config(ckpt)
        vlm = doc.get("vlm_path")
        model = RhinoVLA(cfg, tuple(doc["instance_ids"]), vlm)
        which = ck.load_model_weights(model, ckpt, vlm_from_path=vlm is not None, ema=True)
        return model, {"source": str(Path(ckpt)), "kind": f"training checkpoint (float, {which} weights, adapters merged)"}
    except ModelError as err:
        raise DeployError(f"--checkpoint {path}: cannot load it: {err}") from err


def measure_checkpoint(path, *, device: str = "cpu", steps: int = 5, repeats: int = 7, threads: int | None = 1) -> dict:
    """measure_model on a run / checkpoint / deploy artifact: the same JSON as measure_size, plus source and kind."""
    if threads:
        torch.set_num_threads(threads)
    model, where = load_for_measure(path)
    return {**measure_model(model, device=device, steps=steps, repeats=repeats), **where}
