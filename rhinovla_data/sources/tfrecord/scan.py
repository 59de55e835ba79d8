"""RLDS / TFDS directories on disk: find `features.json` and the shards, frame every shard, read a record back.

`find_rlds(src, split)` accepts a TFDS version directory (`features.json` +
`<name>-<split>.tfrecord-NNNNN-of-MMMMM` shards), the dataset directory above one version, or a
single shard. `scan_shard` frames one shard checking both CRCs of every record: the first damaged
record and every record after it are quarantined with the damage as reason (TFRecord has no
resync marker, and a shard that is damaged once is not trusted after the damage). `read_record`
reads one scanned record back, checking it again.
"""

from __future__ import annotations

import functools
import os
import re
import stat
import struct
from dataclasses import dataclass
from pathlib import Path

from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.sources.tfrecord.crc import masked_crc32c
from rhinovla_data.sources.tfrecord.records import TFRecordError, oversized
from rhinovla_data.sources.tfrecord.rlds import load_features_json

_SHARD_RE = re.compile(r"\.tfrecord(-\d+-of-\d+)?$")
_HEADER = struct.Struct("<QI")
_FOOTER = struct.Struct("<I")


@dataclass(frozen=True)
class RecordRef:
    """One episode: record `record` of shard `shard`, starting at byte `offset`."""

    shard: str
    record: int
    offset: int

    @property
    def source_id(self) -> str:
        return f"{Path(self.shard).name}/episode_{self.record:06d}"


@dataclass(frozen=True)
class RldsSource:
    features: str | None  # features.json path (None: parse without it)
    shards: tuple[str, ...]


def _kind(p: Path) -> str:
    """'fifo', 'socket', 'device', ... for a path that is neither a regular file nor a directory."""
    m = p.stat().st_mode
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device")):
        if test(m):
            return name
    return "not a regular file"


def find_rlds(src: str | Path, split: str | None = None) -> RldsSource:
    """The features.json and shards of SRC (version dir, dataset dir with one version, or one shard).

    Nothing that is not a regular file is ever opened (a FIFO would block the reader): SRC or its
    features.json being one is refused; a shard-named entry that is one is listed as a shard and
    quarantined by `scan_shard` with its kind.
    """
    p = Path(src)
    if p.exists() and not p.is_file() and not p.is_dir():
        raise RhinoVLAError(f"{p}: {_kind(p)}, not a shard or a directory (rule: sources are regular files)")
    if p.is_file():
        feats = p.parent / "features.json"
        _regular_or_absent(feats)
        return RldsSource(str(feats) if feats.is_file() else None, (str(p),))
    _regular_or_absent(p / "features.json")
    if not (p / "features.json").is_file():
        versions = sorted(c for c in p.iterdir() if c.is_dir() and (c / "features.json").exists())
        if len(versions) != 1:
            what = f"{len(versions)} version directories ({', '.join(v.name for v in versions)})" if versions else "no features.json"
            raise RhinoVLAError(f"{p}: not a TFDS version directory ({what}); give e.g. .../bridge_dataset/1.0.0 or one shard")
        p = versions[0]
        _regular_or_absent(p / "features.json")
    shards = sorted(str(c) for c in p.iterdir() if not c.is_dir() and _SHARD_RE.search(c.name))
    if split:
        shards = [s for s in shards if f"-{split}.tfrecord" in Path(s).name]
    if not shards:
        raise RhinoVLAError(f"{p}: no *.tfrecord-* shards{f' of split {split!r}' if split else ''}")
    return RldsSource(str(p / "features.json"), tuple(shards))


def _regular_or_absent(path: Path) -> None:
    if path.exists() and not path.is_file():
        raise RhinoVLAError(f"{path}: {_kind(path) if not path.is_dir() else 'a directory'}, not a features.json file (rule: sources are regular files)")


