"""The finish of a sharded run: the merge against lerobot's aggregate_datasets, the whole finish on
1 worker vs 2 (process pool) vs a 2-node Ray cluster, and what it costs at AgiBot World Beta's size.

    uv run python bench/merge.py                                 # writes bench/results/merge.md (+ merge.json)
    uv run python bench/merge.py --shards 4 16 64 --finish-shards 64 --data-mb 1

One shard is converted (`converters.agibot.convert`, file-level writer: 3 colour cameras + head
depth, 96x128) and copied to make N identical finished shards; then, each in a fresh process and
on the same shards:

  merge    rhinovla_data.write.merge.merge_shards (the lerobot-format files only, in this process)
           against lerobot's aggregate_datasets(concatenate_videos=False) with shutil.copy made a
           hard link (the merge this toolkit ran before: no video byte is rewritten by either);
           wall seconds, bytes written (/proc/self/io write_bytes), the output's bytes excluding
           the hard-linked mp4s, and the peak resident set above the process just before (VmHWM).
  finish   the whole finish of a run (write/shards.py `_merge`: the merge's jobs, the sidecar's exact
           statistics from the jobs' partials and selection passes, the episodes file, the swap) of
           --finish-shards shards, with data files of --data-mb MB (lerobot's default is 100 MB; a
           small limit gives this small run several output files, the merge's unit of parallelism):
             serial  every job in this process (what 1 worker does)
             pool    the local process pool, 2 workers (forks of the process)
             ray     a 2-node Ray cluster (ray.cluster_utils.Cluster, 1 CPU per node), workers warmed
           Every output must equal the serial one byte for byte (checked after the timing).

The projection to AgiBot World Beta (arXiv:2503.06669: 1,001,552 episodes, 321 M frames, shards of
16 episodes, output data files of 100 MB) splits the finish as the code does:
  - jobs (parallel): per-frame CPU of each kind of job, measured in the serial finish; every output
    data file is one job, so a pass over the data takes as long as one output file's job;
  - driver (serial): planning per shard (measured on synthetic facts of 2,000 and 8,000 shards),
    adding each job's result, lerobot's aggregate_stats over the runs of 64 shards, joining the
    episode parts (bytes per episode measured), measured here at those counts;
  - Ray's per-task cost on the driver (measured with no-op jobs on the 2-node cluster);
  - shared storage: bytes read and written, at the --storage-gbps given (an assumption, not measured).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BETA_EPISODES = 1_001_552
BETA_FRAMES = 321_436_800  # 2,976.4 h at 30 fps (bench/workers.py)
SHARD_EPISODES = 16
NODES, CORES = 64, 32


def vm_hwm_mib() -> float:
    line = next(x for x in Path("/proc/self/status").read_text().splitlines() if x.startswith("VmHWM:"))
    return int(line.split()[1]) / 1024


def reset_hwm() -> None:
    """Reset VmHWM to the current RSS (Linux: write 5 to clear_refs)."""
    Path("/proc/self/clear_refs").write_text("5")


def write_bytes() -> int:
    with open("/proc/self/io") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("write_bytes:"))


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


# -- children -------------------------------------------------------------------------------------


def child_merge(method: str, shards_dir: str, out: str) -> dict:
    import lerobot.datasets.aggregate as aggregate

    from rhinovla_data.write.merge import merge_shards

    roots = sorted(Path(shards_dir).iterdir())
    if method == "lerobot":
        def link(src, dst, *, follow_symlinks=True):
            os.link(src, dst)
            return dst

        aggregate.shutil = type(shutil)("shutil_linking")
        aggregate.shutil.__dict__.update({**vars(shutil), "copy": link})
    reset_hwm()
    base, w0, t0 = vm_hwm_mib(), write_bytes(), time.perf_counter()
    if method == "ours":
        merge_shards(roots, Path(out), "rhinovla/merged")
    else:
        aggregate.aggregate_datasets([f"rhinovla/{p.name}" for p in roots], "rhinovla/merged", roots=roots, aggr_root=Path(out), concatenate_videos=False)
    seconds = time.perf_counter() - t0
    written, peak = write_bytes() - w0, vm_hwm_mib() - base
    return {"seconds": seconds, "written": written, "peak_above_mib": peak}


def _warm(_x=None) -> int:
    """A Ray task that imports what the finish's jobs import (a real run's workers have, from its shards)."""
    import rhinovla_data.check.stats  # noqa: F401
    import rhinovla_data.write.merge  # noqa: F401
    import rhinovla_data.write.shards  # noqa: F401
    from lerobot.datasets.compute_stats import aggregate_stats  # noqa: F401

    time.sleep(0.5)
    return os.getpid()


class _Noop:
    def __call__(self) -> None:
        return None


def child_finish(method: str, shards_dir: str, out: str, data_mb: str) -> dict:
    import lerobot.datasets.lerobot_dataset  # noqa: F401  (a run's process has imported it: not measured)

    import rhinovla_data.write.shards as sh
    from rhinovla_data.contract.mapping import get_robot_mapping
    from rhinovla_data.write import merge
    from rhinovla_data.write.workers import LocalPool, RayPool

    merge.DATA_FILES_SIZE_IN_MB = float(data_mb)
    roots = sorted(Path(shards_dir).iterdir())
    mapping = get_robot_mapping("agibot_g1")
    summaries = [sh._FinishedShard(str(r), mapping.robot)() for r in roots]  # a run's workers return these with the shards
    out = Path(out)
    work = out.parent / f".{out.name}.work"
    work.mkdir(parents=True)
    res: dict = {"method": method}
    jobs: dict[str, float] = defaultdict(float)
    counts: dict[str, int] = defaultdict(int)
    sizes: dict[str, int] = defaultdict(int)
    passes = [0]

    def timed_here(batch):
        if any(type(j).__name__ == "_Scan" for j in batch):  # a selection pass
            passes[0] += 1
        results = []
        for j in batch:
            t = time.perf_counter()
            results.append(j())
            name = type(j).__name__
            jobs[name] += time.perf_counter() - t
            counts[name] += 1
            sizes[name] += len(pickle.dumps(results[-1]))
        return results

    cluster = None
    if method == "serial":
        pool, run = None, timed_here
    elif method == "pool":
        pool = LocalPool(2)
        pool.__enter__()
        run = sh._runner(pool)
        run([_Noop() for _ in range(4)])  # both workers up (a real run's are, from its shards)
    else:
        import ray
        from ray.cluster_utils import Cluster

        cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
        cluster.add_node(num_cpus=1)
        ray.init(address=cluster.address, include_dashboard=False, log_to_driver=False)
        res["nodes"] = len([n for n in ray.nodes() if n["Alive"]])
        warm = ray.remote(num_cpus=1)(_warm)
        ray.get([warm.remote() for _ in range(6)])
        pool = RayPool(2)
        run = sh._runner(pool)
        t, c = time.perf_counter(), cpu_s()
        run([_Noop() for _ in range(200)])
        res["ray_task_s"] = (time.perf_counter() - t) / 200  # wall per task, 4 in flight: latency-bound here
        res["ray_task_cpu_s"] = (cpu_s() - c) / 200  # the driver's CPU per task: what a 2,048-core cluster's driver pays
    c0, t0 = cpu_s(), time.perf_counter()
    summary = sh._merge(out, work, summaries, roots, mapping, [], False, run)
    res.update(seconds=time.perf_counter() - t0, driver_cpu_s=cpu_s() - c0, frames=summary.frames, episodes=summary.episodes, shards=len(roots))
    if method == "serial":
        res.update(jobs=dict(jobs), counts=dict(counts), sizes=dict(sizes), passes=passes[0])
    if pool is not None and method == "pool":
        pool.__exit__(None, None, None)
    if cluster is not None:
        import ray

        ray.shutdown()
        cluster.shutdown()
    return res


DATA_SCALE_FRAMES = 400_000  # frames of the merge planned to time one output data file at lerobot's 100 MB


def child_datafile(shards_dir: str, tmp: str) -> dict:
    """The first output data file (DataFileJob) of a merge planned at lerobot's 100 MB limit: one shard
    repeated until the merge holds DATA_SCALE_FRAMES frames, so the file timed is a full-size one
    (~1,200 shards' rows) with its per-row-group and per-stats-batch costs at their real counts."""
    import dataclasses

    import pyarrow.parquet as pq

    from rhinovla_data.write.merge import plan_merge, shard_facts

    facts = shard_facts(min(Path(shards_dir).iterdir()))
    k = -(-DATA_SCALE_FRAMES // facts.frames)
    plan = plan_merge([dataclasses.replace(facts) for _ in range(k)], Path(tmp) / "data_scale", "rhinovla/scale", data_files_size_in_mb=100.0)
    job = plan.data[0]
    t = time.perf_counter()
    job()
    seconds = time.perf_counter() - t
    frames = pq.ParquetFile(job.dst).metadata.num_rows
    shutil.rmtree(Path(tmp) / "data_scale", ignore_errors=True)
    return {"frames": frames, "seconds": seconds, "sources": len(job.sources), "files_planned": len(plan.data)}


META_SCALE_ROWS = (4_096, 16_384)  # meta/episodes rows of the two MetaFileJobs timed at scale


def child_metafile(out: str, tmp: str) -> dict:
    """MetaFileJob at the sizes of real output files: the serial finish's meta/episodes rows repeated
    into parts of RUN shards x SHARD_EPISODES rows (what a MetaPartJob hands on), written into one
    file of each META_SCALE_ROWS size. Its cost is per row group and column more than per row, so
    the finish's 32-episode job alone would overstate it at Beta's size."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from rhinovla_data.write.merge import RUN, MetaFileJob

    files = sorted((Path(out) / "meta" / "episodes").rglob("*.parquet"))
    rows = pa.concat_tables([pq.read_table(f) for f in files])
    per_part = RUN * SHARD_EPISODES
    part_table = pa.concat_tables([rows] * -(-per_part // rows.num_rows)).slice(0, per_part)
    part = Path(tmp) / "meta_scale_part.arrow"
    with pa.OSFile(str(part), "wb") as sink, pa.ipc.new_file(sink, part_table.schema) as writer:
        writer.write_table(part_table)
    schema = part_table.schema.serialize().to_pybytes()
    seconds = []
    for n in META_SCALE_ROWS:
        dst = Path(tmp) / f"meta_scale_{n}.parquet"
        job = MetaFileJob(str(dst), schema, [(str(part), [SHARD_EPISODES] * RUN)] * (n // per_part))
        t = time.perf_counter()
        job()
        seconds.append(time.perf_counter() - t)
        assert pq.ParquetFile(dst).metadata.num_rows == n
        dst.unlink()
    return {"rows": list(META_SCALE_ROWS), "seconds": seconds, "columns": part_table.num_columns}


def child_driver(shards_dir: str, tmp: str) -> dict:
    """The driver's serial costs at scale: planning per shard, adding job results, aggregating runs, joining parts."""
    import dataclasses

    from rhinovla_data.contract.sidecar import join_episode_parts
    from rhinovla_data.write.lerobot_format import aggregate_stats, load_stats
    from rhinovla_data.write.merge import plan_merge, shard_facts

    roots = sorted(Path(shards_dir).iterdir())
    facts = shard_facts(roots[0])
    out: dict = {}
    times = {}
    for k in (2000, 8000):
        many = [dataclasses.replace(facts, root=f"{facts.root}") for _ in range(k)]  # the same shard k times: plan only
        t = time.perf_counter()
        plan_merge(many, Path(tmp) / f"plan{k}", "rhinovla/plan")
        times[k] = time.perf_counter() - t
    out["plan_per_shard_s"] = (times[8000] - times[2000]) / 6000
    stats = load_stats(roots[0])
    runs = [stats] * 1000
    t = time.perf_counter()
    aggregate_stats(runs)
    out["aggregate_runs_per_run_s"] = (time.perf_counter() - t) / 1000
    parts = Path(tmp) / "parts"
    parts.mkdir()
    line = (roots[0] / "meta" / "rhinovla_episodes.jsonl").read_text().splitlines()[0] + "\n"
    out["episode_entry_bytes"] = len(line)
    for i in range(20):
        (parts / f"p{i}.jsonl").write_text(line * 5000)
    root = Path(tmp) / "join"
    (root / "meta").mkdir(parents=True)
    t = time.perf_counter()
    n = join_episode_parts(root, [str(p) for p in sorted(parts.iterdir())])
    out["join_per_episode_s"] = (time.perf_counter() - t) / n
    return out


# -- parent ---------------------------------------------------------------------------------------


def run_child(*args: str) -> dict:
    r = subprocess.run([sys.executable, __file__, "--child", *args], capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise SystemExit(f"{args[0]} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def unlinked_bytes(root: Path) -> int:
    """Bytes of the output's files that are not hard links to a shard's (what the merge wrote)."""
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file() and p.stat().st_nlink == 1)


def lerobot_mb(folder: Path) -> float:
    from lerobot.datasets.io_utils import get_parquet_file_size_in_mb

    return sum(get_parquet_file_size_in_mb(p) for p in folder.rglob("*.parquet"))


def data_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in (root / "data").rglob("*.parquet"))


def check(out: Path, episodes: int) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("rhinovla/check", root=out, video_backend="pyav")
    assert ds.num_episodes == episodes, (out, ds.num_episodes, episodes)
    ds[len(ds) - 1]


def same_bytes(a: Path, b: Path) -> bool:
    fa = sorted(str(p.relative_to(a)) for p in a.rglob("*") if p.is_file())
    fb = sorted(str(p.relative_to(b)) for p in b.rglob("*") if p.is_file())
    return fa == fb and all((a / f).read_bytes() == (b / f).read_bytes() for f in fa)


def make_shards(tmp: Path, n: int, episodes: int, frames: int) -> Path:
    from converters.agibot import convert
    from converters.fixtures.agibot import RawEpisode, write_raw_tree
    from rhinovla_data.write.shards import RunOptions

    one = tmp / "one"
    if not one.exists():
        eps = [RawEpisode(7000 + i, n_frames=frames, height=96, width=128) for i in range(episodes)]
        convert(write_raw_tree(tmp / "raw", eps), one, options=RunOptions(progress=False))
    shards = tmp / f"shards{n}"
    for i in range(n):
        shutil.copytree(one, shards / f"shard-{i:05d}")
    return shards


def finish_rates(tmp: Path, n: int, episodes: int, frames: int, data_mb: float, methods=("serial", "pool", "ray")) -> dict:
    """The finish of n shards by each method, output compared with the serial one; the driver's costs."""
    shards = make_shards(tmp, n, episodes, frames)
    rows = {}
    for m in methods:
        out = tmp / f"finish_{m}"
        rows[m] = run_child("finish", m, str(shards), str(out), str(data_mb))
        rows[m]["data_files"] = len(list((out / "data").rglob("*.parquet")))
        rows[m]["data_bytes"] = data_bytes(out)
        rows[m]["data_mb_lerobot"] = lerobot_mb(out / "data")  # the size lerobot's roll-over counts (uncompressed)
        rows[m]["meta_mb_lerobot"] = lerobot_mb(out / "meta" / "episodes")
        rows[m]["same_as_serial"] = m == "serial" or same_bytes(out, tmp / "finish_serial")
        print(json.dumps(rows[m]), flush=True)
    check(tmp / "finish_serial", n * episodes)
    rows["driver"] = run_child("driver", str(shards), str(tmp))
    rows["meta_scale"] = run_child("metafile", str(tmp / "finish_serial"), str(tmp))
    rows["data_scale"] = run_child("datafile", str(shards), str(tmp))
    for m in methods:
        shutil.rmtree(tmp / f"finish_{m}")
    shutil.rmtree(shards)
    return rows


PER_SHARD, PER_EPISODE = ("MetaPartJob", "ShardRunJob"), ("MetaFileJob", "_EpisodesPart")  # what each job's time grows with (else: frames)


def project_finish(rows: dict, storage_gbps: float, data_file_mb: float = 100.0) -> dict:
    """The finish of AgiBot World Beta on NODES x CORES, from the measured rates (module doc)."""
    s = rows["serial"]
    unit = {k: s["shards"] if k in PER_SHARD else s["episodes"] if k in PER_EPISODE else s["frames"] for k in s["jobs"]}
    rate = {k: v / unit[k] for k, v in s["jobs"].items()}  # seconds per shard / episode / frame
    bytes_per_frame = s["data_bytes"] / s["frames"]  # on disk
    shards = -(-BETA_EPISODES // SHARD_EPISODES)
    data_files = BETA_FRAMES * s["data_mb_lerobot"] / s["frames"] / data_file_mb  # lerobot rolls over at 100 MB uncompressed
    meta_files = max(1.0, BETA_EPISODES * s["meta_mb_lerobot"] / s["episodes"] / data_file_mb)
    frames_per_file = BETA_FRAMES / data_files
    runs = -(-shards // 64)
    cores = NODES * CORES
    beta = {k: shards if k in PER_SHARD else BETA_EPISODES if k in PER_EPISODE else BETA_FRAMES for k in rate}
    cpu = {k: rate[k] * beta[k] for k in rate}  # core-seconds at Beta's size
    data_job = rate.get("DataFileJob", 0) * frames_per_file
    if "data_scale" in rows:  # one full-size output file timed: its seconds per frame, at Beta's frames per file
        data_job = rows["data_scale"]["seconds"] / rows["data_scale"]["frames"] * frames_per_file
    longest = {  # the one job of each kind that takes longest at Beta's size
        "DataFileJob": data_job,
        "MetaPartJob": rate.get("MetaPartJob", 0) * 64,
        "ShardRunJob": rate.get("ShardRunJob", 0) * 64,
        "_EpisodesPart": rate.get("_EpisodesPart", 0) * 64 * SHARD_EPISODES,
    }
    first_wave = max(max(longest.values()), sum(v for k, v in cpu.items() if k not in ("_Scan", "MetaFileJob")) / cores)
    passes = max(1, s["passes"])
    per_pass = max(rate.get("_Scan", 0) / passes * frames_per_file, cpu.get("_Scan", 0) / passes / cores)
    longest["MetaFileJob"] = rate.get("MetaFileJob", 0) * BETA_EPISODES / meta_files  # the second wave, beside the first pass
    if "meta_scale" in rows:  # measured at output-file sizes: a line through the two, at Beta's rows per file
        (n1, n2), (s1, s2) = rows["meta_scale"]["rows"], rows["meta_scale"]["seconds"]
        per_row = (s2 - s1) / (n2 - n1)
        longest["MetaFileJob"] = s1 + per_row * (BETA_EPISODES / meta_files - n1)
    scan_wave = max(per_pass, longest["MetaFileJob"]) + (passes - 1) * per_pass
    tasks = data_files * (1 + passes) + meta_files + shards / 64 * 2 + runs
    ray_s = tasks * rows.get("ray", {}).get("ray_task_cpu_s", 0.0)
    per_result = {k: s["sizes"][k] / s["counts"][k] for k in s["sizes"]}
    result_bytes = (per_result.get("DataFileJob", 0) + per_result.get("_Scan", 0) * passes) * data_files + per_result.get("ShardRunJob", 0) * runs
    d = rows["driver"]
    driver = {
        "plan": d["plan_per_shard_s"] * shards,
        "aggregate stats of the runs": d["aggregate_runs_per_run_s"] * runs,
        "episodes file (join the parts)": d["join_per_episode_s"] * BETA_EPISODES,
        "job results received (at 1 GB/s)": result_bytes / 1e9,
        "Ray tasks (driver CPU)": ray_s,
    }
    io_bytes = BETA_FRAMES * bytes_per_frame * (2 + passes)  # read the shards' data, write the output, read it per pass
    storage = io_bytes / (storage_gbps * 1e9)
    total = first_wave + scan_wave + sum(driver.values()) + storage
    return {
        "shards": shards, "data_files": data_files, "meta_files": meta_files, "frames_per_file": frames_per_file, "runs": runs, "passes": passes,
        "jobs_first_wave_s": first_wave, "longest_job_s": longest, "jobs_passes_s": scan_wave, "driver": driver, "storage_s": storage,
        "io_tb": io_bytes / 1e12, "total_s": total, "meta_rows_per_file": BETA_EPISODES / meta_files, "bytes_per_frame": bytes_per_frame, "rates": rate, "cpu_core_s": cpu,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--shards", type=int, nargs="+", default=[4, 16, 64])
    p.add_argument("--episodes-per-shard", type=int, default=2)
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--finish-shards", type=int, default=64)
    p.add_argument("--data-mb", type=float, default=1.0, help="data file size limit of the finish runs (MB)")
    p.add_argument("--storage-gbps", type=float, default=10.0, help="shared storage bandwidth assumed for the projection (GB/s)")
    p.add_argument("--methods", default="serial,pool,ray")
    p.add_argument("--child", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    p.add_argument("--results", default=str(ROOT / "bench" / "results" / "merge.md"))
    args = p.parse_args()
    if args.child:
        kind, *rest = args.child
        fn = {"finish": child_finish, "driver": child_driver, "metafile": child_metafile, "datafile": child_datafile}.get(kind)
        print(json.dumps(fn(*rest) if fn else child_merge(kind, *rest)))
        return

    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    rows = []
    with tempfile.TemporaryDirectory(prefix="rhinovla-bench-merge-") as tmp:
        tmp = Path(tmp)
        for n in args.shards:
            shards = make_shards(tmp, n, args.episodes_per_shard, args.frames)
            row = {"shards": n, "episodes": n * args.episodes_per_shard, "frames": n * args.episodes_per_shard * args.frames}
            for method in ("ours", "lerobot"):
                out = tmp / f"{method}{n}"
                r = run_child(method, str(shards), str(out))
                r["output"] = unlinked_bytes(out)
                check(out, row["episodes"])
                row[method] = r
                shutil.rmtree(out)
            shutil.rmtree(shards)
            rows.append(row)
            print(json.dumps(row), flush=True)
        finish = finish_rates(tmp, args.finish_shards, args.episodes_per_shard, args.frames, args.data_mb, tuple(args.methods.split(",")))
    proj = project_finish(finish, args.storage_gbps)
    Path(args.results).with_suffix(".json").write_text(json.dumps({"finish": finish, "projection": proj}, indent=1))
    Path(args.results).write_text(report(args, started, rows, finish, proj))
    print(Path(args.results).read_text())


def report(args, started: str, rows: list, finish: dict, proj: dict) -> str:
    cmd = (f"uv run python bench/merge.py --shards {' '.join(map(str, args.shards))} --episodes-per-shard {args.episodes_per_shard} "
           f"--frames {args.frames} --finish-shards {args.finish_shards} --data-mb {args.data_mb:g} --storage-gbps {args.storage_gbps:g}")
    L = [
        "# The finish of a sharded run: merge vs lerobot's aggregate_datasets, 1 vs 2 workers vs Ray, AgiBot World Beta",
        "",
        f"`{cmd}` on {platform.machine()} / {platform.python_version()} ({os.cpu_count()} cores), {started}; load average "
        f"{os.getloadavg()[0]:.1f} at the end.",
        "Each shard: a finished dataset of the bench's AgiBot fixture (3 colour cameras stream-copied + head depth, 96x128).",
        "",
        "## The merge (lerobot-format files only, one process) vs lerobot's aggregate_datasets",
        "",
        "Both merges hard-link the shards' mp4s; written = the merge process's write_bytes; must write = the output's bytes",
        "that are not hard links; peak = VmHWM growth during the merge.",
        "",
        "| shards | episodes | ours s | lerobot s | speedup | ours written / must write | lerobot written / must write | ours peak +MiB | lerobot peak +MiB |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        o, lr = r["ours"], r["lerobot"]
        L.append(
            f"| {r['shards']} | {r['episodes']} | {o['seconds']:.2f} | {lr['seconds']:.2f} | {lr['seconds'] / o['seconds']:.1f}x | "
            f"{o['written'] / o['output']:.2f} | {lr['written'] / lr['output']:.2f} | {o['peak_above_mib']:.0f} | {lr['peak_above_mib']:.0f} |"
        )
    s = finish["serial"]
    L += [
        "",
        f"## The whole finish: {args.finish_shards} shards, {s['episodes']} episodes, {s['frames']} frames, data files of {args.data_mb:g} MB",
        "",
        "| finish | seconds | frames/s | vs serial | driver CPU s | output data files | same bytes as serial |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    names = {"serial": "serial: every job in this process (1 worker)", "pool": "process pool, 2 workers",
             "ray": f"Ray cluster, {finish.get('ray', {}).get('nodes', '?')} nodes x 1 CPU"}
    for m in ("serial", "pool", "ray"):
        if m in finish:
            r = finish[m]
            L.append(f"| {names[m]} | {r['seconds']:.2f} | {r['frames'] / r['seconds']:.0f} | {s['seconds'] / r['seconds']:.2f}x | "
                     f"{r['driver_cpu_s']:.2f} | {r['data_files']} | {'yes' if r['same_as_serial'] else 'NO'} |")
    L += [
        "",
        "Jobs of the serial finish (seconds in each kind of job, how many, bytes of their pickled results):",
        "",
        "| job | seconds | jobs | ms per shard | µs per frame | result KB per job |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for k, v in s["jobs"].items():
        L.append(f"| {k} | {v:.2f} | {s['counts'][k]} | {v / s['shards'] * 1e3:.2f} | {v / s['frames'] * 1e6:.1f} | "
                 f"{s['sizes'][k] / s['counts'][k] / 1024:.1f} |")
    L.append(f"| (driver: everything else) | {s['seconds'] - sum(s['jobs'].values()):.2f} | | | |")
    d = finish["driver"]
    L += [
        "",
        f"Selection passes over the output files: {s['passes']} (at most 2 for float32 data: 11 + 11 + 10 key bits). "
        f"Driver costs measured apart: planning {d['plan_per_shard_s'] * 1e6:.0f} µs per shard, lerobot's aggregate_stats "
        f"{d['aggregate_runs_per_run_s'] * 1e3:.2f} ms per run of shards, joining the episode parts "
        f"{d['join_per_episode_s'] * 1e6:.2f} µs per episode ({d['episode_entry_bytes']} bytes each); Ray: "
        f"{finish.get('ray', {}).get('ray_task_s', float('nan')) * 1e3:.1f} ms per no-op task on this 2-node cluster (4 in flight: "
        f"latency), {finish.get('ray', {}).get('ray_task_cpu_s', float('nan')) * 1e3:.2f} ms of the driver's CPU per task.",
    ]
    if "data_scale" in finish:
        m = finish["data_scale"]
        L += ["", (f"An output data file (DataFileJob) at lerobot's 100 MB: the first of {m['files_planned']} files of a merge of one shard "
                   f"repeated, {m['frames']:,} frames from {m['sources']} source files in {m['seconds']:.1f} s "
                   f"({m['seconds'] / m['frames'] * 1e6:.1f} µs per frame; the finish's small files: "
                   f"{s['jobs'].get('DataFileJob', 0) / s['frames'] * 1e6:.1f}); the projection takes this rate.")]
    if "meta_scale" in finish:
        m = finish["meta_scale"]
        sizes = ", ".join(f"{n:,} rows {t:.2f} s" for n, t in zip(m["rows"], m["seconds"], strict=True))
        alone = s["jobs"].get("MetaFileJob", 0) / s["episodes"] * proj["meta_rows_per_file"]
        L += ["", (f"A meta/episodes writer (MetaFileJob) at output-file sizes, the finish's rows repeated in parts of {SHARD_EPISODES * 64} "
                   f"({m['columns']} columns): {sizes}; the projection takes the line through them at "
                   f"{proj['meta_rows_per_file']:,.0f} rows per file (the {s['episodes']}-episode job's rate alone: {alone:.1f} s).")]
    L += [
        "",
        f"## Projection: the finish of AgiBot World Beta on {NODES} nodes x {CORES} cores",
        "",
        f"{BETA_EPISODES:,} episodes, {BETA_FRAMES / 1e6:.0f} M frames; {proj['shards']:,} shards of {SHARD_EPISODES}; "
        f"{proj['bytes_per_frame']:.0f} parquet bytes per frame on disk (measured) -> {proj['data_files']:,.0f} output data files of "
        f"100 MB as lerobot counts them ({proj['frames_per_file']:,.0f} frames each), {proj['meta_files']:,.0f} meta/episodes files, "
        f"{proj['runs']:,} runs of 64 shards.",
        "",
        "| part | seconds |",
        "|---|---:|",
        f"| jobs, first wave (data files, meta/episodes parts, video links + stats, episode parts): the longest job (" + ", ".join(
            f"{k} {v:.1f} s" for k, v in proj["longest_job_s"].items() if k != "MetaFileJob") + f") or all their CPU / {NODES * CORES} cores "
        f"({sum(v for k, v in proj['cpu_core_s'].items() if k not in ('_Scan', 'MetaFileJob')) / (NODES * CORES):.1f} s) | {proj['jobs_first_wave_s']:.1f} |",
        f"| jobs: {proj['passes']} selection pass(es) over the output files, the meta/episodes writers "
        f"(MetaFileJob {proj['longest_job_s']['MetaFileJob']:.1f} s each) beside the first | {proj['jobs_passes_s']:.1f} |",
        *(f"| driver: {k} | {v:.1f} |" for k, v in proj["driver"].items()),
        f"| shared storage: {proj['io_tb']:.2f} TB read + written at {args.storage_gbps:g} GB/s (assumed) | {proj['storage_s']:.1f} |",
        f"| **the finish** | **{proj['total_s']:.0f}** |",
        "",
        "bench/workers.py puts this beside the conversion's own wall time on the same cluster (the target: the finish <= 10% of it).",
    ]
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    main()
