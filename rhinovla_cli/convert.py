"""`rhinovla-convert FAMILY ...`: convert raw robot data into the LeRobot v3.0 slot contract."""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import time
from pathlib import Path

from converters.registry import CONVERTERS, Converter, load_converters
from rhinovla_cli.common import LOG_LEVELS, add_log_level, setup_logging, stops_on_signals
from rhinovla_cli.table import format_table
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.mapping import get_robot_mapping, robot_mappings
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.contract.scratch import scratch_dir
from rhinovla_data.tools.hub import check_repo_id, default_root, push_to_hub
from rhinovla_data.write.output import check_output
from rhinovla_data.write.shards import EXECUTORS, RunOptions
from rhinovla_data.write.summary import WriteSummary, describe_checks
from rhinovla_data.write.workers import prestart

EPILOG = """examples:
  rhinovla-convert agibot --demo --out out/agibot_demo
  rhinovla-convert agibot /data/agibot_world_beta --out out/g1 --tasks 327 351
  rhinovla-convert agibot /data/agibot_world_beta --out out/g1_dex --robot agibot_g1_dexhand --overwrite
  rhinovla-convert agibot /data/agibot_world_beta --out out/g1 --workers 2      # killed? add --resume
  rhinovla-convert agibot /data/agibot_world_beta --out out/g1 --executor ray    # RAY_ADDRESS or local Ray
  rhinovla-convert --list

Bad episodes are quarantined (OUT_DIR/meta/quarantine.json) and the rest convert. Exit status
is 0 when at least one episode was written and the output validates (with --strict: and nothing
was quarantined)."""


def _slot_ranges(indices: list[int]) -> str:
    if not indices:
        return "-"
    out, start, prev = [], indices[0], indices[0]
    for i in indices[1:] + [None]:
        if i is not None and i == prev + 1:
            prev = i
            continue
        out.append(f"D{start}" if start == prev else f"D{start}-D{prev}")
        if i is not None:
            start = prev = i
    return ",".join(out)


def run_options(args: argparse.Namespace) -> RunOptions:
    """The options every subcommand adds (see build_parser)."""
    return RunOptions(
        overwrite=args.overwrite,
        progress=not args.quiet,
        workers=args.workers,
        executor=args.executor,
        resume=args.resume,
        shard_size=args.shard_size,
        reencode=args.reencode,
        writer=args.writer,
        views=tuple(v.strip() for v in args.views.split(",") if v.strip()) if args.views else None,
    )


def run(conv: Converter, args: argparse.Namespace) -> int:
    """One family's conversion from the command line: source or --demo, convert, report, validate."""
    if conv.answer is not None and (code := conv.answer(args)) is not None:
        return code  # e.g. `lerobot --draft-mapping`: answered without converting
    options = run_options(args)
    if options.workers > 1 and options.executor == "local":
        prestart([conv.convert.__module__])  # the workers' imports run while this process discovers the input
    inv = conv.from_args(args)  # schema errors stop here, before anything is generated or written
    if options.views and inv.robot:
        get_robot_mapping(inv.robot).select_views(list(options.views))  # an unknown view stops here too
    with contextlib.ExitStack() as stack:  # the generated --demo input is removed with the run (a killed run's: by the next one)
        if args.demo:
            if inv.src:
                raise RhinoVLAError(f"--demo generates its own input; do not pass {conv.src_help.split(' ')[0]} with it")
            tmp = stack.enter_context(scratch_dir(f"{conv.name}-demo"))
            inv = conv.demo(tmp, inv, args.demo if isinstance(args.demo, str) else None)
            print(f"demo: generated {inv.label}")
        elif not inv.src:
            raise RhinoVLAError(f"give {conv.src_help} or --demo")
        check_output(out_dir(args), inv.src, overwrite=args.overwrite)
        summary = conv.convert(inv.src, out_dir(args), inv.robot, options, **inv.params)
    table = conv.report(summary, inv) if conv.report else None
    if table:
        print(format_table(*table))
    code = finish_conversion(summary, args)
    if code == 0 and args.push_to_hub:
        push_to_hub(summary.out_dir, args.repo_id)
        print(f"pushed {summary.out_dir} to the Hugging Face Hub as {args.repo_id}")
    return code


