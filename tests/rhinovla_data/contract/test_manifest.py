"""The integrity manifest: every file's size and sha256, checked by size (and the meta/ files' bytes)
by default and by every byte in full; refreshed for the files a tool rewrote."""

from __future__ import annotations

import hashlib
import json
import os

import pytest

from rhinovla_data.contract.manifest import MANIFEST, check_manifest, read_manifest, refresh_manifest, write_manifest


@pytest.fixture
def tree(tmp_path):
    """A small dataset-shaped tree: meta/, data/, videos/ files of several sizes, a hidden temp file."""
    root = tmp_path / "ds"
    files = {
        "meta/info.json": b'{"fps": 30}',
        "meta/episodes/chunk-000/file-000.parquet": os.urandom(3000),
        "data/chunk-000/file-000.parquet": os.urandom(5000),
        "data/chunk-000/file-001.parquet": os.urandom(10),
        "videos/observation.images.head_rgb/chunk-000/file-000.mp4": os.urandom((1 << 20) + 17),  # over one read block
    }
    for rel, data in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(data)
    (root / "meta" / ".info.json.abc.tmp").write_bytes(b"left by a killed atomic write")
    (root / "README.md").write_text("a dataset card the Hub adds")
    write_manifest(root)
    return root, files


def test_every_file_is_listed_with_its_size_and_sha256(tree):
    root, files = tree
    doc = json.loads((root / MANIFEST).read_text())
    assert doc["format"] == "rhinovla-manifest/1"
    assert doc["files"] == {rel: {"size": len(b), "sha256": hashlib.sha256(b).hexdigest()} for rel, b in files.items()}
    assert check_manifest(root) == [] and check_manifest(root, full=True) == []


@pytest.mark.parametrize("rel", ["data/chunk-000/file-000.parquet", "videos/observation.images.head_rgb/chunk-000/file-000.mp4",
                                 "meta/episodes/chunk-000/file-000.parquet"])
def test_a_truncated_file_is_named_by_size_in_both_modes(tree, rel):
    root, _ = tree
    path = root / rel
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    for full in (False, True):
        found = check_manifest(root, full=full)
        assert [m.where for m in found] == [rel] and "bytes, the manifest recorded" in found[0].detail


@pytest.mark.parametrize("rel", ["data/chunk-000/file-000.parquet", "data/chunk-000/file-001.parquet",
                                 "videos/observation.images.head_rgb/chunk-000/file-000.mp4", "meta/info.json"])
def test_same_size_edits_are_named_by_hash_in_meta_by_default_and_everywhere_in_full(tree, rel):
    root, _ = tree
    path = root / rel
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    default = [m.where for m in check_manifest(root)]
    assert default == ([rel] if rel.startswith("meta/") else [])
    found = check_manifest(root, full=True)
    assert [m.where for m in found] == [rel] and "sha256" in found[0].detail


def test_missing_added_and_replaced_files_are_named(tree):
    root, files = tree
    (root / "data/chunk-000/file-001.parquet").unlink()
    (root / "data/chunk-000/file-002.parquet").write_bytes(b"extra")
    found = {m.where: m.detail for m in check_manifest(root)}
    assert "missing" in found["data/chunk-000/file-001.parquet"]
    assert "not in the manifest" in found["data/chunk-000/file-002.parquet"]
    assert all(not w.startswith(".") and "/." not in w for w in found)  # hidden temp files are not dataset files
    (root / "notes.txt").write_text("beside the dataset's folders")
    assert "notes.txt" not in {m.where for m in check_manifest(root)}


def test_no_manifest_and_a_broken_one(tree):
    root, _ = tree
    (root / MANIFEST).write_text("{")
    assert [m.where for m in check_manifest(root)] == [MANIFEST]
    (root / MANIFEST).write_text(json.dumps({"format": "rhinovla-manifest/1", "files": {"a": {"size": "1"}}}))
    assert "expected" in check_manifest(root)[0].detail
    (root / MANIFEST).unlink()
    assert check_manifest(root) is None and read_manifest(root) is None
    assert refresh_manifest(root, ["meta"]) is False and not (root / MANIFEST).exists()


def test_refresh_rehashes_only_what_a_tool_rewrote(tree):
    root, _ = tree
    (root / "meta" / "info.json").write_text('{"fps": 15}')  # a tool's own write ...
    (root / "meta" / "norm.json").write_text("{}")  # ... and a file it added
    victim = root / "data/chunk-000/file-000.parquet"
    victim.write_bytes(victim.read_bytes()[:-1])  # an edit elsewhere, before the tool ran
    assert refresh_manifest(root, ["meta/info.json", "meta/norm.json"])
    assert [m.where for m in check_manifest(root, full=True)] == ["data/chunk-000/file-000.parquet"]
    (root / "data/chunk-000/file-001.parquet").unlink()
    assert refresh_manifest(root, ["data"])  # a folder: its entries replaced, gone files dropped
    doc = read_manifest(root)
    assert "data/chunk-000/file-001.parquet" not in doc["files"] and check_manifest(root, full=True) == []


def test_hashes_of_hard_linked_files_are_reused_and_still_right(tree, tmp_path):
    root, files = tree
    out = tmp_path / "merged"
    (out / "videos").mkdir(parents=True)
    src = root / "videos/observation.images.head_rgb/chunk-000/file-000.mp4"
    os.link(src, out / "videos" / "a.mp4")  # what the merge does with a shard's mp4
    (out / "videos" / "b.mp4").write_bytes(src.read_bytes()[:-1] + b"x")  # a copy that differs: must be read
    doc = write_manifest(out, reuse=[root])
    want = hashlib.sha256(files["videos/observation.images.head_rgb/chunk-000/file-000.mp4"]).hexdigest()
    assert doc["files"]["videos/a.mp4"]["sha256"] == want
    assert doc["files"]["videos/b.mp4"]["sha256"] == hashlib.sha256((out / "videos" / "b.mp4").read_bytes()).hexdigest() != want
    assert check_manifest(out, full=True) == []


@pytest.mark.parametrize("rel", ["meta/info.json", "data/chunk-000/file-001.parquet"])
def test_a_file_rewritten_after_the_manifest_with_its_size_is_hashed_again_when_reused(tree, rel):
    """A finished shard renamed into place as the dataset, then a file of it rewritten (the
    sidecar's quarantine count: "2" -> "7"): the recorded hash must not be reused for it."""
    root, files = tree
    new = bytes(reversed(files[rel]))
    tmp = root / (rel + ".new")
    tmp.write_bytes(new)
    os.replace(tmp, root / rel)  # an atomic rewrite, after the manifest
    doc = write_manifest(root, reuse=[root])
    assert doc["files"][rel]["sha256"] == hashlib.sha256(new).hexdigest()
    assert check_manifest(root, full=True) == []
