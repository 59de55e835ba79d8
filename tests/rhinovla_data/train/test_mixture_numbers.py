"""Numbers of a training run that passed every check and trained wrongly (issue 29 section 3).

`.nan` passes every `<` test, `.inf` every `>` test, and `--batch-size 0` fell back to the
preset's size: each member of the class (mixture weights, alpha, loss weights, image size,
horizon; the numeric options of rhinovla-train and rhinovla-mix) must be refused by name, and a
mixture whose every supervised slot group weighs 0 (loss exactly 0) too. Datasets: the demo
datasets of configs/mix.yaml (tests/conftest.py builds them once).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from rhinovla_cli.mix import main as mix_main
from rhinovla_cli.train import main as train_main
from rhinovla_data.train.mixture import MixtureError, load_mixture, mixture_probabilities
from rhinovla_data.train.sampler import MixtureSampler

NOT_FINITE = [math.nan, math.inf, -math.inf]
NOT_NUMBERS = [True, "2", None, [1.0]]


def write_mix(tmp_path, doc) -> str:
    p = tmp_path / "mix.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))  # nan / inf are written as YAML's .nan / .inf
    return str(p)


def base(demo_dir, **top) -> dict:
    ds = [{"name": n, "path": str(demo_dir / "demo" / n)} for n in ("agibot_g1", "agibot_g1_small")]
    return {"datasets": ds, **top}


def refused(path: str) -> list[str]:
    with pytest.raises(MixtureError) as err:
        load_mixture(path)
    return err.value.problems


@pytest.mark.parametrize("value", [*NOT_FINITE, -1, -1e-9, *NOT_NUMBERS], ids=repr)
def test_alpha_that_is_not_a_finite_number_ge_0_is_refused(demo_dir, tmp_path, value):
    assert refused(write_mix(tmp_path, base(demo_dir, alpha=value))) == [f"alpha: expected a finite number >= 0, got {value!r}"]


@pytest.mark.parametrize("value", [*NOT_FINITE, 0, -2, *NOT_NUMBERS], ids=repr)
def test_a_dataset_weight_that_is_not_a_finite_number_gt_0_is_refused(demo_dir, tmp_path, value):
    doc = base(demo_dir)
    doc["datasets"][1]["weight"] = value
    assert refused(write_mix(tmp_path, doc)) == [f"datasets[1].weight: expected a finite number > 0, got {value!r}"]


@pytest.mark.parametrize("group", ["arm_0", "grippers", "base"])
@pytest.mark.parametrize("value", [*NOT_FINITE, -0.5, *NOT_NUMBERS], ids=repr)
def test_a_loss_weight_that_is_not_a_finite_number_ge_0_is_refused(demo_dir, tmp_path, group, value):
    doc = base(demo_dir, loss_weights={group: value})
    assert refused(write_mix(tmp_path, doc)) == [f"loss_weights.{group}: expected a finite number >= 0, got {value!r}"]


@pytest.mark.parametrize("key, value, rule", [
    ("image_size", 30000, "an integer > 0 and <= 2048"),
    ("image_size", 2049, "an integer > 0 and <= 2048"),
    ("image_size", 256.0, "an integer > 0 and <= 2048"),
    ("image_size", math.inf, "an integer > 0 and <= 2048"),
    ("horizon", 10**6, "an integer > 0 and <= 1000"),
    ("horizon", math.nan, "an integer > 0 and <= 1000"),
    ("seed", -1, "an integer >= 0"),
    ("seed", 1.5, "an integer >= 0"),
], ids=str)
def test_sizes_past_their_cap_are_refused_before_any_allocation(demo_dir, tmp_path, key, value, rule):
    assert refused(write_mix(tmp_path, base(demo_dir, **{key: value}))) == [f"{key}: expected {rule}, got {value!r}"]


def test_the_largest_image_size_is_accepted(demo_dir, tmp_path):
    assert load_mixture(write_mix(tmp_path, base(demo_dir, image_size=2048))).image_size == 2048


def _supervised_groups(demo_dir, tmp_path) -> list[str]:
    from rhinovla_data.contract.schema import slot_space

    mix = load_mixture(write_mix(tmp_path, base(demo_dir)))
    space = slot_space()
    return sorted({space.slots[i].group for d in mix.datasets for i in d.sidecar["active_action_slots"]})


@pytest.mark.parametrize("others", [0.0, 1.0])
def test_a_mixture_whose_supervised_groups_all_weigh_0_is_refused(demo_dir, tmp_path, others):
    """Every loss weight 0 trained with loss exactly 0; so does 0 on the groups the data has (others: any weight)."""
    from rhinovla_data.contract.schema import slot_space

    space = slot_space()
    supervised = _supervised_groups(demo_dir, tmp_path)
    weights = {g: (0.0 if g in supervised else others) for g in space.groups if g != space.reserved_group}
    [problem] = refused(write_mix(tmp_path, base(demo_dir, loss_weights=weights)))
    assert problem.startswith(f"loss_weights: every slot group the mixture's actions supervise ({', '.join(supervised)}) has weight 0")


def test_one_supervised_group_with_weight_keeps_the_mixture(demo_dir, tmp_path):
    supervised = _supervised_groups(demo_dir, tmp_path)
    weights = {g: 0.0 for g in supervised}
    weights[supervised[0]] = 0.5
    assert load_mixture(write_mix(tmp_path, base(demo_dir, loss_weights=weights))).loss_weights[supervised[0]] == 0.5


@pytest.mark.parametrize("weights, alpha", [([1.0, math.nan], 0.43), ([1.0, math.inf], 0.43), ([1.0, -1.0], 0.43), ([1.0, 0.0], 0.43),
                                            ([1.0, 1.0], math.nan), ([1.0, 1.0], math.inf), ([1.0, 1.0], -0.1), ([1.0], 0.43)], ids=str)
def test_the_sampler_refuses_probabilities_it_cannot_draw_from(weights, alpha):
    with pytest.raises(ValueError):
        mixture_probabilities([100, 200], alpha, weights)
    with pytest.raises(ValueError):
        MixtureSampler([100, 200], alpha, weights)
    assert np.isclose(mixture_probabilities([100, 200], 0.43, [1.0, 1.0]).sum(), 1.0)


def test_the_train_and_mix_commands_name_a_nan_weight(demo_dir, tmp_path, capsys):
    doc = base(demo_dir)
    doc["datasets"][0]["weight"] = math.nan
    path = write_mix(tmp_path, doc)
    assert mix_main([path, "--dry-run"]) == 2
    assert "datasets[0].weight: expected a finite number > 0, got nan" in capsys.readouterr().err
    assert train_main(["--mix", path, "--preset", "tiny", "--max-steps", "1", "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    assert "datasets[0].weight: expected a finite number > 0, got nan" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


TRAIN_OPTIONS = {
    "--batch-size": (["0", "-1", "nan", "two"], "whole number >= 1"),
    "--max-steps": (["0", "-5"], "whole number >= 1"),
    "--save-every": (["0"], "whole number >= 1"),
    "--val-every": (["0"], "whole number >= 1"),
    "--stop-at": (["0"], "whole number >= 1"),
    "--workers": (["-1", "1.5"], "whole number >= 0"),
    "--warmup-steps": (["-1"], "whole number >= 0"),
    "--seed": (["-1"], "whole number >= 0"),
    "--instance": (["-3"], "whole number >= 0"),
    "--lr": (["0", "-1e-4", "nan", "inf", "-inf"], "finite number > 0"),
}
MIX_OPTIONS = {
    "--batch-size": (["0", "-2", "nan"], "whole number >= 1"),
    "--batches": (["0", "-1"], "whole number >= 1"),
    "--epoch-samples": (["0"], "whole number >= 1"),
    "--workers": (["-1"], "whole number >= 0"),
}


@pytest.mark.parametrize("command, option, value, rule", [
    *[("train", o, v, r) for o, (vals, r) in TRAIN_OPTIONS.items() for v in vals],
    *[("mix", o, v, r) for o, (vals, r) in MIX_OPTIONS.items() for v in vals],
])
def test_numeric_options_are_checked_when_parsed(tmp_path, capsys, command, option, value, rule):
    """`--batch-size 0` trained at the preset's batch size and exited 0; every such option exits 2 now."""
    argv = (["--mix", "configs/mix.yaml", "--out", str(tmp_path / "run")] if command == "train" else ["configs/mix.yaml"]) + [f"{option}={value}"]
    with pytest.raises(SystemExit) as code:
        (train_main if command == "train" else mix_main)(argv)
    assert code.value.code == 2
    assert f"argument {option}: expected a {rule}, got {value!r}" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