def out_dir(args: argparse.Namespace) -> Path:
    """--out, else lerobot's default root of --repo-id ($HF_LEROBOT_HOME/REPO_ID)."""
    if args.repo_id:
        check_repo_id(args.repo_id)
    if args.push_to_hub and not args.repo_id:
        raise RhinoVLAError("--push-to-hub needs --repo-id USER/NAME (the Hub dataset to create or update)")
    if args.out:
        return Path(args.out)
    if not args.repo_id:
        raise RhinoVLAError("give --out OUT_DIR, or --repo-id USER/NAME to write to $HF_LEROBOT_HOME/USER/NAME")
    return default_root(args.repo_id)


def finish_conversion(summary: WriteSummary, args: argparse.Namespace) -> int:
    """Print the summary table (and quarantine list), validate the output; returns the exit code."""
    for q in summary.quarantined:
        print(f"quarantined {q.episode}: " + "; ".join(q.reasons), file=sys.stderr if summary.episodes == 0 else sys.stdout)
    for line in describe_checks(summary.checks):
        print(f"check: {line}")
    valid, validation = "skipped", None
    if summary.validation is not None:  # the gate that let it replace the old dataset already validated it
        valid = "VALID"
    elif summary.episodes and not args.no_validate:
        validation, report = _timed_validation(summary.out_dir)
        valid = "VALID" if report.ok else "INVALID"
        if not report.ok:
            print(report.format())
    rate = summary.episodes / summary.seconds if summary.seconds else 0.0
    print(
        format_table(
            ["robot", "out", "episodes", "frames", "quarantined", "warnings", "state slots", "action slots", "seconds", "episodes/s", "validate"],
            [[
                summary.robot,
                summary.out_dir,
                summary.episodes,
                summary.frames,
                len(summary.quarantined),
                summary.warnings,
                _slot_ranges(summary.active_state_slots),
                _slot_ranges(summary.active_action_slots),
                f"{summary.seconds:.1f}",
                f"{rate:.2f}",
                valid,
            ]],
        )
    )
    if validation is not None:
        print(validation)
    if summary.episodes == 0:
        where = f" (also written to {summary.quarantine_file}; {summary.out_dir} was not created)" if summary.quarantine_file else ""
        print(f"error: no episode was converted; see the quarantine list above{where}", file=sys.stderr)
        return 1
    if valid == "INVALID" or (args.strict and summary.quarantined):
        return 1
    return 0


def _timed_validation(out: str):
    """Validate the output; returns (what the seconds were spent on, the report). `seconds` in the
    summary is the conversion alone: it imports none of lerobot, torch, transformers or datasets.
    Validation reads the dataset once through lerobot's LeRobotDataset, which imports them all; that
    import is timed apart here."""
    import sys
    import time

    t0 = time.perf_counter()
    imported = 0.0
    if "lerobot.datasets.lerobot_dataset" not in sys.modules:
        import lerobot.datasets.lerobot_dataset  # noqa: F401  (what the LeRobotDataset check imports)

        imported = time.perf_counter() - t0
    from rhinovla_data.check.validate import validate_dataset

    report = validate_dataset(out)
    total = time.perf_counter() - t0
    note = f" ({imported:.1f} s of it importing lerobot, torch, transformers and datasets for its LeRobotDataset check)" if imported else ""
    return f"validation: {total:.1f} s{note}; the summary's seconds are the conversion's alone", report


def _list() -> int:
    rows = []
    robots = robot_mappings()
    for conv in CONVERTERS.values():
        if not conv.robots or conv.user_mapping:  # the robot is described by the user's own mapping file
            rows.append([conv.name, f"({conv.user_mapping or '--mapping FILE.yaml'})", "-", "-", "-", "-", conv.help])
        for r in conv.robots:
            m = robots[r]
            rows.append([conv.name, r, m.instance_id, len(m.declared_slots("state")), len(m.declared_slots("action")), len(m.views), conv.help])
    print(format_table(["family", "robot", "instance_id", "state slots", "action slots", "views", "source"], rows))
    print(f"slot schema version {slot_space().version}: 72 slots, D61-D71 reserved")
    return 0


