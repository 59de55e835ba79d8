"""What a conversion run reports back: counts, quarantined episodes, active slots, timing."""

from __future__ import annotations

from dataclasses import dataclass, field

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
