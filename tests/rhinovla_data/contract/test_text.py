"""Text fields that hold a list, a number or a mapping (issue 29 section 3: a list-valued task_name
was written as the Python repr "['pick', 'place']").

The class: every text field a converter reads (AgiBot task_name, english_task_name,
init_scene_text, action_text, skill; LeRobot tasks.jsonl / episodes.jsonl task texts), each
given a list of strings (joined, with a warning), a number, a boolean, a mapping or a nested list
(the episode quarantined when the text is its task, the field dropped with a warning otherwise).
Raw inputs: converters/fixtures/agibot.py and converters/fixtures/lerobot.py.
"""

from __future__ import annotations

import json

import pytest

from converters.agibot import convert
from converters.fixtures.agibot import small_episode, write_raw_tree
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.contract.text import TextError, as_text
from rhinovla_data.write.shards import RunOptions

NOT_TEXT = [7, 2.5, True, {"en": "pick"}, [["pick"]], ["pick", 3]]


@pytest.mark.parametrize("value, text", [("  Pick  up\nthe cup ", "Pick up the cup"), (None, ""), ("", ""), (b"caf\xc3\xa9", "caf\u00e9"),
                                         (["pick"], "pick"), (["", " "], "")])
def test_text_is_text(value, text):
    assert as_text(value, "f") == (text, None)


def test_a_list_of_texts_is_joined_in_order_and_said():
    assert as_text(["pick the cup", " place it "], "task_info[1].task_name") == (
        "pick the cup; place it", "task_info[1].task_name: a list of 2 texts, joined with '; ' in order")


@pytest.mark.parametrize("value", [*NOT_TEXT, b"\xff"], ids=repr)
def test_anything_else_is_named(value):
    with pytest.raises(TextError, match=r"^task_info\[1\]\.task_name: "):
        as_text(value, "task_info[1].task_name")


def _convert(tmp_path, edit):
    raw = write_raw_tree(tmp_path / "raw", [small_episode(9501), small_episode(9502)])
    p = raw / "task_info/task_327.json"
    doc = json.loads(p.read_text())
    edit(doc[1])
    p.write_text(json.dumps(doc))
    summary = convert(raw, tmp_path / "out", options=RunOptions(progress=False))
    episodes = read_sidecar(tmp_path / "out", episodes=True)["episodes"] if summary.episodes else []
    return summary, {e["source"]: e for e in episodes}


@pytest.mark.parametrize("key", ["task_name", "english_task_name"])
def test_a_list_valued_task_name_is_joined_not_written_as_a_repr(tmp_path, key):
    summary, eps = _convert(tmp_path, lambda e: e.update({key: ["Pick the snack", "place it in the basket"]}))
    ep = eps["task_327/episode_9502"]
    assert ep["task"].startswith("Pick the snack; place it in the basket") and "[" not in ep["task"]
    assert any(f"{key}: a list of 2 texts, joined" in w for w in ep["warnings"])


@pytest.mark.parametrize("value", NOT_TEXT, ids=repr)
def test_a_task_name_that_is_not_text_quarantines_the_episode(tmp_path, value):
    summary, eps = _convert(tmp_path, lambda e: e.update(task_name=value))
    [q] = summary.quarantined
    assert q.episode == "task_327/episode_9502" and summary.episodes == 1
    assert f"episode 9502.task_name: expected text, got a {type(value).__name__}" in " ".join(q.reasons)


@pytest.mark.parametrize("value", NOT_TEXT, ids=repr)
def test_an_optional_text_that_is_not_text_is_left_out_with_a_warning(tmp_path, value):
    summary, eps = _convert(tmp_path, lambda e: e.update(init_scene_text=value))
    ep = eps["task_327/episode_9502"]
    assert ep["task"] == "Pick up the snack and put it in the basket"
    assert any("init_scene_text: expected text" in w and "left out" in w for w in ep["warnings"])


@pytest.mark.parametrize("key", ["action_text", "skill"])
@pytest.mark.parametrize("value", [{"en": "grasp"}, 4, ["grasp", "lift"]], ids=repr)
def test_sub_task_texts_go_through_the_same_rule(tmp_path, key, value):
    def edit(e):
        e["label_info"]["action_config"][0][key] = value

    summary, eps = _convert(tmp_path, edit)
    ep = eps["task_327/episode_9502"]
    texts = [s["text"] for s in ep["subtasks"]]
    if isinstance(value, list):
        first = ep["subtasks"][0]
        assert (first["text"] if key == "action_text" else first["skill"]) == "grasp; lift"
    else:
        assert len(texts) == 1 and any(f"{key}: expected text" in w and "sub-task dropped" in w for w in ep["warnings"])
    assert all("{" not in t and "[" not in t for t in texts)


@pytest.mark.parametrize("value", [{"en": "pick"}, 5, [["pick"]]], ids=repr)
def test_lerobot_task_texts_that_are_not_text_are_named(tmp_path, value):
    from converters.fixtures import lerobot as fx
    from rhinovla_data.sources.lerobot import LeRobotSource, LeRobotSourceError

    root = fx.write_unitree_dataset(tmp_path / "src", [fx.unitree_episode(0), fx.unitree_episode(1)])
    p = root / "meta/tasks.jsonl"
    rows = [json.loads(x) for x in p.read_text().splitlines() if x.strip()]
    rows[0]["task"] = value
    p.write_text("".join(json.dumps(r) + "\n" for r in rows))
    with pytest.raises(LeRobotSourceError, match=r"tasks.jsonl: row 1.task: expected text"):
        LeRobotSource(root)


def test_a_lerobot_task_list_is_joined(tmp_path):
    from converters.fixtures import lerobot as fx
    from rhinovla_data.sources.lerobot import LeRobotSource

    root = fx.write_unitree_dataset(tmp_path / "src", [fx.unitree_episode(0)])
    p = root / "meta/tasks.jsonl"
    rows = [json.loads(x) for x in p.read_text().splitlines() if x.strip()]
    rows[0]["task"] = ["pick up the red cup", "put it down"]
    p.write_text("".join(json.dumps(r) + "\n" for r in rows))
    with LeRobotSource(root) as src:
        assert src.tasks[rows[0]["task_index"]] == "pick up the red cup; put it down"
