"""`rhinovla-model info`: parameter counts of a preset, built on the meta device (no memory, no weights).

    uv run rhinovla-model info --preset full          # table
    uv run rhinovla-model info --preset full --json

vlm_params counts the inference path of Qwen3VLModel once: vision tower (patch embed, position
embedding, blocks, merger, deepstack mergers) + text decoder with the token embedding counted
once (it is tied to the LM head, and the LM head is not part of the VLA: nothing decodes text).
The VLM LoRA is reported apart (vlm_lora_params). action_expert_params is the shared expert,
i.e. the graph deployed after merging one adapter; instance_lora_params is all routed adapters.
"""

from __future__ import annotations

import argparse
import json
import sys

from rhinovla_cli.common import add_log_level, setup_logging, stops_on_signals
from rhinovla_model.config import PRESETS  # plain dataclasses, no torch


@stops_on_signals
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="rhinovla-model", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    info = sub.add_parser("info", help="parameter counts of a preset (meta device)")
    info.add_argument("--preset", default="full", choices=list(PRESETS))
    info.add_argument("--json", action="store_true")
    add_log_level(p)
    args = p.parse_args(argv)
    setup_logging(args.log_level)
    from rhinovla_model.info import REFERENCE, count_params  # imports torch: only after parsing, so --help stays fast

    counts = count_params(args.preset)
    if args.json:
        print(json.dumps(counts, indent=2))
        return 0
    ref = REFERENCE.get(args.preset, {})
    print(f"{'quantity':<32}{'params':>16}{'reference':>14}")
    for k, v in counts.items():
        if k == "preset":
            continue
        r = f"{ref[k] / 1e9:.2f}B" if k in ref else ""
        print(f"{k:<32}{v:>16,}{r:>14}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