def scan_shard(path: str | Path) -> tuple[list[RecordRef], list[EpisodeError]]:
    """Frame one shard, checking both CRCs of every record.

    Returns (good records, quarantined): the first damaged record and every record after it are
    quarantined with the damage as reason; when the framing itself is broken (length CRC,
    truncation) the unreadable rest of the shard is one quarantine entry. An empty (0-byte) shard,
    or one that is not a regular file, is one quarantine entry `<shard>/*` naming it.
    """
    path = str(path)
    refs: list[RecordRef] = []
    errors: list[EpisodeError] = []
    damage: TFRecordError | None = None
    name = Path(path).name
    if not Path(path).is_file():  # stat only: a FIFO is never opened (it would block)
        return [], [EpisodeError(f"{name}/*", [f"{path}: {_kind(Path(path))}, not a shard: not read (rule: shards are regular files)"], file=path)]
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size == 0:
            errors.append(EpisodeError(f"{name}/*", [f"{path}: empty shard (0 bytes): its episodes are missing (rule: a TFRecord shard "
                                                      "holds at least one record; re-copy or re-download it)"], file=path))
            return refs, errors
        record = offset = 0
        while True:
            header = f.read(_HEADER.size)
            if not header:
                break
            problem = None
            if len(header) < _HEADER.size:
                problem = f"truncated file: record header needs {_HEADER.size} bytes, only {len(header)} left"
            else:
                length, len_crc = _HEADER.unpack(header)
                if masked_crc32c(header[:8]) != len_crc:
                    problem = f"length CRC mismatch (stored 0x{len_crc:08x}, computed over length field {length})"
            if problem is None:
                problem = oversized(length, size - offset - _HEADER.size)
            if problem is None:
                body = f.read(length + _FOOTER.size)
                if len(body) < length + _FOOTER.size:
                    problem = f"truncated file: record of {length} data bytes needs {length + 4} bytes after its header, only {len(body)} left"
            sid = RecordRef(path, record, offset).source_id
            if problem is not None:  # framing lost: nothing after this point can be located
                err = TFRecordError(problem, path=path, record=record, offset=offset)
                if damage is None:
                    errors.append(EpisodeError(f"{sid}+", [f"{err} (this and any later records of the shard are unreadable)"], file=path))
                else:
                    errors.append(EpisodeError(f"{sid}+", [f"after damaged record {damage.record}: {err}"], file=path))
                break
            if damage is None:
                (stored,) = _FOOTER.unpack_from(body, length)
                actual = masked_crc32c(body[:length])
                if actual != stored:
                    damage = TFRecordError(
                        f"data CRC mismatch: expected 0x{stored:08x} (stored), actual 0x{actual:08x} (computed over {length} data bytes)",
                        path=path, record=record, offset=offset,
                    )
                    errors.append(EpisodeError(sid, [str(damage)], file=path))
                else:
                    refs.append(RecordRef(path, record, offset))
            else:
                errors.append(
                    EpisodeError(sid, [f"follows damaged record {damage.record} of this shard ({damage.detail}): the rest of the shard is quarantined"], file=path)
                )
            record += 1
            offset += _HEADER.size + length + _FOOTER.size
    return refs, errors


def discover_rlds(source: RldsSource) -> tuple[list[RecordRef], list[EpisodeError]]:
    refs: list[RecordRef] = []
    errors: list[EpisodeError] = []
    for shard in source.shards:
        try:
            r, e = scan_shard(shard)
        except OSError as err:
            errors.append(EpisodeError(f"{Path(shard).name}/*", [f"unreadable shard ({err})"], file=shard))
            continue
        refs += r
        errors += e
    return refs, errors



@functools.lru_cache(maxsize=8)
def features_of(path: str | None) -> dict | None:
    """The parsed features.json at `path` (cached per process), None without one."""
    return load_features_json(path) if path else None


def read_record(ref: RecordRef) -> bytes:
    """The data bytes of one scanned record, both CRCs checked again (the file may have changed since)."""
    with open(ref.shard, "rb") as f:
        f.seek(ref.offset)
        header = f.read(_HEADER.size)
        if len(header) < _HEADER.size:
            raise TFRecordError("truncated file (changed since it was scanned?)", path=ref.shard, record=ref.record, offset=ref.offset)
        length, len_crc = _HEADER.unpack(header)
        too_big = oversized(length, os.fstat(f.fileno()).st_size - ref.offset - _HEADER.size)
        if masked_crc32c(header[:8]) != len_crc or too_big:
            raise TFRecordError(f"{too_big or 'length CRC mismatch'} (the file changed since it was scanned?)", path=ref.shard, record=ref.record, offset=ref.offset)
        body = f.read(length + _FOOTER.size)
    if masked_crc32c(header[:8]) != len_crc or len(body) < length + 4 or masked_crc32c(body[:length]) != _FOOTER.unpack_from(body, length)[0]:
        raise TFRecordError("CRC mismatch or truncation (the file changed since it was scanned?)", path=ref.shard, record=ref.record, offset=ref.offset)
    return body[:length]
