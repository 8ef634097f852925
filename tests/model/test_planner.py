"""The planner API: loss terms, bad input, checkpoints, streaming, golden output, overfit."""

import os
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from conftest import make_model, tiny_config, tiny_vocab
from momworld.model import CheckpointError, ModelInputError, MomWorld, StreamingPlanner
from momworld.model.example_inputs import example_batch
from momworld.model.vocab import load_vocabulary, save_vocabulary

GOLDEN = Path(__file__).parent / "golden" / "tiny_forward.safetensors"


def test_loss_terms_and_total(model, batch):
    out = model.train()(batch)
    total, terms = model.loss(batch, out)
    expect = terms["percep"] + terms["plan"] + terms["world"] + terms["fm"] + terms["traj"]
    torch.testing.assert_close(total, expect)
    assert float(terms["percep"]) == 0.0  # the vector encoder has no perception heads
    assert {f"bce_{k}" for k in ("nc", "dac", "ttc", "ep", "ddc", "lk", "tlc")} <= set(terms)
    total.backward()
    assert model.fusion.gate_logit.grad is not None  # L_tau reaches the HARF gate
    assert model.vector_field.out.weight.grad.abs().sum() > 0


def test_missing_candidate_scores_skip_bce(model, batch):
    batch.targets.candidate_scores = None
    _, terms = model.train().loss(batch, model(batch))
    assert not any(k.startswith("bce_") for k in terms)
    assert float(terms["subscores_present"]) == 0.0 and terms["imitation"] > 0


def test_nan_and_wrong_shapes_name_the_field(model, batch):
    batch.inputs.current.agents[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="inputs.current.agents"):
        model(batch)
    other = example_batch(tiny_config("data.max_agents=5").data, 2)
    with pytest.raises(ModelInputError, match="data.max_agents"):
        model(other)
    batch = example_batch(model.config.data, 2)
    tg = batch.targets
    tg.trajectory, tg.eval_boxes = tg.trajectory[:, :4], tg.eval_boxes[:, :4]
    tg.eval_boxes_mask = tg.eval_boxes_mask[:, :4]
    with pytest.raises(ModelInputError, match="targets.trajectory"):
        model.loss(batch, model(batch))


def test_vocabulary_checks(cfg, tmp_path):
    with pytest.raises(ModelInputError, match="data.num_waypoints"):
        MomWorld(cfg, torch.zeros(cfg.model.scorer.num_candidates, 7, 3))
    with pytest.raises(ModelInputError, match="model.scorer.num_candidates"):
        MomWorld(cfg, torch.zeros(10, cfg.data.num_waypoints, 3))
    save_vocabulary(tiny_vocab(cfg), tmp_path / "v.npy")
    torch.testing.assert_close(load_vocabulary(tmp_path / "v.npy", 6), tiny_vocab(cfg))
    with pytest.raises(ModelInputError, match="T=6 waypoints.*data.num_waypoints is 40"):
        load_vocabulary(tmp_path / "v.npy", 40)


def test_checkpoint_round_trip_and_config_mismatch(cfg, batch, tmp_path):
    model = make_model(cfg, perturb=0.05).eval()
    path = tmp_path / "ckpt" / "model.safetensors"
    model.save(path)
    assert path.with_suffix(".json").exists()
    loaded = MomWorld.load(path).eval()
    assert loaded.config == cfg
    torch.testing.assert_close(loaded(batch).refined_plan, model(batch).refined_plan)
    with pytest.raises(CheckpointError, match="model.world.smd"):
        MomWorld.load(path, tiny_config("model.world.smd=false"))
    with pytest.raises(CheckpointError, match="not found"):
        MomWorld.load(tmp_path / "missing.safetensors")


def test_a_config_json_of_another_run_beside_the_weights_is_refused(tmp_path):
    cfg = tiny_config()
    path = tmp_path / "m.safetensors"
    make_model(cfg).save(path)
    other = tiny_config("data.history_interval=1.0")
    path.with_suffix(".json").write_text(other.to_json())  # same shapes, another time grid
    with pytest.raises(CheckpointError, match="data.history_interval"):
        MomWorld.load(path)


def test_streaming_keeps_previous_queries_and_resets(cfg):
    model = make_model(cfg, perturb=0.05).eval()
    frames = [example_batch(cfg.data, 1, seed=s).inputs.current for s in range(4)]
    planner = StreamingPlanner(model)
    planner.step(frames[0], time=0.0)
    assert planner.last_valid.tolist() == [0.0]
    plan = planner.step(frames[1], time=0.5)
    assert planner.last_valid.tolist() == [1.0]
    with torch.no_grad():
        q0, q1 = model.encode(frames[0]), model.encode(frames[1])
        expect = model.plan(frames[1], q1, q0, torch.ones(1)).refined_plan
    torch.testing.assert_close(plan, expect)
    planner.step(frames[2], time=1.7)  # interval violated
    assert planner.last_valid.tolist() == [0.0]
    planner.reset()
    plan = planner.step(frames[3], time=2.2)
    assert planner.last_valid.tolist() == [0.0]
    with torch.no_grad():
        q3 = model.encode(frames[3])
        torch.testing.assert_close(plan, model.plan(frames[3], q3, q3, torch.zeros(1)).refined_plan)


def _golden_outputs():
    cfg = tiny_config()
    model = make_model(cfg, seed=123, perturb=0.02).eval()
    with torch.no_grad():
        out = model(example_batch(cfg.data, 2, seed=7))
    return {"scores": out.scores, "memory": out.memory, "base_plan": out.base_plan,
            "refined_plan": out.refined_plan, "momentum": out.rollout.momentum}


def test_golden_forward_output():
    outputs = {k: v.contiguous() for k, v in _golden_outputs().items()}
    if os.environ.get("MOMWORLD_REGENERATE_GOLDEN") == "1":
        GOLDEN.parent.mkdir(exist_ok=True)
        save_file(outputs, str(GOLDEN))
    stored = load_file(str(GOLDEN))
    assert set(stored) == set(outputs)
    for k, v in outputs.items():
        torch.testing.assert_close(v, stored[k], atol=1e-4, rtol=1e-4, msg=f"golden {k}")


def _overfit_batch(data_dir, cfg):
    from momworld.data.collate import collate
    from momworld.data.dataset import MomWorldDataset

    ds = MomWorldDataset(data_dir, cfg.data)
    return collate([ds[i] for i in range(0, 4 * 17, 17)])


def test_tiny_overfits_synthetic_samples(data_dir):
    cfg = tiny_config("model.scorer.vocab_keep=1.0")
    batch = _overfit_batch(data_dir, cfg)
    # the vocabulary holds the experts' path; sub-score targets: 1 within 1 m of the expert
    vocab = torch.cat([tiny_vocab(cfg)[:-1], batch.targets.trajectory[:1]])
    dist = (vocab[None, :, :, :2] - batch.targets.trajectory[:, None, :, :2]).norm(dim=-1)
    close = (dist.max(-1).values < 1.0).float()  # (B, N)
    batch.targets.candidate_scores = close[..., None].expand(-1, -1, 7).contiguous()
    torch.manual_seed(0)
    model = MomWorld(cfg, vocab).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(150):
        total, _ = model.loss(batch, model(batch))
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(float(total.detach()))
    assert min(losses[-10:]) < losses[0] / 10, (losses[0], losses[-10:])
