"""Archives whose headers alone are the bomb (issue 29 section 4: a tar of 2.5 M empty directory members).

Members of the class, each refused by name before anything is extracted and without reading past
the cap: too many members (empty directories, empty files, files that are not dataset files), a
member name longer than PATH_MAX (a GNU long-name header), a pax header of megabytes, a path
nested deeper than a dataset can be. The member cap is lowered here so the archives stay small;
one archive is built at the real cap too (its headers compress to a few kB). Dataset inside: the
Unitree v2.1 fixture of converters/fixtures/lerobot.py.
"""

from __future__ import annotations

import io
import tarfile

import pytest

import rhinovla_data.sources.lerobot as lerobot_source
from rhinovla_data.sources.lerobot import MAX_DEPTH, MAX_MEMBERS, LeRobotSourceError, safe_extract


def _tar(path, members, fmt=tarfile.GNU_FORMAT, dataset=None):
    with tarfile.open(path, "w:gz", format=fmt, compresslevel=1) as tar:
        if dataset is not None:
            tar.add(dataset, arcname="ds")
        for name, kind in members:
            info = tarfile.TarInfo(name)
            if kind == "dir":
                info.type = tarfile.DIRTYPE
                tar.addfile(info)
            else:
                info.size = 0
                tar.addfile(info, io.BytesIO(b""))
    return path


def _dataset(tmp_path):
    from converters.fixtures import lerobot as fx

    return fx.write_unitree_dataset(tmp_path / "src", [fx.unitree_episode(0)])


@pytest.mark.parametrize("kind, name", [("dir", "ds/d{i}"), ("file", "ds/empty{i}.parquet"), ("file", "ds/notes/n{i}.txt")])
def test_more_members_than_the_cap_are_refused_at_the_cap(tmp_path, monkeypatch, kind, name):
    monkeypatch.setattr(lerobot_source, "MAX_MEMBERS", 200)
    archive = _tar(tmp_path / "bomb.tar.gz", [(name.format(i=i), kind) for i in range(5000)], dataset=_dataset(tmp_path))
    read = []
    real = tarfile.TarFile.next

    def counting(self):
        m = real(self)
        read.append(m)
        return m

    monkeypatch.setattr(tarfile.TarFile, "next", counting)
    (tmp_path / "x").mkdir()
    with pytest.raises(LeRobotSourceError, match=r"bomb.tar.gz: more than 200 members \(rule: no archive bombs"):
        safe_extract(archive, tmp_path / "x")
    assert len(read) <= 202  # headers are read one at a time and the reading stops at the cap
    assert list((tmp_path / "x").iterdir()) == []


@pytest.mark.slow  # ~100,000 headers written and read in Python
def test_the_real_cap_stops_a_header_count_bomb(tmp_path):
    archive = _tar(tmp_path / "bomb.tar.gz", [(f"d/{i}", "dir") for i in range(MAX_MEMBERS + 10)])
    (tmp_path / "x").mkdir()
    with pytest.raises(LeRobotSourceError, match=f"more than {MAX_MEMBERS:,} members"):
        safe_extract(archive, tmp_path / "x")


@pytest.mark.parametrize("length", [5000, 100_000])
def test_a_member_name_longer_than_path_max_is_not_read(tmp_path, length):
    archive = _tar(tmp_path / "long.tar.gz", [("ds/" + "n" * length + ".parquet", "file")])
    (tmp_path / "x").mkdir()
    with pytest.raises(LeRobotSourceError, match=r"a member name of [\d,]+ bytes \(cap 4096"):
        safe_extract(archive, tmp_path / "x")


def test_a_pax_header_of_megabytes_is_not_read(tmp_path):
    archive = tmp_path / "pax.tar.gz"
    with tarfile.open(archive, "w:gz", format=tarfile.PAX_FORMAT) as tar:
        info = tarfile.TarInfo("ds/meta/info.json")
        info.pax_headers = {"comment": "x" * (2 << 20)}
        tar.addfile(info, io.BytesIO(b""))
    (tmp_path / "x").mkdir()
    with pytest.raises(LeRobotSourceError, match=r"a pax header of [\d,]+ bytes \(cap 1,048,576"):
        safe_extract(archive, tmp_path / "x")


@pytest.mark.parametrize("depth", [MAX_DEPTH + 1, 500])
def test_a_path_deeper_than_a_dataset_can_be_is_refused(tmp_path, depth):
    archive = _tar(tmp_path / "deep.tar.gz", [("/".join(["d"] * depth), "dir")])
    (tmp_path / "x").mkdir()
    with pytest.raises(LeRobotSourceError, match=rf"is {depth} directories deep \(cap {MAX_DEPTH}"):
        safe_extract(archive, tmp_path / "x")


def test_a_real_dataset_archive_still_extracts(tmp_path):
    from converters.fixtures.lerobot import pack_tar_gz
    from rhinovla_data.sources.lerobot import LeRobotSource

    archive = pack_tar_gz(_dataset(tmp_path), tmp_path / "ds.tar.gz")
    with LeRobotSource(archive) as src:
        assert len(src.episodes) == 1
