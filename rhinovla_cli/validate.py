"""`rhinovla-validate DATASET_DIR ...`: check converted datasets against the slot contract."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rhinovla_cli.common import add_log_level, add_repo_id, dataset_dirs, setup_logging, stops_on_signals
from rhinovla_cli.table import format_table

EPILOG = """examples:
  rhinovla-validate out/agibot_demo
  rhinovla-validate out/a out/b --no-decode
  rhinovla-validate out/agibot_demo --full     # decode every frame of every video, hash every file
  rhinovla-validate --repo-id rhinovla/g1      # $HF_LEROBOT_HOME/rhinovla/g1, as rhinovla-convert --repo-id wrote it

Besides the slot contract it checks the files against meta/rhinovla_manifest.json (written at
conversion: sizes and the meta/ files' bytes; --full every byte) and, with or without it, that
every file agrees with the others (frame order, dtypes, tasks, sub-tasks, video streams vs
info.json, image statistics); README.md, section Validation, lists the rules.

Exit status 0 only when every dataset satisfies every rule; 1 on any violation; 2 when a
DATASET_DIR does not exist (usage)."""


@stops_on_signals
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="rhinovla-validate", description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("datasets", nargs="*", metavar="DATASET_DIR")
    add_repo_id(p)
    p.add_argument("--no-decode", action="store_true", help="skip decoding the first/last frame of each episode (and lerobot's sample)")
    p.add_argument("--full", action="store_true", help="decode EVERY frame of every video and check each episode frame is at its "
                   "timestamp and size and each episode's pixels against its image statistics (catches a corrupt frame mid-GOP, "
                   "replaced pictures), and hash every file against the manifest; costs a full decode, reported in seconds per 1000 frames")
    add_log_level(p)
    args = p.parse_args(argv)
    setup_logging(args.log_level)
    from rhinovla_data.check.validate import validate_dataset  # pyarrow: imported after parsing, so --help stays fast
    from rhinovla_data.contract.errors import RhinoVLAError

    try:
        args.datasets = dataset_dirs(args)
    except RhinoVLAError as err:
        p.error(str(err))
    if not args.datasets:
        p.error("give DATASET_DIR... or --repo-id USER/NAME")
    missing = [d for d in args.datasets if not Path(d).is_dir()]
    if missing:  # a usage error, like the other commands: nothing to validate
        for d in missing:
            print(f"error: {d}: no such directory", file=sys.stderr)
        return 2
    rows, ok = [], True
    for d in args.datasets:
        report = validate_dataset(d, decode_frames=not args.no_decode, full=args.full, progress=sys.stderr.isatty())
        print(report.format())
        ok &= report.ok
        rows.append([d, report.episodes, report.frames, len(report.violations), "VALID" if report.ok else "INVALID"])
    print(format_table(["dataset", "episodes", "frames", "violations", "result"], rows))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
