"""Log times in the order the recorder wrote them: the one place a recorder clock that stepped back shows.

    log_times_in_write_order(bag, topics) -> {topic: (n,) int64 log ns, in write order}

rosbags and the mcap library hand a bag's messages over sorted by log time. When the recorder's
clock steps back (an NTP step, a clock reset) and the header stamps step with it, the messages
recorded after the step sort in between the earlier ones, both clocks look monotonic, and frames
from two moments would be aligned as one. The write order is still in the file:
- MCAP: chunks in file order, messages within a chunk by offset (read from the message indexes;
  an unindexed file is read record by record);
- sqlite3 (.db3): the `messages` table's row id;
- ROS 1 (.bag): each index entry's chunk position and offset.
Only indexes and stamps are read, never a message's payload (an unindexed MCAP file excepted).
"""

from __future__ import annotations

import sqlite3
from io import BytesIO
from pathlib import Path

import numpy as np


def log_times_in_write_order(bag: Path, topics: set[str]) -> dict[str, np.ndarray]:
    """Per topic, the log times of its messages in `bag` (a storage file, or a ROS 2 bag directory
    whose files are read in the order its metadata.yaml lists them) as written."""
    got: dict[str, list[int]] = {t: [] for t in topics}
    for f in _files(Path(bag)):
        reader = {".mcap": _mcap, ".db3": _sqlite, ".bag": _ros1}.get(Path(f).suffix)
        if reader is None:
            continue
        for t, times in reader(Path(f), topics).items():
            got[t] += times
    return {t: np.asarray(v, np.int64) for t, v in got.items()}


def _files(bag: Path) -> list[Path]:
    if not bag.is_dir():
        return [bag]
    import yaml

    info = yaml.safe_load((bag / "metadata.yaml").read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
    return [bag / Path(p).name for p in info["relative_file_paths"]]


def _mcap(path: Path, topics: set[str]) -> dict[str, list[int]]:
    from mcap.reader import make_reader
    from mcap.records import MessageIndex
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        if summary is None or not summary.chunk_indexes:
            return _mcap_records(path, topics)
        names = {cid: ch.topic for cid, ch in summary.channels.items() if ch.topic in topics}
        placed: dict[str, list[tuple[int, int, int]]] = {t: [] for t in topics}  # (chunk start, offset, log ns)
        for chunk in summary.chunk_indexes:
            if not any(cid in names for cid in chunk.message_index_offsets) or not chunk.message_index_length:
                continue
            f.seek(chunk.chunk_start_offset + chunk.chunk_length)
            for rec in _records(StreamReader(BytesIO(f.read(chunk.message_index_length)), skip_magic=True)):
                if isinstance(rec, MessageIndex) and rec.channel_id in names:
                    placed[names[rec.channel_id]] += [(chunk.chunk_start_offset, off, ns) for ns, off in rec.records]
    return {t: [ns for *_, ns in sorted(v)] for t, v in placed.items()}


def _records(reader):
    """The records of a slice of an MCAP file (the stream reader ends a slice without a footer with EndOfFile)."""
    from mcap.exceptions import EndOfFile

    try:
        yield from reader.records
    except EndOfFile:
        return


def _mcap_records(path: Path, topics: set[str]) -> dict[str, list[int]]:
    """An MCAP file without a summary: every record in file order."""
    from mcap.reader import NonSeekingReader

    out: dict[str, list[int]] = {t: [] for t in topics}
    with open(path, "rb") as f:
        for _, channel, message in NonSeekingReader(f).iter_messages(topics=sorted(topics)):
            out[channel.topic].append(int(message.log_time))
    return out


def _sqlite(path: Path, topics: set[str]) -> dict[str, list[int]]:
    out: dict[str, list[int]] = {t: [] for t in topics}
    db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
    try:
        rows = db.execute("SELECT topics.name, messages.timestamp FROM messages JOIN topics ON messages.topic_id = topics.id "
                          "ORDER BY messages.id")
        for name, ns in rows:
            if name in out:
                out[name].append(int(ns))
    finally:
        db.close()
    return out


def _ros1(path: Path, topics: set[str]) -> dict[str, list[int]]:
    from rosbags.rosbag1 import Reader

    placed: dict[str, list[tuple[int, int, int]]] = {t: [] for t in topics}
    with Reader(path) as r:
        for c in r.connections:
            if c.topic in placed:
                placed[c.topic] += [(e.chunk_pos, e.offset, e.time) for e in r.indexes[c.id]]
    return {t: [ns for *_, ns in sorted(v)] for t, v in placed.items()}
