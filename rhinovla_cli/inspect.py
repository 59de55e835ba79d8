"""`rhinovla-inspect`: look at converted datasets in Rerun (views, active slots, masks, task text),
or compare the action masks of several robots' datasets."""

from __future__ import annotations

import argparse
import sys
import time
from urllib.parse import quote

from rhinovla_cli.common import add_log_level, add_repo_id, dataset_dirs, setup_logging, stops_on_signals
from rhinovla_cli.table import format_table
from rhinovla_data.contract.errors import RhinoVLAError

EPILOG = """examples:
  rhinovla-inspect out/agibot_demo --spawn                        # every episode, native viewer
  rhinovla-inspect out/agibot_demo --episode 0 2 --save ep.rrd    # then: rerun ep.rrd
  rhinovla-inspect out/agibot_demo --episode 1 --serve            # remote browser / viewer
  rhinovla-inspect --compare out/g1 out/g1_dex --png masks.png --save compare.rrd
  rhinovla-inspect --repo-id rhinovla/g1 --episode 0 --save ep0.rrd   # $HF_LEROBOT_HOME/rhinovla/g1

One Rerun recording per episode, all with the same entity paths:
  views/{role}_{modality}  (+ /label "[role | modality]"): rgb = the dataset's own mp4 (AssetVideo) with a
  VideoFrameReference per frame, depth = DepthImage every --depth-every frames; state/{group}/{slot}, action/{group}/{slot}
  (active slots only; masked frames are gaps), masks/state, masks/action (72 x T), summary, task, subtasks.
Timelines: frame (frame_index) and time (seconds). --save with several episodes writes one .rrd
holding one recording per episode. --compare logs compare/action_mask_hamming.
A plain LeRobot dataset (no meta/rhinovla.json) opens too: its cameras, and state/action per named dimension.

Exit status: 0 on success, 2 for usage errors and unreadable or unknown datasets."""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rhinovla-inspect", description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("datasets", nargs="*", metavar="DATASET_DIR",
                   help="dataset written by rhinovla-convert, or any LeRobot v3.0 dataset (several with --compare)")
    add_repo_id(p)
    p.add_argument("--episode", "--episodes", dest="episodes", type=int, nargs="+", metavar="N",
                   help="dataset episode indices (0-based, as in meta/episodes; not source ids) (default: all)")
    p.add_argument("--depth-every", type=int, default=10, metavar="N",
                   help="log depth views as DepthImage every N frames (default 10): Rerun's video decoder cannot demux "
                        "lerobot's 12-bit HEVC depth mp4s, so depth is decoded here; rgb views reference the dataset's own mp4s")
    p.add_argument("--compare", action="store_true", help="compare the union action masks of the datasets (Hamming distance)")
    p.add_argument("--png", metavar="OUT.png", help="with --compare: save the Hamming heat map as a PNG")
    sink = p.add_mutually_exclusive_group()
    sink.add_argument("--save", metavar="OUT.rrd", help="write an .rrd file (no viewer)")
    sink.add_argument("--spawn", action="store_true", help="open the native Rerun viewer")
    sink.add_argument("--serve", action="store_true", help="serve over gRPC + web viewer for a remote browser; Ctrl-C stops")
    p.add_argument("--web-port", type=int, default=9090, help="with --serve: port of the web viewer (default 9090)")
    p.add_argument("--grpc-port", type=int, default=9876, help="with --serve: port of the gRPC server (default 9876)")
    return p


def _serve_forever(url: str | None, web_port: int, grpc_port: int) -> None:
    import rerun as rr

    if url is None:
        return
    try:
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=url)
        web = f"http://localhost:{web_port}/?url={quote(url, safe=':/')}"
    except Exception as err:  # noqa: BLE001 - the web viewer assets may be absent from a build; gRPC still works
        web = f"(web viewer unavailable: {err})"
    print(f"serving: {url}")
    print(f"  native viewer: rerun --connect {url}")
    print(f"  browser:       {web}")
    print(f"  (from another machine: ssh -L {grpc_port}:localhost:{grpc_port} -L {web_port}:localhost:{web_port} HOST, then open the URL)")
    print("Ctrl-C to stop")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass


def _outputs(args: argparse.Namespace, saved: str | None, url: str | None) -> int:
    """Report the written files and serve until Ctrl-C if asked (the caller still holds the recordings)."""
    if args.png:
        print(f"wrote {args.png}")
    if saved:
        print(f"wrote {saved}; view with: rerun {args.save}")
    if args.serve:
        _serve_forever(url, args.web_port, args.grpc_port)
    return 0


def _run_inspect(args: argparse.Namespace) -> int:
    from rhinovla_data.tools.inspect import inspect_dataset, rerun_version

    if len(args.datasets) != 1:
        raise RhinoVLAError(f"inspect one dataset at a time (got {len(args.datasets)}); use --compare for several")
    if args.png:
        raise RhinoVLAError("--png is for --compare")
    rows, recs, url = inspect_dataset(
        args.datasets[0], args.episodes, save=args.save, spawn=args.spawn, serve=args.serve,
        grpc_port=args.grpc_port, progress=sys.stderr.isatty(), depth_every=args.depth_every,
    )
    print(
        format_table(
            ["episode", "source", "frames", "views", "state slots", "action slots", "task"],
            [[r.episode, r.source, r.frames, r.views, r.state_slots, r.action_slots, r.task[:60]] for r in rows],
        )
    )
    saved = f"{args.save} ({len(rows)} recording(s), rerun-sdk {rerun_version()})" if args.save else None
    code = _outputs(args, saved, url)
    del recs  # flush and close the recordings before returning
    return code


def _run_compare(args: argparse.Namespace) -> int:
    from rhinovla_data.tools.inspect import compare_datasets

    if len(args.datasets) < 2:
        raise RhinoVLAError("--compare needs at least two datasets")
    if args.episodes:
        raise RhinoVLAError("--episode does not apply to --compare (masks are taken over all frames)")
    if not (args.png or args.save or args.spawn or args.serve):
        raise RhinoVLAError("--compare needs an output: --png OUT.png and/or one of --save OUT.rrd, --spawn, --serve")
    cmp, rec, url = compare_datasets(
        args.datasets, png=args.png, save=args.save, spawn=args.spawn, serve=args.serve, grpc_port=args.grpc_port
    )
    headers = ["robot", "dataset", "action slots", *[f"#{i}" for i in range(len(cmp.names))]]
    rows = [[n, r, int(m.sum()), *map(int, h)] for n, r, m, h in zip(cmp.names, cmp.roots, cmp.masks, cmp.hamming, strict=True)]
    print("action-mask Hamming distance (slots that differ)")
    print(format_table(headers, [[f"#{i} {row[0]}", *row[1:]] for i, row in enumerate(rows)]))
    code = _outputs(args, args.save, url)
    del rec  # flush and close the recording before returning
    return code


@stops_on_signals
def main(argv: list[str] | None = None) -> int:
    p = _parser()
    add_log_level(p)
    args = p.parse_args(argv)
    setup_logging(args.log_level)
    if not args.compare and not (args.save or args.spawn or args.serve):
        p.error("choose an output: --save OUT.rrd, --spawn or --serve")
    try:
        args.datasets = dataset_dirs(args)
        if not args.datasets:
            p.error("give DATASET_DIR... or --repo-id USER/NAME")
        return _run_compare(args) if args.compare else _run_inspect(args)
    except RhinoVLAError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
