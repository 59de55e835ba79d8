"""What a conversion run reports back: counts, quarantined episodes, active slots, checks, timing."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rhinovla_data.contract.sidecar import Quarantined


@dataclass
class WriteSummary:
    out_dir: str
    robot: str
    episodes: int = 0
    frames: int = 0
    quarantined: list[Quarantined] = field(default_factory=list)
    warnings: int = 0
    seconds: float = 0.0
    active_state_slots: list[int] = field(default_factory=list)
    active_action_slots: list[int] = field(default_factory=list)
    shards: int = 1
    resumed_shards: int = 0  # shards a --resume run found finished and kept
    checks: dict[str, Any] = field(default_factory=dict)  # summarize_checks() of the written episodes
    quarantine_file: str | None = None  # where the quarantine report went when no dataset was written
    dropped_views: list[str] = field(default_factory=list)  # optional views absent from every episode
    validation: Any = None  # the ValidationReport that let this output replace an existing dataset (None: not replacing)
    facts: Any = None  # a finished shard's merge.ShardFacts (read by the worker that wrote it), for the merge plan


def summarize_checks(episodes: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """The per-episode `checks` of the sidecar (rhinovla_data.write.assemble) over a dataset.

    gripper_agreement: per slot, the median over episodes of the per-episode median
    |closed ratio(state) - closed ratio(action)|, its maximum, and how many episodes exceed the bound;
    action_copies: per action entry, how many episodes had it as an exact copy of the state, and the policy.
    """
    tally = ChecksTally()
    for ep in episodes:
        tally.add(ep)
    return tally.summary()


@dataclass
class ChecksTally:
    """What summarize_checks needs of each episode, gathered part by part (`merge` adds another part's,
    in episode order): a parallel merge tallies its shards in its workers."""

    per_slot: dict[str, list[tuple[float, float]]] = field(default_factory=dict)  # slot -> (median_abs_diff, max) per episode
    copies: Counter = field(default_factory=Counter)
    policy: dict[str, str] = field(default_factory=dict)

    def add(self, ep: dict[str, Any]) -> None:
        checks = ep.get("checks") or {}
        for slot, c in (checks.get("gripper_agreement") or {}).items():
            if "median_abs_diff" in c:
                self.per_slot.setdefault(slot, []).append((c["median_abs_diff"], c["max"]))
        for c in checks.get("action_copies") or []:
            self.copies[c["entry"]] += 1
            self.policy[c["entry"]] = c["policy"]

    def merge(self, other: ChecksTally) -> ChecksTally:
        for slot, rows in other.per_slot.items():
            self.per_slot.setdefault(slot, []).extend(rows)
        self.copies.update(other.copies)
        self.policy.update(other.policy)
        return self

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.per_slot:
            out["gripper_agreement"] = {
                slot: {
                    "episodes": len(rows),
                    "median_abs_diff": round(float(np.median([r[0] for r in rows])), 4),
                    "max_abs_diff": round(float(max(r[0] for r in rows)), 4),
                    "episodes_over_max": sum(r[0] > r[1] for r in rows),
                    "max": rows[0][1],
                }
                for slot, rows in sorted(self.per_slot.items())
            }
        if self.copies:
            out["action_copies"] = {e: {"episodes": k, "policy": self.policy[e]} for e, k in sorted(self.copies.items())}
        return out


def describe_checks(checks: dict[str, Any]) -> list[str]:
    """One line per finding of summarize_checks(), for the end-of-run report."""
    lines = []
    for slot, c in (checks.get("gripper_agreement") or {}).items():
        lines.append(
            f"gripper agreement {slot}: median |state - action| closed ratio {c['median_abs_diff']:.3f} "
            f"(worst episode {c['max_abs_diff']:.3f}; {c['episodes_over_max']} of {c['episodes']} episode(s) over {c['max']:g})"
        )
    for entry, c in (checks.get("action_copies") or {}).items():
        lines.append(f"action[{entry}] is an exact copy of its state in {c['episodes']} episode(s) (action_from: {c['policy']})")
    return lines
