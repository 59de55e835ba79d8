"""The integrity manifest of a finished dataset (or shard): the size and sha256 of every file.

    meta/rhinovla_manifest.json   {"format": "rhinovla-manifest/1",
                                   "files": {"data/chunk-000/file-000.parquet": {"size": 26849, "sha256": "..."}, ...}}

Every file of the dataset is listed (the files below meta/, data/ and videos/, what lerobot and
our readers read; paths relative to the root, "/"-separated), except the manifest itself and
hidden names (temp files of atomic writes). Files beside them (a README.md dataset card the Hub
adds, `.cache/`) are not the dataset's and are neither listed nor flagged. It is written LAST by
whatever finishes a dataset (`write_manifest`: the conversion's writer and merge, `rhinovla-stats
--rebuild`), atomically, so a file changed after it (an edit, a truncation after kill -9, another
episode's mp4 copied over one) no longer matches. Tools that rewrite some files of a finished
dataset (`rhinovla-stats` recompute, `--migrate`, `--export-reference`) re-hash what they wrote
(`refresh_manifest`). lerobot's edit tools write a new dataset without it: a dataset without a
manifest is checked by the validator's other rules only (it says so in a note).

`check_manifest(root, full=False)` compares sizes of every file and the bytes of the meta/ files
(small; what every rule reads first); `full=True` hashes every byte. Hashing runs on a few threads
(hashlib releases the GIL on large buffers), each through one reused buffer: memory is flat in file size.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rhinovla_data.contract.atomic import write_json_atomic

MANIFEST = "meta/rhinovla_manifest.json"
MANIFEST_FORMAT = "rhinovla-manifest/1"
HASH_THREADS = max(1, min(4, os.cpu_count() or 1))
THREADED_BYTES = 16 << 20  # below this many bytes to read, files are hashed on the calling thread
SCOPE = ("meta", "data", "videos")  # the folders of a dataset's files


@dataclass(frozen=True)
class Mismatch:
    """One file that does not match the manifest: `where` is its path relative to the root."""

    where: str
    detail: str

    def __str__(self) -> str:
        return f"{self.where}: {self.detail}"


def file_sha256(path: Path) -> str:
    """sha256 of a file, read into one reused buffer (hashlib.file_digest: no allocation per block)."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def dataset_files(root: str | Path, under: Iterable[str] = SCOPE) -> Iterator[str]:
    """Relative paths of the files a manifest lists, below each of `under` (files or folders)."""
    root = Path(root)
    for part in under:
        base = root / part
        if base.is_file():
            rel = base.relative_to(root).as_posix()
            if _listed(rel):
                yield rel
            continue
        for dirpath, dirnames, filenames in os.walk(base):
            dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
            for name in sorted(filenames):
                rel = (Path(dirpath) / name).relative_to(root).as_posix()
                if _listed(rel):
                    yield rel


def _listed(rel: str) -> bool:
    parts = rel.split("/")
    return rel != MANIFEST and parts[0] in SCOPE and not any(p.startswith(".") for p in parts)


def _identity(path: Path) -> tuple[int, int, int, int]:
    """What says two names hold the same bytes without reading them: device, inode, size, mtime."""
    st = path.stat()
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns


def _known_hashes(roots: Iterable[str | Path]) -> dict[tuple[int, int, int, int], str]:
    """sha256 of the files of other manifests, keyed by file identity: a file hard-linked or renamed
    from one of them (a shard's mp4 placed into the merged output) is not read again."""
    known = {}
    for r in roots:
        doc = read_manifest(r)
        if doc is None:
            continue
        sealed = (Path(r) / MANIFEST).stat().st_mtime_ns  # written last: a file changed since is newer (a rewrite of the same size)
        for rel, entry in doc.get("files", {}).items():
            try:
                ident = _identity(Path(r) / rel)
            except OSError:
                continue
            if ident[2] == entry.get("size") and ident[3] < sealed:
                known[ident] = entry["sha256"]
    return known


def _entries(root: Path, rels: list[str], known: dict | None = None) -> dict[str, dict[str, Any]]:
    known = known or {}
    idents = {rel: _identity(root / rel) for rel in rels}

    def one(rel: str) -> tuple[str, dict[str, Any]]:
        ident = idents[rel]
        digest = known.get(ident) or file_sha256(root / rel)
        return rel, {"size": ident[2], "sha256": digest}

    unread = sum(ident[2] for ident in idents.values() if ident not in known)
    if unread < THREADED_BYTES:  # a few MB hash in milliseconds: starting the threads would cost more
        return dict(map(one, rels))
    with ThreadPoolExecutor(HASH_THREADS) as pool:
        return dict(pool.map(one, rels))


