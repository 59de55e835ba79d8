from __future__ import annotations

import json

import pytest

from rhinovla_cli.model import main
from rhinovla_model.config import ConfigError, ExpertConfig, ModelConfig, get_preset
from rhinovla_model.info import count_params


def test_full_preset_sizes_follow_spec_section_6():
    c = get_preset("full")
    t, v, e = c.text, c.vision, c.expert
    assert (t.num_hidden_layers, t.hidden_size, t.intermediate_size, t.num_attention_heads, t.num_key_value_heads, t.head_dim) == (28, 2048, 6144, 16, 8, 128)
    assert (v.depth, v.hidden_size, v.intermediate_size, v.num_heads, v.patch_size, v.spatial_merge_size) == (24, 1024, 4096, 16, 16, 2)
    assert (e.num_layers, e.hidden_size, e.intermediate_size, e.num_heads, e.num_kv_heads, e.head_dim, e.horizon, e.slot_dim) == (18, 1024, 3072, 16, 8, 128, 30, 72)
    assert c.image_tokens == 64 and c.first_kv_layer == 10  # expert layer j reads backbone layer 10 + j


def test_full_preset_parameter_counts_on_meta():
    n = count_params("full")
    assert abs(n["vlm_params"] / 2.13e9 - 1) < 0.03, n
    assert abs(n["action_expert_params"] / 0.40e9 - 1) < 0.05, n
    assert n["total_params"] == n["vlm_params"] + n["action_expert_params"]


def test_info_cli_json(capsys):
    assert main(["info", "--preset", "tiny", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["preset"] == "tiny" and d["vlm_params"] > 0 and d["action_expert_params"] > 0


def test_config_round_trip_and_presets_are_frozen():
    c = get_preset("tiny")
    assert ModelConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    with pytest.raises(AttributeError):
        c.preset = "x"  # type: ignore[misc]
    with pytest.raises(ConfigError, match="unknown preset 'huge'; known presets: full, tiny"):
        get_preset("huge")


def test_expert_kv_width_must_match_the_backbone():
    with pytest.raises(ConfigError, match="expert KV width 4x128 != backbone KV width 8x128"):
        ModelConfig(preset="bad", expert=ExpertConfig(num_kv_heads=4, num_heads=16))
