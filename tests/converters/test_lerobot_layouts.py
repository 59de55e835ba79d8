"""Real public LeRobot layouts (converters/fixtures/lerobot_layouts.py: each info.json as published,
with its source), end to end as a new user goes: generate a small dataset in that exact layout,
`rhinovla-convert lerobot SRC --draft-mapping`, decide the draft's TODOs the way its comments
say (`_decide`, programmatic), convert, validate, and compare every written slot with the column
values the generator wrote (formulas written out here, independently of contract/units.py).

Every layout either converts, or is refused with its named error (exit 2, no traceback, nothing
written): never a crash, never a silent wrong output.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from converters.fixtures.lerobot_layouts import LAYOUTS, Layout, Written, layout, write_layout
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.contract.mapping import TODO, todo_places
from rhinovla_data.contract.schema import slot_space, view_registry
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.sources.frames import VideoFile

RANGE_ENDS = {"norm_m100_100": (-100.0, 100.0), "norm_0_100": (0.0, 100.0), "normalized": (0.0, 1.0)}
AT = (-1.5, 1.5)  # the user's joint angles (rad) at a normalized range's ends


def _column_names(ft: dict) -> list[str] | None:
    """The feature's column names as the layout writes them (flat, nested, {axis: [...]}, `name`), or None."""
    names = ft.get("names", ft.get("name"))
    if isinstance(names, dict):
        names = [x for v in names.values() for x in v]
    elif isinstance(names, list) and names and all(isinstance(x, list) for x in names):
        names = [x for v in names for x in v]
    width = int(np.prod(ft["shape"])) if ft.get("shape") else 1
    return names if isinstance(names, list) and len(names) == width else None


def _positions(w: Written, source: dict) -> list[int]:
    if "index" in source:
        return list(source["index"])
    names = _column_names(w.info["features"][source["field"]])
    return [names.index(n) for n in source["names"]]


def _raw(w: Written, ep: int, source: dict) -> np.ndarray:
    return w.arrays[ep][source["field"]][:, _positions(w, source)]


def _decide(doc: dict, lay: Layout, w: Written) -> dict:
    """What a user decides for the draft's TODOs, the way the comments say.

    Entries whose slots or unit are TODO are deleted (SPEC 1: when unsure, leave the slot masked),
    unless the layout's `answers` say what they are; a normalized range gets the angles at its ends,
    servo ticks a zero, a gripper its open / closed ends (the ends of the values recorded); a camera
    without a role word gets the answer's role, else the first role no other camera took.
    """
    for kind in ("state", "action"):
        kept = []
        for e in doc.get(kind) or []:
            if TODO in e["slots"] or e.get("unit") == TODO:
                continue
            conv = e.get("conversion") or {}
            if conv.get("kind") == "range_to_rad":
                conv.update({k: v for k, v in zip(("at_min", "at_max"), AT, strict=True) if conv[k] == TODO})
            if conv.get("kind") == "ticks_to_rad":
                conv.update({k: v for k, v in (("resolution", 4096), ("zero", 2048)) if conv.get(k) == TODO})
            if conv.get("kind") == "closed_ratio" and TODO in (conv["open"], conv["closed"]):
                vals = np.concatenate([_raw(w, i, e["sources"][0]) for i in range(len(w.arrays))])
                conv["open"], conv["closed"] = float(vals.max()), float(vals.min())
            kept.append(e)
        default_field = next((e["sources"][0]["field"] for e in doc.get(kind) or []), None)
        for a in lay.answers.get(kind, []):
            entry = {"name": a["name"], "sources": [{"field": a.get("field", default_field), "index": a["index"]}],
                     "slots": a["slots"], "unit": a["unit"]}
            if "conversion" in a:
                entry["conversion"] = a["conversion"]
            kept = [e for e in kept if e["name"] != a["name"]] + [entry]
        doc[kind] = kept
    taken = {(v["role"], v["modality"]) for v in doc.get("views") or [] if v["role"] != TODO}
    for v in doc.get("views") or []:
        if v["role"] == TODO:
            v["role"] = lay.answers.get("roles", {}).get(v["source"]) or next(
                r for r in view_registry().roles if (r, v["modality"]) not in taken)
            taken.add((v["role"], v["modality"]))
    return doc


def _formula(entry: dict, raw: np.ndarray) -> np.ndarray:
    """The slot values an entry means, written out (the README's unit table)."""
    conv, unit = entry.get("conversion") or {"kind": "identity"}, entry["unit"]
    kind = conv["kind"]
    if kind == "identity":
        return raw
    if kind == "deg_to_rad":
        return raw * math.pi / 180.0
    if kind == "range_to_rad":
        lo, hi = conv.get("raw_min", RANGE_ENDS[unit][0]), conv.get("raw_max", RANGE_ENDS[unit][1])
        return conv["at_min"] + (raw - lo) / (hi - lo) * (conv["at_max"] - conv["at_min"])
    if kind == "ticks_to_rad":
        return (raw - conv["zero"]) * 2 * math.pi / conv["resolution"]
    if kind == "closed_ratio":
        return np.clip((raw - conv["open"]) / (conv["closed"] - conv["open"]), 0.0, 1.0)
    raise AssertionError(f"no formula for {kind}")


