"""`rhinovla-stats DIR --rebuild` of a dataset converted with a user's own mapping YAML (issue 28 item 4).

info.json's features.instance_id.info (which lerobot's edit tools keep) records the mapping's
text, path and sha256, so the sidecar is rebuilt with neither the file nor a shipped robot of
that name. For every converter family: its demo input converted with a user YAML (a renamed
copy of the family's own mapping, an unused instance_id), the YAML moved away, the sidecar
dropped (by a real lerobot-edit-dataset run for the issue's LeRobot case, by deletion for the
others: the edit keeps info.json as it is), rebuilt and compared. Neighbours: a YAML changed
since conversion (sha mismatch), and an older dataset that recorded only the name.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from converters.fixtures import rosbag as rosbag_fx
from rhinovla_cli.convert import main as convert_main
from rhinovla_cli.stats import main as stats_main
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.contract.schema import schema_dir
from rhinovla_data.contract.sidecar import EPISODES, SIDECAR, read_sidecar

LEROBOT_EDIT = Path(sys.executable).with_name("lerobot-edit-dataset")
# family -> (the family's own mapping to copy, the convert arguments before --robot / --mapping)
FAMILIES = {
    "lerobot": ("unitree_g1_dex1", ["lerobot", "--demo"]),
    "rosbag": (None, ["rosbag", "--demo"]),
    "oxe": ("oxe_bridge", ["oxe", "--demo", "--dataset", "bridge"]),
    "agibot": ("agibot_g1", ["agibot", "--demo"]),
    "galbot": ("galbot_g1", ["galbot", "--demo", "lerobot"]),
    "agibot-g2": ("agibot_g2", ["agibot-g2", "--demo"]),
}


def user_yaml(family: str, path: Path, instance_id: int) -> Path:
    """A user's own mapping: the family's shipped one (rosbag: its fixture mapping) renamed, with a fresh id."""
    shipped, _ = FAMILIES[family]
    if shipped is None:
        doc = yaml.safe_load(rosbag_fx.write_mapping(path.with_suffix(".orig.yaml")).read_text())
    else:
        doc = yaml.safe_load((schema_dir() / "robots" / f"{shipped}.yaml").read_text())
    doc["robot"], doc["instance_id"] = f"my_{family.replace('-', '_')}", instance_id
    path.write_text("# my own robot\r\n" + yaml.safe_dump(doc, sort_keys=False))  # CRLF line: the sha is of the exact bytes
    return path


def convert(family: str, mapping: Path, out: Path) -> None:
    flag = "--mapping" if family == "rosbag" else "--robot"
    assert convert_main([*FAMILIES[family][1], flag, str(mapping), "--out", str(out), "--quiet", "--no-validate"]) == 0


def drop_sidecar(root: Path, tmp: Path, real_edit: bool) -> Path:
    if real_edit:  # lerobot's own tool: keeps info.json's features, drops our files
        cut = tmp / "edited"
        r = subprocess.run([str(LEROBOT_EDIT), "--repo_id", "me/robot", "--root", str(root), "--new_root", str(cut),
                            "--operation.type", "delete_episodes", "--operation.episode_indices", "[0]"],
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
        assert not (cut / SIDECAR).exists()
        return cut
    (root / SIDECAR).unlink()
    (root / EPISODES).unlink()
    return root


@pytest.mark.parametrize("family", list(FAMILIES))
def test_rebuild_after_an_edit_of_a_dataset_converted_with_a_user_yaml(family, tmp_path, capsys):
    mapping = user_yaml(family, tmp_path / f"my_{family}.yaml", 200 + list(FAMILIES).index(family))
    out = tmp_path / "out"
    convert(family, mapping, out)
    before = read_sidecar(out)
    prov = json.loads((out / "meta" / "info.json").read_text())["features"]["instance_id"]["info"]
    assert prov["rhinovla.mapping_yaml"].encode() == mapping.read_bytes() and prov["rhinovla.mapping_path"] == str(mapping.absolute())
    gone = tmp_path / "elsewhere.yaml"
    mapping.rename(gone)  # the file is gone from where it was: info.json has all that is needed
    root = drop_sidecar(out, tmp_path, real_edit=family == "lerobot")
    assert stats_main([str(root), "--rebuild"]) == 0, capsys.readouterr().err
    after = read_sidecar(root)
    assert after["robot"] == before["robot"] == f"my_{family.replace('-', '_')}"
    assert after["mapping"] == before["mapping"] and after["view_map"] == before["view_map"] and after["instance_id"] == before["instance_id"]
    assert validate_dataset(root, decode_frames=False).ok

    # the same file, edited since: without --robot the recorded text wins (a warning says so) ...
    gone.rename(mapping)
    mapping.write_text(mapping.read_text() + "\n# edited later\n")
    (root / SIDECAR).unlink()
    assert stats_main([str(root), "--rebuild", "--log-level", "warning"]) == 0
    assert f"{mapping.absolute()} changed since the dataset was converted" in capsys.readouterr().err
    # ... and --robot with it is refused, naming both sha256s and the way out
    assert stats_main([str(root), "--rebuild", "--robot", str(mapping)]) == 1
    err = capsys.readouterr().err
    assert f"written with {mapping.name} sha256 {prov['rhinovla.mapping_sha256'][:12]}" in err and "or no --robot" in err


def test_an_older_dataset_that_recorded_only_the_name_says_which_file_to_pass(tmp_path, capsys):
    mapping = user_yaml("lerobot", tmp_path / "my_so101.yaml", 230)
    out = tmp_path / "out"
    convert("lerobot", mapping, out)
    info_path = out / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    prov = info["features"]["instance_id"]["info"]
    for k in ("rhinovla.mapping_yaml", "rhinovla.mapping_path"):  # what datasets converted before recorded
        prov.pop(k)
    info_path.write_text(json.dumps(info, indent=1))
    (out / SIDECAR).unlink()
    assert stats_main([str(out), "--rebuild"]) == 1  # was: KeyError: unknown robot 'my_lerobot'
    err = capsys.readouterr().err
    assert "records robot 'my_lerobot' (my_so101.yaml sha256" in err and "pass --robot /path/to/my_so101.yaml" in err
    assert "not a shipped robot" in err
    assert stats_main([str(out), "--rebuild", "--robot", str(mapping)]) == 0
    assert read_sidecar(out)["robot"] == "my_lerobot"
    shutil.rmtree(tmp_path / "out")
