"""The one conversion loop of every converter: sharded, parallel, resumable.

    convert_sharded(refs, load, mapping, out_dir, RunOptions())                     # in this process
    convert_sharded(refs, load, mapping, out_dir, RunOptions(workers=2))            # local pool
    convert_sharded(refs, load, mapping, out_dir, RunOptions(executor="ray"))       # Ray (or local Ray)

Converters (in `converters/`) provide only what is format-specific: a list of episode
references, `load(ref, mapping) -> SlotEpisode` (or EpisodeError) and `describe(ref) -> source id`.
One bad episode never stops the run: it is quarantined with its reasons and the rest go on.

Episodes are split into shards (in source order). Each shard is an ordinary dataset written by
SlotDatasetWriter into `.<out>.work/shards/shard-NNNNN` (atomically: a finished shard is a
renamed, finalized dataset, an unfinished one a hidden `.partial` directory). When every shard
is done they are merged in one streaming pass (write/merge.py: the dataset lerobot's
`aggregate_datasets` gives, each file written once, every shard's mp4s placed as files of the
result, hard-linked, never muxed again), the sidecar is merged (episode list in source order,
streamed; masked statistics recomputed over the merged data; quarantine lists joined) and the
result renamed onto OUT_DIR.

One run per output: an exclusive lock beside OUT_DIR (rhinovla_data.write.lock) is held for the
whole run, `--resume` included; a second run exits 2 naming the holder's pid.

Crash safety: `plan.json` in the work directory fixes the episode list and shard size. A run
killed at any moment (SIGKILL included) is finished by the same command with `--resume`:
finished shards are kept and never rewritten, partial ones are discarded and redone, so every
episode ends up exactly once. A finished shard is kept only when every byte matches the integrity
manifest it was finished with (contract/manifest.py); a damaged one (a parquet truncated, an mp4
replaced) is named in a warning and converted again. Memory is flat in the number of episodes: each worker holds one
episode at a time.

A worker that dies (segfault, OOM kill) while converting an episode gets that episode
quarantined, not the run: the shards that were running are retried one at a time, each worker
recording the episode it is on, so a second crash names the episode.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import dataclasses
import hashlib
import json
import logging
import os
import shutil
import socket
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rhinovla_data.contract.atomic import recover_swap, staging_dir, swap_into_place, write_json_atomic
from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.contract.manifest import check_manifest, hash_files, unhashed_files, write_manifest
from rhinovla_data.contract.inputs import InputError, read_json
from rhinovla_data.contract.mapping import RobotMapping, ViewSpec
from rhinovla_data.contract.sidecar import (
    SIDECAR,
    Quarantined,
    episode_line,
    iter_episodes,
    join_episode_parts,
    quarantine_beside,
    read_quarantine,
    write_quarantine,
    write_quarantine_file,
    write_sidecar_doc,
)
from rhinovla_data.contract import heap
from rhinovla_data.write.episode import SlotEpisode
from rhinovla_data.write.faults import DiskError, disk_failure, tree_size
from rhinovla_data.write.lock import output_lock
from rhinovla_data.write.output import check_output
from rhinovla_data.write.summary import ChecksTally, WriteSummary, summarize_checks
from rhinovla_data.write.threads import run_scope, submit
from rhinovla_data.write.workers import LocalPool, RayPool, module_of

if TYPE_CHECKING:
    from rhinovla_data.write.writer import SlotDatasetWriter

log = logging.getLogger(__name__)


def write_sidecar(*args: Any, **kwargs: Any) -> dict:
    """`rhinovla_data.write.writer.write_sidecar`, imported when the merge runs (the writer imports lerobot)."""
    from rhinovla_data.write.writer import write_sidecar as write

    return write(*args, **kwargs)

EXECUTORS = ("local", "ray")
PLAN = "plan.json"
CRASHED = "worker process crashed while converting this episode (the episode was retried alone and crashed again)"


@dataclass(frozen=True)
class RunOptions:
    """How a conversion runs (the options every `rhinovla-convert` family shares)."""

    overwrite: bool = False  # replace an existing OUT_DIR, only once the new output is complete
    progress: bool = True
    workers: int = 1
    executor: str = "local"  # one of EXECUTORS
    resume: bool = False  # finish an interrupted run of the same command
    shard_size: int | None = None  # episodes per shard (the unit of resume); None: chosen from workers
    reencode: bool = False  # decode and re-encode every video instead of stream-copying source mp4s
    writer: str = "file"  # --writer: "file" (every dataset file written once) or "lerobot" (LeRobotDataset.save_episode)
    views: tuple[str, ...] | None = None  # --views: convert only these views of the mapping (None: all)

    def __post_init__(self) -> None:
        """Counts are positive (refused before anything is written: -1 shards nothing, 0 workers run nothing)."""
        for flag, value in (("--workers", self.workers), ("--shard-size", self.shard_size)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise RhinoVLAError(f"{flag}: expected a whole number >= 1, got {value!r}")

    @property
    def sharded(self) -> bool:
        """True when shards would run outside this process (workers > 1 or Ray)."""
        return self.workers not in (None, 1) or self.executor not in (None, "local")

    def select(self, mapping: RobotMapping) -> RobotMapping:
        """The mapping with only the `--views` this run converts (all when none are given)."""
        return mapping.select_views(list(self.views)) if self.views else mapping

    def require_in_process(self, why: str) -> None:
        """Refuse worker/Ray options for a source that can only be read in this process."""
        flags = [f for f, on in (("--workers", self.workers not in (None, 1)), ("--executor", self.executor not in (None, "local"))) if on]
        if flags:
            raise RhinoVLAError(f"{why}; {', '.join(flags)} not supported for it")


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


@dataclass
class ShardTask:
    index: int
    refs: list[Any]
    shard_dir: str
    load: Callable[[Any, RobotMapping], SlotEpisode]
    mapping: RobotMapping  # the object itself: a converter may adjust it (e.g. a --fps override)
    describe: Callable[[Any], str]
    reencode: bool = False
    writer: str = "file"  # SlotDatasetWriter engine
    exclude: dict[str, str] = field(default_factory=dict)  # source id -> quarantine reason
    prefetch: bool = False  # load the next episode on a thread while this one is written (see convert_sharded)
    merged: bool = True  # other shards join it in the merge, which plans from its facts (else it is the dataset)
    marked: bool = True  # each episode's id in `marker` first (a worker process: its parent names what crashed it)

    @property
    def marker(self) -> Path:
        return Path(self.shard_dir).parent / f".{Path(self.shard_dir).name}.current"


def run_shard(task: ShardTask) -> WriteSummary:
    """Convert one shard into its own dataset directory (runs inside a worker)."""
    shards = Path(task.shard_dir).parent
    if not shards.is_dir():  # a Ray node that does not mount the output's file system
        raise RhinoVLAError(
            f"{shards}: the work directory is not visible on host {socket.gethostname()}; with --executor ray on a cluster, "
            "OUT_DIR must be on storage every node mounts at the same path"
        )
    try:
        return _run_shard(task)
    except OSError as err:
        named = disk_failure(err, f"writing shard {Path(task.shard_dir).name}", shards, keep=shards.parent)
        if named is None:
            raise
        raise named from err


def _run_shard(task: ShardTask) -> WriteSummary:
    from rhinovla_data.write.writer import SlotDatasetWriter  # datasets and lerobot: imported only to write

    mapping = task.mapping
    wanted = [(ref, task.describe(ref)) for ref in task.refs]
    loads = [i for i, (_, sid) in enumerate(wanted) if sid not in task.exclude]
    with run_scope(), SlotDatasetWriter(task.shard_dir, mapping, reencode=task.reencode, engine=task.writer) as writer, \
            _Loader(task, [wanted[i][0] for i in loads], writer.anticipate) as ahead:
        for ref, sid in wanted:
            if sid in task.exclude:
                writer.quarantine(EpisodeError(sid, [task.exclude[sid]]))
                continue
            if task.marked:
                task.marker.write_text(sid)  # read by the parent if this process dies
            convert_one(writer, ahead.next, sid)
    task.marker.unlink(missing_ok=True)
    heap.trim()  # what the shard freed, so the next shard in this process starts low (contract/heap.py)
    return _with_facts(writer.summary, Path(task.shard_dir), read=task.merged)


ALONE = "the run's one shard"  # WriteSummary.facts of a finished shard that is the whole dataset: no merge plan reads facts


def _with_facts(summary: WriteSummary, shard: Path, read: bool = True) -> WriteSummary:
    """The shard's merge facts read here, where the shard was written (the driver never reads a shard);
    `read=False`: ALONE instead, for a finished shard that no merge plans from."""
    from rhinovla_data.write.merge import shard_facts

    if (shard / SIDECAR).exists():
        summary.facts = shard_facts(shard) if read else ALONE
    return summary


class _Loader:
    """`next()` loads the shard's episodes in order, each handed to `loaded` as soon as it is
    loaded (the writer's `anticipate`: its copy checks start at once); with `task.prefetch`, the
    AHEAD after it are loaded on the run's load thread meanwhile (HDF5 and media reads overlap the
    writing and the copy checks).
    Used inside a threads.run_scope, whose single load thread runs one load at a time, so a loader
    never runs concurrently with itself."""

    # Episodes loaded ahead of the one being written (their copy checks running). Two keep the check
    # threads from running dry while the next load runs, but hold one more episode's packets and
    # measured no faster on 2 cores (bench/results/pipeline.md: within this machine's noise)
    AHEAD = 1

    def __init__(self, task: ShardTask, refs: list[Any], loaded: Callable[[SlotEpisode], None] | None = None):
        self.task, self.refs, self.at, self.loaded = task, refs, 0, loaded
        self._prefetch = task.prefetch and len(refs) > 1
        self._ahead: collections.deque[cf.Future] = collections.deque()  # the loads of refs[at:submitted], in order
        self._submitted = 0

    def __enter__(self) -> _Loader:
        return self

    def __exit__(self, *_exc) -> None:
        for load in self._ahead:
            if not load.cancel():  # a load already running: let it end
                with contextlib.suppress(Exception):
                    load.result()

    def _load(self, ref: Any) -> SlotEpisode:
        return self.task.load(ref, self.task.mapping)

    def _load_and_check(self, ref: Any) -> SlotEpisode:
        ep = self._load(ref)
        if self.loaded is not None:
            try:
                self.loaded(ep)
            except Exception:  # noqa: BLE001 - a speculation; the episode is planned and checked again when written
                log.debug("starting the checks of %s ahead failed", getattr(ep, "source_id", ref), exc_info=True)
        return ep

    def next(self) -> SlotEpisode:
        ref, self.at = self.refs[self.at], self.at + 1
        if not self._prefetch:
            return self._load_and_check(ref)
        while self._submitted < min(len(self.refs), self.at + self.AHEAD):  # this one (the first time) and AHEAD after it
            self._ahead.append(submit("load", self._load_and_check, self.refs[self._submitted]))
            self._submitted += 1
        return self._ahead.popleft().result()


def run_views(
    mapping: RobotMapping, refs: Sequence[Any], options: RunOptions, has_view: Callable[[Any, ViewSpec], bool] | None
) -> tuple[RobotMapping, list[str]]:
    """The views this run writes: `--views` selected, then OPTIONAL views no episode has dropped.

    `has_view(ref, view)` says whether an episode has a view's source (a cheap check: a file, a
    video feature, a topic). A required view missing from an episode, or an optional view missing
    from only some, quarantines those episodes later (the writer names the view). Returns
    (mapping, dropped view keys); each dropped view is logged once.
    """
    mapping = options.select(mapping)
    if has_view is None or not refs:
        return mapping, []
    dropped = []
    for view in mapping.views:
        if not view.required and not any(has_view(r, view) for r in refs):
            dropped.append(view.key)
            log.warning(
                "optional view %s (camera %s, source %s) is in none of the %d episode(s): left out of the dataset",
                view.key, view.camera, " or ".join(view.candidates), len(refs),
            )
    if dropped:
        mapping = dataclasses.replace(mapping, views=tuple(v for v in mapping.views if v.key not in dropped))
    return mapping, dropped


def pin_view_sizes(mapping: RobotMapping, refs: Sequence[Any], load, describe, tries: int = 8) -> RobotMapping:
    """Views without a declared `size` get the size of the first episode that loads and probes.

    One dataset has one frame size per view. A single writer takes it from its first episode;
    shards written apart (and merged later) must agree, so the run fixes it here once, from the
    first episode in source order (the same on --resume). Episodes of another size are then
    resized by every shard's writer with a warning.
    """
    open_views = [v for v in mapping.views if v.size is None]
    if not open_views:
        return mapping
    for ref in refs[:tries]:
        try:
            ep = load(ref, mapping)
            sizes = {v.spec.key: v.source.probe() for v in ep.views}
        except Exception as err:  # noqa: BLE001 - any failure here only means: try the next episode
            log.debug("view sizes from %s: %s", describe(ref), err)
            continue
        if all(v.key in sizes for v in open_views):
            pinned = {v.key: (sizes[v.key].height, sizes[v.key].width) for v in open_views}
            log.info("view sizes fixed from %s: %s", describe(ref), pinned)
            views = tuple(dataclasses.replace(v, size=pinned[v.key], size_pinned=True) if v.key in pinned else v for v in mapping.views)
            return dataclasses.replace(mapping, views=views)
    return mapping


def _plan_doc(refs: Sequence[Any], describe, mapping: RobotMapping, shard_size: int, reencode: bool) -> dict[str, Any]:
    ids = [describe(r) for r in refs]
    return {
        "format": "rhinovla-plan/1",
        "robot": mapping.robot,
        "mapping_sha256": mapping.sha256,
        "views": [v.key for v in mapping.views],
        "shard_size": shard_size,
        "reencode": reencode,
        "episodes": len(ids),
        "episodes_sha256": hashlib.sha256("\n".join(ids).encode()).hexdigest(),
    }


def convert_sharded(
    refs: Sequence[Any],
    load: Callable[[Any, RobotMapping], SlotEpisode],
    mapping: RobotMapping,
    out_dir: str | Path,
    options: RunOptions = RunOptions(),
    *,
    describe: Callable[[Any], str] = str,
    pre_quarantined: Sequence[EpisodeError] = (),
    has_view: Callable[[Any, ViewSpec], bool] | None = None,
    prefetch: bool = False,
) -> WriteSummary:
    """Convert `refs` into one dataset at `out_dir`; see the module doc.

    `prefetch`: `load` may run on a thread while the previous episode is written (its episodes
    share no open reader); the next episode's reads then overlap this one's writing.

    With `options.sharded`, `load(ref, mapping)` and `describe(ref)` must be picklable
    (module-level functions or functools.partial of them) because they run in worker processes.
    `load` must build the views of the mapping it is given (see `run_views`: `--views` and
    optional views absent from every episode, found with `has_view`, are left out of it).
    """
    with output_lock(out_dir), _pool(options, load) as pool:  # local workers start now, while the run is planned
        try:
            return _convert_locked(pool, refs, load, mapping, out_dir, options, describe, pre_quarantined, has_view, prefetch)
        except DiskError as err:
            out = Path(out_dir).absolute()
            if not out.exists():
                raise
            # the old OUT_DIR is replaced only by a finished, valid output, so a failed run leaves it as it was
            raise DiskError(f"{err}. {out}: the dataset already there was not replaced and is as it was before this run") from err


def _pool(options: RunOptions, load) -> LocalPool | RayPool:
    if options.executor not in EXECUTORS:
        raise RhinoVLAError(f"unknown executor {options.executor!r}; known: {', '.join(EXECUTORS)}")
    if options.executor == "ray":
        return RayPool(options.workers)
    return LocalPool(options.workers, preload=[m for m in (module_of(load),) if m])


def _convert_locked(pool, refs, load, mapping: RobotMapping, out_dir, options: RunOptions, describe, pre_quarantined, has_view, prefetch) -> WriteSummary:
    from tqdm import tqdm

    t0 = time.perf_counter()
    mapping, dropped = run_views(mapping, refs, options, has_view)
    workers, resume, overwrite = options.workers, options.resume, options.overwrite
    shard_size, progress, reencode = options.shard_size, options.progress, options.reencode
    out = Path(out_dir).absolute()
    for note in recover_swap(out):  # what a killed or failed merge of an earlier run left beside OUT
        log.warning("%s: %s", out, note)
    if out.exists() and not overwrite:
        raise RhinoVLAError(f"{out}: output exists; refusing to write over it (pass --overwrite to replace it)")
    check_output(out, overwrite=overwrite)
    work = out.parent / f".{out.name}.work"
    shards_dir = work / "shards"
    # Shards are the unit of resume and of parallelism: ~2 per worker to balance load (workers are
    # ready at once; every shard adds ~0.3 s of merge), at most 16 episodes so a killed run loses
    # little; one worker needs no balancing.
    shard_size = shard_size or (16 if workers <= 1 else max(1, min(16, -(-len(refs) // (2 * workers)))))
    plan = _plan_doc(refs, describe, mapping, shard_size, reencode)
    if work.exists():
        if not resume:
            raise RhinoVLAError(f"{work}: an unfinished conversion is there; re-run the same command with --resume to finish it, or delete it")
        old = _read_plan(work) if (work / PLAN).exists() else None
        if old is not None and old != plan:
            diff = ", ".join(f"{k}: {old.get(k)!r} -> {plan[k]!r}" for k in plan if old.get(k) != plan[k])
            raise RhinoVLAError(f"{work}: --resume with different inputs ({diff}); use the same arguments or delete {work}")
    else:
        if resume:
            log.info("nothing to resume at %s; starting a new conversion", work)
        try:
            shards_dir.mkdir(parents=True)
        except OSError as err:
            raise RhinoVLAError(f"{out.parent}: cannot write output here ({err.strerror})") from err
    try:
        write_json_atomic(work / PLAN, plan)
    except OSError as err:
        raise disk_failure(err, f"writing {PLAN} of the run", work) or err
    for stale in shards_dir.glob(".shard-*"):  # partial shards and markers of a killed run
        shutil.rmtree(stale, ignore_errors=True) if stale.is_dir() else stale.unlink(missing_ok=True)

    if len(refs) > shard_size:  # several shards: each must give every view the same frame size
        mapping = pin_view_sizes(mapping, refs, load, describe)
        heap.trim()  # the episode it loaded
    tasks = [
        ShardTask(i, list(refs[s : s + shard_size]), str(shards_dir / f"shard-{i:05d}"), load, mapping, describe, reencode, writer=options.writer,
                  prefetch=prefetch, merged=len(refs) > shard_size, marked=options.sharded)
        for i, s in enumerate(range(0, len(refs), shard_size))
    ]
    results: dict[int, WriteSummary] = {}
    kept = [t for t in tasks if Path(t.shard_dir).exists() and not _damaged(Path(t.shard_dir))]  # renamed into place only when finalized
    finished = {k.index for k in kept}
    todo = [t for t in tasks if t.index not in finished]
    for t, summary in zip(kept, _runner(pool)([_FinishedShard(t.shard_dir, mapping.robot) for t in kept]), strict=True):
        results[t.index] = summary
    if results:
        log.warning("resuming: %d of %d shards already finished, %d to do", len(results), len(tasks), len(todo))
    bar = tqdm(total=len(refs), initial=sum(len(tasks[i].refs) for i in results), desc=f"convert {mapping.robot}", unit="ep", disable=not progress)

    def done(t: ShardTask, summary: WriteSummary) -> None:
        results[t.index] = summary
        bar.update(len(t.refs))

    with run_scope() if workers <= 1 else contextlib.nullcontext():  # shards in this process share their threads
        crashed = pool.run(todo, run_shard, done)
    for t in crashed:  # retry alone; a crash now names its episode through the marker file
        t.prefetch = False  # so the episode being loaded is the one the marker names
        while True:
            t.marker.unlink(missing_ok=True)
            again = pool.run([t], run_shard, done, isolate=True)
            if not again:
                break
            culprit = t.marker.read_text() if t.marker.exists() else None
            if culprit is None or culprit in t.exclude:
                raise RhinoVLAError(f"shard {t.index} keeps crashing its worker; episodes {[describe(r) for r in t.refs]}")
            log.error("worker crashed on %s; quarantining it", culprit)
            t.exclude[culprit] = CRASHED
            shutil.rmtree(t.shard_dir, ignore_errors=True)
    bar.close()
    try:
        summary = _merge(out, work, [results[t.index] for t in tasks], [Path(t.shard_dir) for t in tasks], mapping, pre_quarantined, overwrite, _runner(pool))
    except BaseException as err:
        for note in recover_swap(out):  # a half-built OUT must not hold the disk space a --resume needs
            log.info("%s: %s", out, note)
        from rhinovla_data.check.validate import ValidationError  # (already imported by _merge)

        if isinstance(err, ValidationError):  # the gate kept the old dataset; say what happens to the work
            raise ValidationError(
                f"{err} The finished shards stay in {work}: fix the cause, then re-run the same command with --resume "
                f"(it merges them again), or delete {work} to convert from scratch.", err.report,
            ) from err
        named = disk_failure(err, f"merging the finished shards into {out.name}", out.parent, keep=work, need=tree_size(shards_dir))
        if named is None:
            raise
        raise named from err
    summary.seconds = time.perf_counter() - t0
    summary.dropped_views = dropped
    summary.resumed_shards = len(tasks) - len(todo)
    summary.shards = len(tasks)
    shutil.rmtree(work, ignore_errors=True)
    return summary


@dataclass
class _FinishedShard:
    """The summary of a shard an earlier run finished (--resume), with its merge facts: a job for the pool."""

    shard_dir: str
    robot: str

    def __call__(self) -> WriteSummary:
        shard = Path(self.shard_dir)
        s = WriteSummary(out_dir=str(shard), robot=self.robot)
        s.quarantined = read_quarantine(shard)
        _with_facts(s, shard)
        if s.facts is not None:
            s.episodes, s.frames = s.facts.episodes, s.facts.frames
        return s


def _read_plan(work: Path) -> dict[str, Any]:
    """The plan of the interrupted run in `work`; RhinoVLAError (exit 2) when it cannot be read.

    plan.json is written atomically, so a truncated or garbled one was damaged after the run (disk,
    hand edit): the episode list and shard size that the finished shards were made with are then
    unknown, and keeping those shards could drop or duplicate episodes."""
    path = work / PLAN
    try:
        doc = read_json(path, PLAN)
    except InputError as err:
        doc, problem = None, err.problem
    else:
        problem = None if isinstance(doc, dict) and doc.get("format") == "rhinovla-plan/1" else "not a rhinovla-plan/1 object"
    if problem:
        raise RhinoVLAError(
            f"{path}: {problem}; it records which episodes the finished shards of the interrupted run hold, so --resume "
            f"cannot reuse them safely. Delete {work} and convert again without --resume"
        )
    return doc



def _damaged(shard: Path) -> bool:
    """A finished shard whose files no longer match its manifest (a parquet truncated by a crash of
    the disk or the machine, an mp4 replaced): warned about, removed, to be converted again."""
    mismatches = check_manifest(shard, full=True)
    if mismatches == []:
        return False
    what = "; ".join(str(m) for m in mismatches[:3]) if mismatches else "no integrity manifest (meta/rhinovla_manifest.json)"
    log.warning("resuming: finished shard %s is damaged (%s%s); converting it again", shard.name, what,
                f"; and {len(mismatches) - 3} more" if mismatches and len(mismatches) > 3 else "")
    shutil.rmtree(shard)
    return True


@dataclass
class _Job:
    index: int
    job: Callable[[], Any]


def _call(task: _Job) -> Any:
    return task.job()


def _runner(pool: LocalPool | RayPool) -> Callable[[Sequence[Callable[[], Any]]], list[Any]]:
    """Run jobs (picklable callables) on the run's pool (in this process when it has one worker);
    their results in order. A job whose worker died runs once more, alone."""

    def run(jobs: Sequence[Callable[[], Any]]) -> list[Any]:
        results: list[Any] = [None] * len(jobs)

        def done(t: _Job, result: Any) -> None:
            results[t.index] = result

        for t in pool.run([_Job(i, j) for i, j in enumerate(jobs)], _call, done):
            if pool.run([t], _call, done, isolate=True):
                raise RhinoVLAError(f"{type(t.job).__name__} of the merge keeps crashing its worker")
        return results

    return run


def _copied_views(facts: list[Any], mapping: RobotMapping) -> list[str]:
    """The views the shards stream-copied (from their info.json, in their facts). Shards must hold
    each view the same way (all copied or all encoded) to merge; a disagreement is refused with the fix."""
    copied: dict[str, set[bool]] = {}
    for f in facts:
        for k, ft in f.info["features"].items():
            if ft.get("dtype") == "video":
                copied.setdefault(k, set()).add(bool((ft.get("info") or {}).get("rhinovla.stream_copied")))
    mixed = sorted(k for k, modes in copied.items() if len(modes) > 1)
    if mixed:
        raise RhinoVLAError(
            f"views {', '.join(mixed)}: some shards stream-copied them, others had to re-encode them (frames of another size "
            f"or cut from a longer video); one dataset view holds one stream. Fix: declare `size:` for these views in "
            f"{Path(mapping.path).name}, or convert with --reencode (finished shards are kept in the work directory; "
            "delete it to restart with other options)"
        )
    return sorted(k for k, modes in copied.items() if True in modes)


def _merge(out: Path, work: Path, summaries: list[WriteSummary], shards: list[Path], mapping: RobotMapping, pre: Sequence[EpisodeError],
           overwrite: bool, run: Callable[[Sequence[Callable[[], Any]]], list[Any]] | None = None) -> WriteSummary:
    """The finish: the shards' summaries joined, their datasets merged into OUT (write/merge.py: every
    output file written by a job of its own, run by `run`, the run's pool; the sidecar's statistics
    from the jobs' partials), the gate, the swap."""
    from rhinovla_data.check.validate import require_valid
    from rhinovla_data.write.encoding import mark_stream_copied
    from rhinovla_data.write.language import has_language_columns, write_language_columns
    from rhinovla_data.write.merge import run_here

    run = run or run_here
    finished = [(p, s.facts) for p, s in zip(shards, summaries, strict=True) if s.facts is not None]
    total = WriteSummary(out_dir=str(out), robot=mapping.robot)
    total.quarantined = [Quarantined(e.episode, e.file, e.reasons) for e in pre] + [q for s in summaries for q in s.quarantined]
    total.warnings = sum(s.warnings for s in summaries)
    if not finished:  # nothing converted: OUT_DIR is neither created nor replaced
        total.quarantine_file = str(write_quarantine_file(quarantine_beside(out), total.quarantined))
        log.error("no episode converted; %s %s; quarantine report: %s", out, "left unchanged" if out.exists() else "not created", total.quarantine_file)
        return total
    quarantine_beside(out).unlink(missing_ok=True)  # the report of an earlier run that wrote nothing
    facts = [f for _, f in finished]
    copied = _copied_views(facts, mapping) if len(finished) > 1 else []  # one shard: see below
    tmp = staging_dir(out)

    def episodes() -> Iterator[dict[str, Any]]:
        """The one shard's sidecar entries (it is the dataset; see below)."""
        yield from iter_episodes(tmp)

    sealed = False
    if len(finished) == 1:
        os.rename(finished[0][0], tmp)  # the work dir goes away anyway
        if has_language_columns(tmp):
            # one shard of the file-level writer is the dataset already: its info.json marks the copied views,
            # its data holds the language columns, its sidecar the same episodes; only the quarantine count
            # can differ (episodes refused before any shard ran)
            side = json.loads((tmp / SIDECAR).read_text(encoding="utf-8"))
            if side.get("quarantined") != len(total.quarantined):
                side["quarantined"] = len(total.quarantined)
                write_sidecar_doc(tmp, side)
            else:  # its quarantine report and manifest are the dataset's when no other shard or check quarantined any
                sealed = len(summaries) == 1 and not pre
        else:  # one shard of lerobot's writer
            from rhinovla_data.write.merge import shard_facts

            if copied := _copied_views([shard_facts(tmp)], mapping):
                mark_stream_copied(tmp / "meta" / "info.json", copied)
            write_language_columns(tmp, list(episodes()), mapping.fps)  # sub-tasks where lerobot's language tooling sees them
            side = write_sidecar(tmp, mapping, list(episodes()), len(total.quarantined))
        total.frames = sum(e["length"] for e in episodes())
        total.checks = summarize_checks(episodes())
    else:
        side, total.frames, total.checks = _merge_parallel(facts, tmp, work, out.name, mapping, copied, len(total.quarantined), run)
    total.episodes = side["episode_count"]
    total.active_state_slots = side["active_state_slots"]
    total.active_action_slots = side["active_action_slots"]
    if not sealed:
        write_quarantine(tmp, total.quarantined)
        reuse = [tmp] if len(finished) == 1 else [p for p, _ in finished]  # the shards' hashes of the files linked from them
        write_manifest(tmp, reuse=reuse, hashed=None if len(finished) == 1 else _hashed_on(run, tmp, reuse))  # last
        heap.trim()  # the merge's and the statistics' buffers, before the validation gate (when OUT is replaced)
    total.validation = require_valid(tmp, out)  # an existing OUT_DIR is replaced only by a valid dataset
    swap_into_place(tmp, out)
    return total