def _check_values(out, doc: dict, w: Written) -> float:
    """Max |written slot - formula(generated column)| over every episode and mapped slot; exactly
    the mapped slots are unmasked."""
    space = slot_space()
    t = pq.read_table(sorted((out / "data").glob("*/*.parquet"))).to_pandas().sort_values("index")
    source_of = {e["episode_index"]: e["metadata"]["episode_index"] for e in read_sidecar(out, episodes=True)["episodes"]}
    assert sorted(source_of.values()) == list(range(len(w.arrays)))
    worst = 0.0
    for out_ep, rows in t.groupby("episode_index"):
        ep = source_of[int(out_ep)]
        for kind, column in (("state", "observation.state"), ("action", "action")):
            values, mask = np.stack(rows[column].to_numpy()), np.stack(rows[f"mask.{kind}"].to_numpy())
            mapped = sorted(space.index(s) for e in doc[kind] for s in e["slots"])
            assert mask.all(0).nonzero()[0].tolist() == mapped and not mask[:, [i for i in range(mask.shape[1]) if i not in mapped]].any()
            for e in doc[kind]:
                want = _formula(e, _raw(w, ep, e["sources"][0]))
                got = values[:, [space.index(s) for s in e["slots"]]]
                assert got.shape == want.shape
                worst = max(worst, float(np.abs(got - want).max()))
    return worst


# The default run keeps one layout of each kind (v2.0, v2.1, v3.0 with a per-feature fps, image
# features); the other 13 run with -m slow (each converts and validates, ~15-75 s on 2 cores).
DEFAULT_LAYOUTS = {"reachy2_v20", "realman_robocoin_v21", "reachy2_v30_feature_fps", "libero_panda_images_v21"}


@pytest.mark.parametrize("name", [pytest.param(x.name, marks=() if x.name in DEFAULT_LAYOUTS else pytest.mark.slow) for x in LAYOUTS])
def test_real_layout_drafts_converts_and_keeps_its_values(tmp_path, capsys, name):
    lay = layout(name)
    w = write_layout(tmp_path / name, lay)
    draft = tmp_path / "draft.yaml"
    code = convert_main(["lerobot", str(w.root), "--draft-mapping", str(draft)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if code != 0:  # the dataset itself cannot be read: refused by name, before any draft
        assert lay.refused and code == 2 and re.search(lay.refused, err), err
        assert not draft.exists()
        return
    doc = _decide(yaml.safe_load(draft.read_text()), lay, w)
    assert todo_places(doc) == []
    mapping = tmp_path / f"{name}.yaml"
    mapping.write_text(yaml.safe_dump(doc, sort_keys=False))
    out = tmp_path / "out"
    code = convert_main(["lerobot", str(w.root), "--robot", str(mapping), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if lay.refused:
        assert code == 2 and re.search(lay.refused, err), err
        assert not out.exists()
        return
    assert code == 0, err
    report = validate_dataset(out)
    assert report.ok, report
    assert not (out / "meta" / "quarantine.json").exists() or json.loads((out / "meta" / "quarantine.json").read_text())["count"] == 0
    assert _check_values(out, doc, w) < 1e-5
    info = json.loads((out / "meta" / "info.json").read_text())
    views = sorted(k for k, v in info["features"].items() if v.get("dtype") == "video")
    assert views == sorted(f"observation.images.{v['role']}_{v['modality']}" for v in doc["views"])


IMAGE_LAYOUTS = [x.name for x in LAYOUTS if any(f.get("dtype") == "image" for f in x.info.get("features", {}).values())]


@pytest.mark.parametrize("name", IMAGE_LAYOUTS[:1])
def test_image_features_become_views_with_their_pixels(tmp_path, name):
    """`dtype: image` columns (PNG in the parquet) are converted views: the output video shows each
    row's image (uniform colours, so the AV1 encoding is checkable to a few levels)."""
    lay = layout(name)
    w = write_layout(tmp_path / name, lay, n_episodes=1, lengths=[8])
    draft = tmp_path / "d.yaml"
    assert convert_main(["lerobot", str(w.root), "--draft-mapping", str(draft)]) == 0
    doc = _decide(yaml.safe_load(draft.read_text()), lay, w)
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    out = tmp_path / "out"
    assert convert_main(["lerobot", str(w.root), "--robot", str(tmp_path / "m.yaml"), "--out", str(out), "--quiet"]) == 0
    from converters.fixtures.lerobot_layouts import _color

    for cam, key in enumerate(k for k, v in w.info["features"].items() if v.get("dtype") == "image"):
        role = next(v["role"] for v in doc["views"] if v["source"] == key)
        mp4 = sorted((out / "videos" / f"observation.images.{role}_rgb").glob("*/*.mp4"))[0]
        shown = [np.median(f.reshape(-1, 3), axis=0) for f in VideoFile(str(mp4)).frames()]
        want = np.array([_color(cam, 0, f) for f in range(8)], float)
        assert len(shown) == 8 and np.abs(np.array(shown) - want).max() <= 8