def build_parser() -> argparse.ArgumentParser:
    load_converters()
    p = argparse.ArgumentParser(
        prog="rhinovla-convert", description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--list", action="store_true", help="list the registered converter families and robots")
    add_log_level(p)
    sub = p.add_subparsers(dest="family", metavar="FAMILY")
    for conv in CONVERTERS.values():
        epilog = f"{conv.examples.strip()}\n\n{EPILOG.split(chr(10) * 2)[-1]}" if conv.examples else EPILOG  # its examples + the exit rules
        sp = sub.add_parser(
            conv.name, help=conv.help, description=conv.help, epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter
        )
        conv.add_arguments(sp)
        sp.add_argument("--out", metavar="OUT_DIR", help="output dataset directory (must not exist unless --overwrite); default $HF_LEROBOT_HOME/REPO_ID")
        sp.add_argument("--repo-id", metavar="USER/NAME", help="the dataset's name, as lerobot names datasets (sets the default --out)")
        sp.add_argument("--push-to-hub", action="store_true", help="after a successful conversion, upload with lerobot's own push_to_hub (needs network and a token)")
        sp.add_argument("--overwrite", action="store_true", help="replace an existing OUT_DIR, only once the new output is complete and validates (else it is kept as OUT_DIR.rejected and OUT_DIR stays)")
        sp.add_argument("--strict", action="store_true", help="exit non-zero if any episode was quarantined")
        sp.add_argument("--no-validate", action="store_true", help="skip validating the output at the end (an output that replaces an existing OUT_DIR is always validated first)")
        sp.add_argument("--quiet", action="store_true", help="no progress bar")
        sp.add_argument("--workers", type=int, default=1, metavar="N", help="worker processes, each writing its own shard (default 1)")
        sp.add_argument("--executor", choices=EXECUTORS, default="local", help="run shards on a local process pool or on Ray (RAY_ADDRESS, else local Ray)")
        sp.add_argument("--resume", action="store_true", help="finish an interrupted run of the same command (finished shards are kept)")
        sp.add_argument("--shard-size", type=int, default=None, metavar="EPISODES", help="episodes per shard, the unit of --resume (default 16 with one worker, else about 4 shards per worker)")
        sp.add_argument("--log-level", choices=LOG_LEVELS, default=argparse.SUPPRESS, help="as before the family (default warning)")
        sp.add_argument("--reencode", action="store_true", help="decode and re-encode every video instead of stream-copying source mp4s")
        sp.add_argument("--writer", choices=("file", "lerobot"), default="file", help="file: every dataset file written once (default); lerobot: episode by episode through LeRobotDataset.save_episode (for comparison)")
        sp.add_argument(
            "--views", metavar="V,V", help="convert only these views of the robot mapping: {role}_{modality} (e.g. head_rgb,left_wrist_rgb), "
            "feature key or camera name; default all (an optional view in no episode is left out)",
        )
    return p


@stops_on_signals
def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.list:  # before setup_logging: --list needs no media library (av)
        return _list()
    setup_logging(args.log_level)
    if not args.family:
        parser.print_help()
        return 2
    t0 = time.perf_counter()
    # SIGTERM (kill, a scheduler's timeout) unwinds like Ctrl-C (workers stop, temp trees are removed), within a grace: @stops_on_signals
    try:
        return run(CONVERTERS[args.family], args)
    except (RhinoVLAError, KeyError) as err:
        print(f"error: {err.args[0] if isinstance(err, KeyError) else err}", file=sys.stderr)
        return 2
    finally:
        logging.getLogger(__name__).debug("took %.1fs", time.perf_counter() - t0)


if __name__ == "__main__":
    sys.exit(main())
