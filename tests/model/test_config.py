import json

import pytest

from momworld.config import (PRESETS, ConfigError, MomWorldConfig, ablation_rows,
                             apply_overrides, preset_config)
from momworld.model.config import FlowConditioning


@pytest.mark.parametrize("name", list(PRESETS))
def test_presets_build_and_round_trip(name):
    cfg = preset_config(name)
    assert MomWorldConfig.from_json(cfg.to_json()) == cfg
    assert len(PRESETS[name]) <= 20  # small override sets, not copies


def test_navsim_matches_paper_table():
    cfg = preset_config("navsim")
    m, d = cfg.model, cfg.data
    assert (m.dim, m.ffn, m.heads, m.scorer.decoder_layers) == (256, 1024, 8, 3)
    assert m.scorer.num_candidates == 16384 and d.max_agents == 30
    assert (d.num_waypoints, d.waypoint_interval) == (40, 0.1)
    assert (d.rollout_steps, d.rollout_interval) == (40, 0.1)
    assert m.world.persistence_init == 0.9 and m.refine.clip_delta == 2.0
    assert m.refine.gate_init == -4.0 and m.flow.euler_steps == 4 and m.flow.pos_scale == 50


def test_overrides_convert_types():
    cfg = apply_overrides(MomWorldConfig(), [
        "model.scorer.num_candidates=2048", "model.world.smd=false", "model.world.lwr=no",
        "model.flow.conditioning=P0", "model.refine.clip_delta=1.5",
        "model.scorer.subscore_weights=1,1,1,1,1,1,1", "train.lr=1e-3"])
    assert cfg.model.scorer.num_candidates == 2048
    assert cfg.model.world.smd is False and cfg.model.world.lwr is False
    assert cfg.model.flow.conditioning is FlowConditioning.P0
    assert cfg.model.refine.clip_delta == 1.5 and cfg.train.lr == 1e-3
    assert cfg.model.scorer.subscore_weights == (1.0,) * 7


@pytest.mark.parametrize("override, match", [
    ("model.nope=1", "unknown config key 'model.nope'"),
    ("model.dim=abc", "model.dim='abc'"),
    ("model.world.smd=maybe", "model.world.smd"),
    ("model.flow.conditioning=wings", "choose one of none, p0, memory, both"),
    ("model.dim", "expected key=value"),
    ("model.dim=30", "divisible"),
    ("model.world.fwm=false", "model.world.lwr=true needs model.world.fwm=true"),
])
def test_bad_overrides_name_the_field(override, match):
    with pytest.raises(ConfigError, match=match):
        apply_overrides(MomWorldConfig(), [override])


def test_unknown_preset_and_keys():
    with pytest.raises(ConfigError, match="unknown preset"):
        preset_config("mars")
    data = json.loads(MomWorldConfig().to_json())
    data["model"]["wings"] = 2
    with pytest.raises(ConfigError, match="model.wings"):
        MomWorldConfig.from_dict(data)


def test_every_ablation_row_is_a_valid_config():
    rows = ablation_rows()
    assert {r.table for r in rows} == {"component", "molwm", "moflow"}
    for row in rows:
        cfg = preset_config("tiny", row.overrides)
        assert isinstance(cfg, MomWorldConfig)
    base = preset_config("tiny", rows[0].overrides).model
    assert not base.world.fwm and not base.flow.enabled and not base.refine.enabled
    names = [r.name for r in rows if r.table == "component"]
    assert names == ["base", "+FWM", "+LWR", "+SMD", "+MGRF", "+HARF (full)"]