def write_manifest(root: str | Path, *, reuse: Iterable[str | Path] = (), hashed: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """Hash every file of the dataset at `root` and write the manifest (atomically); call it last.

    reuse: datasets (with manifests) whose files may have been hard-linked or renamed into this
    one; their recorded hashes are taken for files of the same identity instead of reading them.
    hashed: entries already computed for this root (`hash_files` run as jobs on other workers)."""
    root = Path(root)
    hashed = hashed or {}
    rels = [r for r in dataset_files(root) if r not in hashed]
    doc = {"format": MANIFEST_FORMAT, "files": dict(sorted({**hashed, **_entries(root, rels, _known_hashes(reuse))}.items()))}
    (root / MANIFEST).parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(root / MANIFEST, doc)
    return doc


def unhashed_files(root: str | Path, reuse: Iterable[str | Path] = ()) -> list[str]:
    """The files of `root` that `write_manifest(root, reuse=reuse)` would have to read."""
    root, known = Path(root), _known_hashes(reuse)
    return [rel for rel in dataset_files(root) if _identity(root / rel) not in known]


def hash_files(root: str | Path, rels: list[str]) -> dict[str, dict[str, Any]]:
    """Manifest entries of some files of `root` (a job of a parallel finish; see write_manifest)."""
    return _entries(Path(root), rels)


def refresh_manifest(root: str | Path, changed: Iterable[str]) -> bool:
    """Re-hash the files under `changed` (relative files or folders) after a tool rewrote them:
    entries there are replaced, added or (for files now gone) removed; the rest are kept as
    recorded, so an earlier tampering elsewhere stays visible. False when the dataset has no
    manifest (nothing to keep current; `rhinovla-stats --rebuild` writes one)."""
    root = Path(root)
    doc = read_manifest(root)
    if doc is None:
        return False
    changed = [c.strip("/") for c in changed]
    files = {rel: e for rel, e in doc.get("files", {}).items()
             if not any(rel == c or rel.startswith(c + "/") for c in changed if c)}
    files.update(_entries(root, sorted(set(dataset_files(root, changed)))))
    write_json_atomic(root / MANIFEST, {"format": MANIFEST_FORMAT, "files": dict(sorted(files.items()))})
    return True


def read_manifest(root: str | Path) -> dict[str, Any] | None:
    """The parsed manifest, None when there is none; ValueError when it is not a manifest."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{MANIFEST}: not valid JSON ({err})") from err
    if not isinstance(doc, dict) or doc.get("format") != MANIFEST_FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f"{MANIFEST}: format {got!r}, expected {MANIFEST_FORMAT!r}")
    files = doc.get("files")
    if not isinstance(files, dict) or not all(
        isinstance(e, dict) and type(e.get("size")) is int and isinstance(e.get("sha256"), str) for e in files.values()
    ):
        raise ValueError(f'{MANIFEST}: expected {{"files": {{path: {{"size": int, "sha256": str}}}}}}')
    return doc


def check_manifest(root: str | Path, *, full: bool = False) -> list[Mismatch] | None:
    """Every file against the manifest: present, of the recorded size, and (the meta/ files, or
    every file with `full`) of the recorded sha256; files the manifest does not list are named
    too. None when the dataset has no manifest."""
    root = Path(root)
    try:
        doc = read_manifest(root)
    except ValueError as err:
        return [Mismatch(MANIFEST, str(err))]
    if doc is None:
        return None
    out: list[Mismatch] = []
    files = doc["files"]
    to_hash = []
    for rel, entry in files.items():
        path = root / rel
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            out.append(Mismatch(rel, "missing (the manifest lists it)"))
            continue
        except OSError as err:
            out.append(Mismatch(rel, f"unreadable ({err.strerror})"))
            continue
        if size != entry["size"]:
            out.append(Mismatch(rel, f"{size} bytes, the manifest recorded {entry['size']} (truncated, replaced or edited)"))
        elif full or rel.startswith("meta/"):
            to_hash.append(rel)
    with ThreadPoolExecutor(HASH_THREADS) as pool:
        for rel, digest in zip(to_hash, pool.map(lambda r: _digest_or_error(root / r), to_hash), strict=True):
            if digest.startswith("unreadable"):
                out.append(Mismatch(rel, digest))
            elif digest != files[rel]["sha256"]:
                out.append(Mismatch(rel, f"sha256 {digest[:12]}..., the manifest recorded {files[rel]['sha256'][:12]}... (edited or replaced)"))
    for rel in dataset_files(root):
        if rel not in files:
            out.append(Mismatch(rel, "not in the manifest (added after the dataset was written)"))
    return out


def _digest_or_error(path: Path) -> str:
    try:
        return file_sha256(path)
    except OSError as err:
        return f"unreadable ({err.strerror})"
