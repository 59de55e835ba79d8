"""The shared conversion loop: discover episodes, load each into slot space, write, quarantine.

Converters (in `converters/`) provide only what is format-specific: a list of episode
references and a function that loads one reference into a SlotEpisode or raises EpisodeError.
One bad episode never stops the run: it is quarantined with its reasons and the rest go on.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

from tqdm import tqdm

from rhinovla_data.episode import SlotEpisode
from rhinovla_data.errors import EpisodeError
from rhinovla_data.mapping import RobotMapping
from rhinovla_data.writer import SlotDatasetWriter, WriteSummary

log = logging.getLogger(__name__)
Ref = TypeVar("Ref")


def convert_one(writer: SlotDatasetWriter, load: Callable[[], SlotEpisode], source_id: str) -> bool:
    """Load one episode and write it, or quarantine it with its reasons. Returns True when written.

    Any exception of the loader (a reader bug, an exotic corruption) quarantines this episode
    only; errors of the writer itself (disk full, ...) propagate and stop the run.
    """
    try:
        try:
            ep = load()
        except EpisodeError:
            raise
        except Exception as err:
            log.debug("loading %s failed", source_id, exc_info=True)
            raise EpisodeError(source_id, [f"unexpected {type(err).__name__}: {err}"]) from err
        writer.write(ep)
    except EpisodeError as err:
        writer.quarantine(err)
        return False
    for w in ep.warnings + ep.arrays.warnings:
        log.warning("%s: %s", ep.source_id, w)
    return True


def run_conversion(
    refs: Sequence[Ref],
    load: Callable[[Ref], SlotEpisode],
    mapping: RobotMapping,
    out_dir: str | Path,
    *,
    overwrite: bool = False,
    progress: bool = True,
    describe: Callable[[Ref], str] = str,
    pre_quarantined: Sequence[EpisodeError] = (),
) -> WriteSummary:
    """Convert every reference into one LeRobot v3.0 dataset at `out_dir` (atomic)."""
    with SlotDatasetWriter(out_dir, mapping, overwrite=overwrite) as writer:
        for err in pre_quarantined:
            writer.quarantine(err)
        bar = tqdm(refs, desc=f"convert {mapping.robot}", unit="ep", disable=not progress)
        for ref in bar:
            convert_one(writer, lambda r=ref: load(r), describe(ref))
            bar.set_postfix(ok=writer.summary.episodes, quarantined=len(writer.summary.quarantined))
    return writer.summary
