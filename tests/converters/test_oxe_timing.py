"""OXE LeRobot ports whose rows carry recorded times off the declared fps (issue 26 1.6 for the
`oxe` family): never re-timed silently. Without --resample every row is written with a warning
giving the measured rate; with it the rows (and the view frames, which follow the same rows) go
onto the declared grid by nearest recorded row; RLDS shards carry no recorded times, so
--resample is refused for them. Layout: the toto hub port (converters/fixtures/oxe.py
write_lerobot_port, lerobot v2.1 per-episode files).
"""

from __future__ import annotations

import numpy as np
import pytest

from converters.fixtures import oxe as fx
from converters.fixtures.readback import episode_arrays
from converters.oxe import convert
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from rhinovla_cli.convert import main as cli_main
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.sources.frames import VideoFile
from rhinovla_data.write.shards import RunOptions

DECLARED = 30
S = slot_space()
ARM0 = [S.index(f"arm0_joint{j}") for j in range(7)]
EPS = [fx.OxeEpisode(seed=5, n_steps=20, task="scoop the beans"), fx.OxeEpisode(seed=6, n_steps=16, task="pour")]


def _row_color(key, cameras, episode, row):  # far apart per row: the re-encoded output still names its source row
    return (90, 10 + 16 * (row % 15), 40 + 60 * (row // 15))


def _grid_rows(n: int, recorded: float) -> np.ndarray:
    t = np.arange(n) / recorded
    k = int(np.floor(t[-1] * DECLARED + 1e-9)) + 1
    return np.abs(np.arange(k)[:, None] / DECLARED - t[None, :]).argmin(1)


@pytest.mark.parametrize("recorded", [27.3, 33.5])  # slower and faster than declared; no grid time equidistant from two rows
def test_recorded_timing_is_warned_with_the_measured_rate(tmp_path, recorded):
    src = fx.write_lerobot_port(tmp_path / "port", "toto", EPS, fps=DECLARED, recorded_fps=recorded)
    out = tmp_path / "out"
    summary = convert(src, out, "toto", options=RunOptions(progress=False))
    assert summary.episodes == len(EPS) and not summary.quarantined
    side = read_sidecar(out, episodes=True)
    ds = LeRobotDataset("rhinovla/oxe_timing", root=out, video_backend="pyav")
    for i, ep in enumerate(EPS):
        rec = side["episodes"][i]
        assert rec["length"] == ep.n_steps  # every row, re-timed to frame_index / fps
        assert any(f"recorded at {recorded:.2f} Hz" in w and f"declares {DECLARED} fps" in w and "re-timed" in w
                   and "--resample" in w for w in rec["warnings"]), rec["warnings"]
        timing = rec["metadata"]["recorded_timing"]
        assert timing["resampled"] is False and timing["measured_fps"] == pytest.approx(recorded, abs=1e-3)
        state = fx.step_values("toto", ep)["observation/state"]
        np.testing.assert_allclose(episode_arrays(ds, i)["observation.state"][:, ARM0], state, atol=1e-6)


@pytest.mark.parametrize("recorded", [27.3, 33.5])
def test_resample_puts_port_rows_and_frames_on_the_declared_grid(tmp_path, recorded):
    src = fx.write_lerobot_port(tmp_path / "port", "toto", EPS, fps=DECLARED, recorded_fps=recorded, color=_row_color)
    out = tmp_path / "out"
    assert cli_main(["oxe", str(src), "--dataset", "toto", "--out", str(out), "--resample", "--quiet"]) == 0
    assert validate_dataset(out).ok
    side = read_sidecar(out, episodes=True)
    ds = LeRobotDataset("rhinovla/oxe_timing", root=out, video_backend="pyav")
    palette = np.array([_row_color(None, None, 0, r)[1:] for r in range(max(e.n_steps for e in EPS))], float)
    mp4s = sorted((out / "videos" / "observation.images.third_person_rgb").glob("*/*.mp4"))
    shown = [np.median(f.reshape(-1, 3), axis=0)[1:] for mp4 in mp4s for f in VideoFile(str(mp4)).frames()]
    start = 0
    for i, ep in enumerate(EPS):
        rows = _grid_rows(ep.n_steps, recorded)
        rec = side["episodes"][i]
        assert rec["length"] == rows.size != ep.n_steps
        assert rec["metadata"]["recorded_timing"]["resampled"] is True
        assert any(f"resampled onto the {DECLARED} fps grid by nearest recorded row: {ep.n_steps} rows -> {rows.size} frames" in w
                   for w in rec["warnings"])
        state = fx.step_values("toto", ep)["observation/state"]
        np.testing.assert_allclose(episode_arrays(ds, i)["observation.state"][:, ARM0], state[rows], atol=1e-6)
        named = [int(np.abs(palette - c).sum(1).argmin()) for c in shown[start : start + rows.size]]
        assert named == rows.tolist()  # output frame k shows source row rows[k]
        start += rows.size


def test_a_port_on_its_grid_carries_no_timing_note(tmp_path):
    src = fx.write_lerobot_port(tmp_path / "port", "toto", EPS[:1], fps=DECLARED)
    out = tmp_path / "out"
    assert convert(src, out, "toto", options=RunOptions(progress=False), resample=True).episodes == 1
    rec = read_sidecar(out, episodes=True)["episodes"][0]
    assert "recorded_timing" not in rec["metadata"] and not any("recorded at" in w for w in rec.get("warnings", []))
    assert rec["length"] == EPS[0].n_steps


def test_resample_is_refused_for_rlds_shards(tmp_path):
    src = fx.write_rlds(tmp_path / "toto", "toto", EPS[:1])
    with pytest.raises(RhinoVLAError, match="--resample applies to LeRobot ports only"):
        convert(src, tmp_path / "out", "toto", options=RunOptions(progress=False), resample=True)
    assert not (tmp_path / "out").exists()