def _merge_parallel(facts: list[Any], tmp: Path, work: Path, name: str, mapping: RobotMapping, copied: list[str], quarantined: int,
                    run: Callable[[Sequence[Callable[[], Any]]], list[Any]]) -> tuple[dict, int, dict]:
    """Merge several shards into `tmp` with jobs run by `run`: the output data, meta/episodes and
    video files (merge.MergePlan.jobs), each run of shards' sidecar entries renumbered into a part
    of the episodes file (_EpisodesPart), then the sidecar's exact statistics from the data jobs'
    partials and selection passes over the output files (check/stats.py). Returns (sidecar, frames, checks)."""
    from functools import reduce

    from rhinovla_data.check.stats import LEROBOT_QUANTILES, ScanResult, exact_stats
    from rhinovla_data.write.merge import RUN, plan_merge

    plan = plan_merge(facts, tmp, f"rhinovla/{name}", copied=copied, scratch=work / "meta-parts")
    parts = work / "episodes"
    shutil.rmtree(parts, ignore_errors=True)  # a killed merge's
    parts.mkdir(parents=True)
    tallies = [_EpisodesPart(r.roots, plan.shifts[k * RUN].episodes, str(parts / f"part-{k:05d}.jsonl")) for k, r in enumerate(plan.runs)]
    results = run([*plan.jobs, *tallies])
    writers = plan.writers(results)  # the second wave (meta/episodes files): run with the first selection pass
    lerobot_stats, partial = plan.finish(results[: len(plan.jobs)], write_stats=False)
    heap.trim()  # the jobs' results, before the selection passes
    files = [job.dst for job in plan.data]

    def scan(question) -> ScanResult:
        found = run([*writers, *(_Scan(f, question) for f in files)])[len(writers):]
        writers.clear()
        return reduce(lambda a, b: a.merge(b), found)

    full = exact_stats(partial, scan, where=str(tmp), quantiles=LEROBOT_QUANTILES)
    run(writers)  # when no selection pass was needed
    plan.close()
    n = join_episode_parts(tmp, [t.dst for t in tallies])
    side = write_sidecar(tmp, mapping, n, quarantined, lerobot_stats=lerobot_stats, norm_stats=full)
    checks = reduce(lambda a, b: a.merge(b), results[len(plan.jobs):]).summary()
    return side, plan.frames, checks


