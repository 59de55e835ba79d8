"""Registry of the built-in demo datasets (`demo: <name>` entries of a mixture file).

Each demo is a small raw tree made by a fixture generator and converted by the real
converter, so a fresh checkout can run `rhinovla-mix configs/mix.yaml` with no data at all:

    build_demo("agibot_g1", Path("data/demo/agibot_g1"))

This composition lives in the command-line layer because it joins converters and training
data: the mixture loader (`rhinovla_data.train.mixture`) receives `build_demo` as an injected
`builder` callable, and the model's trainer gets it from `rhinovla-train`.
Sizes are kept small (64x80 frames, <= 6 episodes x 40 frames) so all three build in seconds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from converters.fixtures import agibot as agibot_fx
from converters.fixtures.agibot import RawEpisode, small_episode
from converters.registry import load_converters
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.scratch import scratch_dir
from rhinovla_data.sources.media import quiet_media_logs
from rhinovla_data.write.shards import RunOptions
from rhinovla_data.write.summary import WriteSummary

DEMO_SIZE = {"height": 64, "width": 80}


@dataclass(frozen=True)
class Demo:
    name: str
    robot: str
    description: str
    episodes: Callable[[], list]
    family: str = "agibot"  # the converter family that converts it (its fixture generator writes the raw input)

    def write_raw(self, root: Path) -> Path:
        if self.family == "galbot":
            from converters.fixtures import galbot as fx

            return fx.write_robocoin(root, self.episodes(), video_size=(DEMO_SIZE["height"], DEMO_SIZE["width"]))
        return agibot_fx.write_raw_tree(root, self.episodes())


def _g1_episodes() -> list[RawEpisode]:
    base = dict(n_frames=40, **DEMO_SIZE)
    return [
        small_episode(700001, **base),
        small_episode(700002, sparse_actions=True, **base),
        small_episode(700003, effector="gripper_split", **base),
        small_episode(700004, task_id=351, task_name="Fold the towel", init_scene_text="A towel lies on the table.", **base),
        small_episode(700005, empty_datasets=("action/head/position", "action/head/index"), **base),
        small_episode(700006, **{**base, "n_frames": 36}),
    ]


def _dexhand_episodes() -> list[RawEpisode]:
    base = dict(n_frames=40, effector="dexhand", **DEMO_SIZE)
    return [
        small_episode(710001, **base),
        small_episode(710002, sparse_actions=True, **base),
        small_episode(710003, task_id=351, task_name="Fold the towel", init_scene_text="A towel lies on the table.", **base),
        small_episode(710004, **{**base, "n_frames": 32}),
    ]


def _galbot_episodes() -> list:
    from converters.fixtures.galbot import GalbotEpisode

    return [GalbotEpisode(i, n_frames=24, task=t) for i, t in enumerate(["Put the bottle on the shelf", "Hand over the cup", "Put the bottle on the shelf"])]


def _g1_small_episodes() -> list[RawEpisode]:
    base = dict(n_frames=20, **DEMO_SIZE)
    return [small_episode(720001, **base), small_episode(720002, task_id=351, task_name="Fold the towel", **base)]


DEMOS: dict[str, Demo] = {
    d.name: d
    for d in (
        Demo("agibot_g1", "agibot_g1", "AgiBot G1 grippers: 6 episodes x <= 40 frames, with the known raw quirks", _g1_episodes),
        Demo("agibot_g1_dexhand", "agibot_g1_dexhand", "AgiBot G1 dexterous hands: 4 episodes x <= 40 frames", _dexhand_episodes),
        Demo("agibot_g1_small", "agibot_g1", "AgiBot G1 grippers, small: 2 episodes x 20 frames", _g1_small_episodes),
        Demo("galbot_g1", "galbot_g1", "Galbot G1 (RoboCOIN layout): 3 episodes x 24 frames", _galbot_episodes, family="galbot"),
    )
}


def build_demo(name: str, out_dir: str | Path) -> WriteSummary:
    """Generate the raw input of demo `name` in a temp dir and convert it into `out_dir` (in this process)."""
    demo = DEMOS.get(name)
    if demo is None:
        raise RhinoVLAError(f"unknown demo dataset {name!r}; known demos: {', '.join(DEMOS)}")
    quiet_media_logs()  # the raw generator encodes mp4s too
    conv = load_converters()[demo.family]
    with scratch_dir(f"demo-{name}") as tmp:  # a killed build's raw tree is removed by the next run (see scratch)
        raw = demo.write_raw(tmp / "raw")
        summary = conv.convert(raw, out_dir, demo.robot, RunOptions(progress=False))
    if not summary.episodes:
        raise RhinoVLAError(f"demo {name!r}: no episode converted into {out_dir}")
    return summary
