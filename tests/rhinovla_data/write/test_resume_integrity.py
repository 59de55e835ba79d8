"""--resume keeps a finished shard only when its files match the manifest it was finished with
(issue 29 sections 2-3): a parquet truncated after a crash, an mp4 replaced by another episode's,
an edited sidecar, a missing manifest: the shard is named in a warning and converted again, and
the output is the one an uninterrupted run gives."""

from __future__ import annotations

import logging
import shutil

import av
import numpy as np
import pytest

from converters.agibot import convert
from converters.fixtures.agibot import small_episode, write_raw_tree
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.contract.files import read_vector_columns
from rhinovla_data.contract.manifest import MANIFEST
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.write import shards as shards_module
from rhinovla_data.write.shards import RunOptions

EPISODES = [small_episode(7300 + i, n_frames=8 + 2 * i) for i in range(3)]
COLS = ["observation.state", "mask.state", "action", "mask.action"]
OPTIONS = dict(progress=False, shard_size=1)


class Interrupted(Exception):
    pass


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    return write_raw_tree(tmp_path_factory.mktemp("resume") / "raw", EPISODES)


@pytest.fixture(scope="module")
def clean(raw, tmp_path_factory):
    out = tmp_path_factory.mktemp("clean") / "out"
    convert(raw, out, options=RunOptions(**OPTIONS))
    return out


@pytest.fixture(scope="module")
def work(raw, tmp_path_factory):
    """The work directory of a run stopped after its shards finished, before the merge."""
    tmp = tmp_path_factory.mktemp("stopped")
    mp = pytest.MonkeyPatch()
    mp.setattr(shards_module, "_merge", lambda *a, **k: (_ for _ in ()).throw(Interrupted()))
    with pytest.raises(Interrupted):
        convert(raw, tmp / "out", options=RunOptions(**OPTIONS))
    mp.undo()
    work = tmp / ".out.work"
    assert sorted(p.name for p in (work / "shards").glob("shard-*")) == ["shard-00000", "shard-00001", "shard-00002"]
    return work


def _frames(mp4, n=None):
    with av.open(str(mp4)) as c:
        return [f.to_ndarray(format="rgb24") for f in c.decode(c.streams.video[0])][:n]


def truncate_parquet(shard):
    f = next((shard / "data").glob("chunk-*/file-*.parquet"))
    f.write_bytes(f.read_bytes()[: f.stat().st_size * 2 // 3])
    return str(f.relative_to(shard))


def foreign_mp4(shard):
    """The shard's head camera replaced by the one of the shard before it (another episode)."""
    other = shard.parent / f"shard-{int(shard.name.split('-')[1]) - 1:05d}"
    rel = "videos/observation.images.head_rgb/chunk-000/file-000.mp4"
    shutil.copyfile(other / rel, shard / rel)
    return rel


def edited_sidecar(shard):
    side = shard / "meta" / "rhinovla.json"
    side.write_text(side.read_text().replace('"fps": 30', '"fps": 31'))
    return "meta/rhinovla.json"


def no_manifest(shard):
    (shard / MANIFEST).unlink()
    return "no integrity manifest"


@pytest.mark.parametrize("damage,shard", [(truncate_parquet, 1), (foreign_mp4, 2), (edited_sidecar, 0), (no_manifest, 2)])
def test_resume_redoes_a_damaged_finished_shard_and_names_it(raw, clean, work, tmp_path, caplog, damage, shard):
    mine = tmp_path / ".out.work"
    shutil.copytree(work, mine)
    named = damage(mine / "shards" / f"shard-{shard:05d}")
    with caplog.at_level(logging.WARNING, logger="rhinovla_data.write.shards"):
        summary = convert(raw, tmp_path / "out", options=RunOptions(**OPTIONS, resume=True))
    warnings = [r.getMessage() for r in caplog.records if "damaged" in r.getMessage()]
    assert len(warnings) == 1 and f"shard-{shard:05d}" in warnings[0] and named in warnings[0], warnings
    assert summary.resumed_shards == 2 and summary.episodes == len(EPISODES)
    out = tmp_path / "out"
    report = validate_dataset(out, full=True)
    assert report.ok, report.format()
    a, b = read_vector_columns(clean, COLS), read_vector_columns(out, COLS)
    for c in COLS:
        np.testing.assert_array_equal(a[c], b[c])
    assert [e["source"] for e in read_sidecar(out, episodes=True)["episodes"]] == [f"task_327/episode_{e.episode_id}" for e in EPISODES]
    rel = "videos/observation.images.head_rgb/chunk-000/file-000.mp4"
    for x, y in zip(_frames(clean / rel), _frames(out / rel), strict=True):
        np.testing.assert_array_equal(x, y)


def test_resume_keeps_undamaged_shards_without_a_warning(raw, work, tmp_path, caplog):
    mine = tmp_path / ".out.work"
    shutil.copytree(work, mine)
    with caplog.at_level(logging.WARNING, logger="rhinovla_data.write.shards"):
        summary = convert(raw, tmp_path / "out", options=RunOptions(**OPTIONS, resume=True))
    assert summary.resumed_shards == 3
    assert not [r for r in caplog.records if "damaged" in r.getMessage()]
