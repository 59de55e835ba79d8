"""The reference trainer's export, opened by the reference trainer's own lerobot (0.5.1).

HUIXI-AI/RhinoVLA@f9c9c975 pins lerobot==0.5.1, which cannot type lerobot 0.6's "language"
features; the export is a copy without them (rhinovla_data/tools/reference_copy.py). The probe
(reference_loader_probe.py) does what its loader does with LeRobotDataset, in an environment
of those pins built by uv (conftest.py). The default test runs lerobot 0.5.1 on the project's
torch (its torchvision cannot decode video, so views are not decoded); the slow one uses every
pin of the reference, torch 2.10.0 included, and decodes the mapped views too.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from client_envs import run_client
from rhinovla_cli.stats import main as stats_main
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.contract.columns import ACTION_MASK, STATE_MASK
from rhinovla_data.contract.files import read_vector_columns
from rhinovla_data.contract.sidecar import read_episodes

REPO = Path(__file__).resolve().parents[2]
PROBE = Path(__file__).with_name("reference_loader_probe.py")
# (demo dataset, horizon): every demo robot, each at a horizon its episodes hold
SINGLE = [("galbot_g1", 16), ("agibot_g1_small", 12)]


def expected_valid(root: Path, entry: dict, horizon: int) -> list[int]:
    """The loader's chunk starts, recomputed from the dataset's own masks and episode rows."""
    ep = np.concatenate([pq.read_table(f, columns=["episode_index"]).column(0).to_numpy()
                         for f in sorted((root / "data").rglob("*.parquet"))])
    cols = read_vector_columns(root, [STATE_MASK, ACTION_MASK])
    s, a = cols[STATE_MASK][:, entry["active_state_slots"]], cols[ACTION_MASK][:, entry["active_action_slots"]]
    return [int(t + horizon <= len(ep) and (ep[t:t + horizon] == ep[t]).all() and s[t].all() and a[t:t + horizon].all())
            for t in range(len(ep))]


def expected_segments(root: Path) -> list[dict]:
    return [{"episode_index": e["episode_index"], "segment_index": i, "start_frame": s["start_frame"], "end_frame": s["end_frame"],
             "skill": s.get("skill") or "", "action_text": s["text"]}
            for e in read_episodes(root) for i, s in enumerate(sorted(e["subtasks"], key=lambda s: s["start_frame"]))]


@pytest.fixture(scope="module")
def exports(demo_dir, tmp_path_factory):
    """The mixture export (its two datasets with 30-frame chunks) and single exports of the others."""
    base = tmp_path_factory.mktemp("reference-051")
    data, out = base / "data", base / "ref"
    doc = yaml.safe_load((REPO / "configs" / "mix.yaml").read_text())
    for d in doc["datasets"]:
        shutil.copytree(demo_dir / d["path"], data / d["path"])
    mix = base / "mix.yaml"
    mix.write_text(yaml.safe_dump(doc))
    before = {d["name"]: (data / d["path"] / "meta" / "info.json").read_text() for d in doc["datasets"]}
    assert stats_main(["--export-reference", "--mix", str(mix), "--out", str(out), "--data-dir", str(data), "--leave-out-unusable"]) == 0
    cases = {}  # dataset id -> (mapping, source root, horizon)
    for e in yaml.safe_load((out / "rhinovla_mixture.yaml").read_text())["datasets"]["vla_data"]["mixture"]["datasets"]:
        cases[e["id"]] = (Path(e["mapping_path"]), data / "demo" / e["id"], doc["horizon"])
    for name, h in SINGLE:
        assert stats_main([str(data / "demo" / name), "--export-reference", "--horizon", str(h), "--out", str(out / "single")]) == 0
        cases[name] = (out / "single" / name / "meta" / "native72.yaml", data / "demo" / name, h)
    return cases, before, data


def check_reports(report: dict, cases: dict, before: dict, data: Path, decode: bool) -> None:
    assert report["lerobot"] == "0.5.1"
    # the control: lerobot 0.5.1 refuses our own dataset, with the error the issue reports
    for root, err in report["opened"].items():
        assert err is not None and "Neither language nor language_ seems to be a pyarrow data type" in err, (root, err)
    for name, (mapping, src, horizon) in cases.items():
        got = report["datasets"][name]
        entry = yaml.safe_load(mapping.read_text())["datasets"][0]
        assert not any(f.startswith("language_") for f in got["features"]) and "valid_chunk_start" in got["features"], name
        assert got["frames"] == json.loads((src / "meta" / "info.json").read_text())["total_frames"]
        assert got["valid_column"] == expected_valid(src, entry, horizon), name
        assert sum(got["valid_column"]) > 0 and got["checked"]
        assert got["segments"] == expected_segments(src), name
        assert got["tasks"] and all(got["tasks"])
        if decode:
            assert set(got["view_shapes"]) == {v["key"] for v in entry["views"]}, name
            assert all(s[0] == 3 for s in got["view_shapes"].values())
        # our own dataset is untouched: lerobot 0.6's language columns stay, it still validates
        info = json.loads((src / "meta" / "info.json").read_text())
        assert {"language_persistent", "language_events"} <= set(info["features"]) and "valid_chunk_start" not in info["features"]
        assert (src / "meta" / "info.json").read_text() == before.get(name, (src / "meta" / "info.json").read_text())
        assert validate_dataset(src).ok


def probe_args(cases: dict, data: Path) -> list[str]:
    args = [a for name, (mapping, _, _) in cases.items() for a in ("--check", str(mapping), name)]
    return args + ["--open", str(data / "demo" / "agibot_g1")]


# a hang guard, not a bound: on a fresh machine the first run also builds the environment (uv, from
# its cache where it can) and the demo datasets; pytest-timeout counts fixture setup
@pytest.mark.timeout(1800)
def test_lerobot_051_opens_every_export_and_reads_its_chunks(exports, lerobot051):
    cases, before, data = exports
    assert set(cases) == {"agibot_g1", "agibot_g1_dexhand", "galbot_g1", "agibot_g1_small"}
    report = run_client(lerobot051, PROBE, *probe_args(cases, data), "--no-decode")
    check_reports(report, cases, before, data, decode=False)


@pytest.mark.slow
@pytest.mark.timeout(3600)  # its first run downloads ~3 GB of CUDA 12.8 wheels
def test_lerobot_051_with_every_reference_pin_decodes_the_exported_views(exports, lerobot051_torch210):
    cases, before, data = exports
    report = run_client(lerobot051_torch210, PROBE, *probe_args(cases, data))
    assert report["torch"].startswith("2.10.0")
    check_reports(report, cases, before, data, decode=True)