def _hashed_on(run: Callable[[Sequence[Callable[[], Any]]], list[Any]], root: Path, reuse: list[Path]) -> dict[str, dict]:
    """Manifest entries of the merged output's new files (data, meta), one job per file on the run's
    pool: the workers that wrote them read them back, not the driver."""
    hashed: dict[str, dict] = {}
    for part in run([_Hash(str(root), [rel]) for rel in unhashed_files(root, reuse)]):
        hashed.update(part)
    return hashed


@dataclass
class _Hash:
    root: str
    rels: list[str]

    def __call__(self) -> dict[str, dict]:
        return hash_files(self.root, self.rels)


@dataclass
class _EpisodesPart:
    """A run of shards' sidecar entries, renumbered from `first`, into one part of the episodes file;
    returns their ChecksTally."""

    roots: list[str]
    first: int
    dst: str

    def __call__(self) -> ChecksTally:
        tally, index = ChecksTally(), self.first
        with open(self.dst, "wb") as f:
            for root in self.roots:
                for e in iter_episodes(root):
                    e["episode_index"] = index
                    index += 1
                    tally.add(e)
                    f.write(episode_line(e))
        return tally


@dataclass
class _Scan:
    """One selection pass of the sidecar's statistics over one output data file."""

    file: str
    question: Any

    def __call__(self) -> Any:
        from rhinovla_data.check.stats import file_batches

        return self.question.run(file_batches([Path(self.file)])())
