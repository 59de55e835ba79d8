"""Emulator reports: console/markdown tables and the per-stage + ladder plot."""

from __future__ import annotations

from pathlib import Path

from rhinovla_deploy.calibrate import PAPER_R1

STAGE_LABELS = {"vision_encoder": "vision encoder", "vlm_backbone": "VLM backbone", "action_expert": "action expert",
                "others": "others"}


def markdown(rep: dict) -> str:
    s = rep["settings"]
    paper = rep["hardware"] == "r1" and rep["model"] == "rhinovla" and s["views"] == 3 and s["steps"] == 5 \
        and s["horizon"] == 30 and len(s["optimizations"]) == 3
    lines = [f"# {rep['model']} on {rep['hardware']}", "",
             f"views {s['views']}, horizon {s['horizon']}, steps {s['steps']}, prompt text tokens {s['prompt_tokens']}, "
             f"prefix tokens {s.get('prefix_tokens')}, optimizations: {', '.join(s['optimizations']) or 'none'}", "",
             "| stage | latency (ms) | share |" + (" paper (ms) | error |" if paper else ""),
             "|---|---|---|" + ("---|---|" if paper else "")]
    for k, v in rep["stages"].items():
        row = f"| {STAGE_LABELS.get(k, k)} | {v['latency_ms']:.2f} | {100 * v['share']:.1f}% |"
        if paper:
            row += f" {PAPER_R1[k]:.2f} | {100 * (v['latency_ms'] / PAPER_R1[k] - 1):+.1f}% |"
        lines.append(row)
    tot = f"| total | {rep['total_ms']:.2f} | {rep['hz']:.2f} Hz |"
    if paper:
        tot += f" {PAPER_R1['total']:.2f} | {100 * (rep['total_ms'] / PAPER_R1['total'] - 1):+.1f}% |"
    lines += [tot, ""]
    if rep["ladder"]:
        lines += ["| ladder step | Hz | total (ms) |", "|---|---|---|"]
        lines += [f"| {step['name']} | {step['hz']:.2f} | {step['total_ms']:.2f} |" for step in rep["ladder"]]
        lines.append("")
    sh = rep["vlm_op_shares"]
    lines += [f"VLM op shares: MLP {100 * sh['mlp']:.1f}%, attention projections {100 * sh['attn_proj']:.1f}%, "
              f"other {100 * sh['other']:.1f}%", "",
              f"{rep['gflops']:.0f} GFLOP per control step; required TFLOPS (at 100% use): "
              + ", ".join(f"{hz} Hz {t:.1f}" for hz, t in rep["required_tflops"].items())
              + f"; effective roofline {rep['effective_tflops']:.1f} TFLOPS (peak x GEMM efficiency max), "
              f"achieved {rep['achieved_tflops']:.1f} TFLOPS", "",
              "| top operator | stage | kind | bound | count | GFLOP | ms |", "|---|---|---|---|---|---|---|"]
    lines += [f"| `{o['name']}` | {o['stage']} | {o['kind']} | {o['bound']} | {o['count']} | {o['gflops']:.1f} | "
              f"{o['latency_ms']:.2f} |" for o in rep["ops"]]
    return "\n".join(lines) + "\n"


def plot(rep: dict, path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2 if rep["ladder"] else 1, figsize=(11 if rep["ladder"] else 5, 4.5), squeeze=False)
    ax = axes[0][0]
    runs = [(s["name"], s["stages"]) for s in rep["ladder"]] or [("prediction", {k: v["latency_ms"] for k, v in rep["stages"].items()})]
    bottom = [0.0] * len(runs)
    for stage in STAGE_LABELS:
        vals = [st[stage] for _, st in runs]
        ax.bar(range(len(runs)), vals, bottom=bottom, label=STAGE_LABELS[stage])
        bottom = [b + v for b, v in zip(bottom, vals)]
    ax.set_xticks(range(len(runs)), [n.replace("_", "\n") for n, _ in runs], fontsize=8)
    ax.set_ylabel("latency (ms)")
    ax.set_title(f"{rep['model']} on {rep['hardware']}: per stage")
    ax.legend(fontsize=8)
    if rep["ladder"]:
        ax2 = axes[0][1]
        hz = [s["hz"] for s in rep["ladder"]]
        ax2.plot(range(len(hz)), hz, marker="o")
        for i, h in enumerate(hz):
            ax2.annotate(f"{h:.2f}", (i, h), textcoords="offset points", xytext=(0, 6), ha="center", fontsize=8)
        ax2.axhline(10, ls="--", c="grey", lw=0.8)
        ax2.set_xticks(range(len(hz)), [s["name"].replace("_", "\n") for s in rep["ladder"]], fontsize=8)
        ax2.set_ylabel("Hz")
        ax2.set_title("optimization ladder (10 Hz target dashed)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
