"""Families that read LeRobot exports through rhinovla_data.write.lerobot_ingest (agibot-g2 archives,
galbot's LeRobot releases) get the issue 26 section 1 behaviour too: an archive cloned without
git-lfs is named with the fix while the others convert; a galbot release recorded off its rate
is warned about, or resampled with --resample."""

from __future__ import annotations

import json

import numpy as np

from converters.fixtures import agibot_g2 as g2
from converters.fixtures import galbot as gfx
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.sidecar import read_sidecar

POINTER = "version https://git-lfs.github.com/spec/v1\noid sha256:" + "1" * 64 + "\nsize 9000\n"
CAMS = [k for k in g2.CAMERAS if "fisheye" not in k and "depth" not in k]


def test_agibot_g2_archive_with_lfs_pointers_is_quarantined_naming_the_fix(tmp_path):
    src = tmp_path / "src"
    g2.write_g2_archive(src, "task_1", "0_1", [g2.G2Recording(0, n_frames=5), g2.G2Recording(1, n_frames=4)], cameras=CAMS)
    tree = g2.write_g2_archive(src, "task_1", "2_2", [g2.G2Recording(2, n_frames=5)], cameras=CAMS, pack=False)
    (tree / "data" / "data" / "chunk-000" / "episode_000002.parquet").write_text(POINTER)
    out = tmp_path / "out"
    assert convert_main(["agibot-g2", str(src), "--out", str(out), "--quiet", "--no-key-frames"]) == 0
    q = json.loads((out / "meta" / "quarantine.json").read_text())
    [bad] = [e for e in q["episodes"] if e["episode"].startswith("task_1/2_2")]
    assert "1 file(s) are Git LFS pointer files" in bad["reasons"][0] and "git lfs pull" in bad["reasons"][0]
    assert [e["source"] for e in read_sidecar(out, episodes=True)["episodes"]] == ["task_1/0_1/episode_000000", "task_1/0_1/episode_000001"]


def test_galbot_release_recorded_off_its_rate_is_warned_or_resampled(tmp_path):
    eps = [gfx.GalbotEpisode(i, n_frames=24) for i in range(2)]
    src = gfx.write_robocoin(tmp_path / "robocoin", eps)
    for f in sorted((src / "data").glob("*/*.parquet")):  # rewrite the rows' times as recorded at 0.9x the rate
        import pyarrow as pa
        import pyarrow.parquet as pq

        t = pq.read_table(f)
        ts = pa.array((np.arange(t.num_rows) / (0.9 * 30)).astype(np.float32))
        pq.write_table(t.set_column(t.schema.get_field_index("timestamp"), "timestamp", ts), f)
    out = tmp_path / "out"
    assert convert_main(["galbot", str(src), "--out", str(out), "--quiet"]) == 0
    ep = read_sidecar(out, episodes=True)["episodes"][0]
    assert ep["length"] == 24 and any("recorded at 27.00 Hz" in w and "--resample" in w for w in ep["warnings"])
    out2 = tmp_path / "out2"
    assert convert_main(["galbot", str(src), "--out", str(out2), "--quiet", "--resample"]) == 0
    ep = read_sidecar(out2, episodes=True)["episodes"][0]
    assert ep["metadata"]["recorded_timing"]["resampled"] is True and ep["length"] == int(np.floor(23 / 27 * 30 + 1e-9)) + 1
