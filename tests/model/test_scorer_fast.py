"""The chunked inference decoder: bitwise the plain forward in fp32 (any chunk size, any
batch), its cached first-layer queries invalidated with the weights, and the plain path kept
wherever gradients are on."""

import dataclasses

import pytest
import torch

from conftest import make_model, tiny_config
from momworld.model.encoder import ego_status_features
from momworld.model.example_inputs import example_batch
from momworld.model.scorer import aggregate_score


def _scene(model, batch_size, seed=0):
    inputs = example_batch(model.config.data, batch_size, seed=seed).inputs
    with torch.no_grad():
        q, prev = model.encode(inputs.current), model.encode(inputs.history)
        _, memory = model.imagine(q, prev, inputs.history_valid)
    context = q if memory is None else torch.cat([q, memory], dim=1)
    return context, ego_status_features(inputs.current)


def test_chunks_cover_every_row_and_are_never_small():
    from momworld.model.decoder_inference import _chunk_starts

    assert _chunk_starts(700, 768) == [0]
    assert _chunk_starts(4096, 1024) == [0, 1024, 2048, 3072]
    assert _chunk_starts(2000, 768) == [0, 768, 1024]  # last: rows 1024..1999
    for bad in (8, 512, 1000):
        with pytest.raises(ValueError, match="inference_chunk"):
            tiny_config(f"model.scorer.inference_chunk={bad}")


def _with_chunk(model, chunk):
    model.scorer.cfg = dataclasses.replace(model.scorer.cfg, inference_chunk=chunk)
    return model


def _plain_logits(model, context, status):
    """The plain forward of every layer on all N candidates at once."""
    with torch.no_grad():
        e = model.scorer.candidate_features(model.vocab)
        return model.scorer._decode(e, context, status)


def _fast_logits(model, context, status):
    with torch.no_grad():
        index = torch.arange(model.vocab.shape[0])
        return model.scorer._decode_inference(model.vocab, index, context, status)[0]


@pytest.mark.parametrize("batch_size", [1, 3])
@pytest.mark.parametrize("chunk", [768, 1024])
def test_chunked_fp32_is_bitwise_the_plain_forward(batch_size, chunk):
    """N 2000: three chunks of 768 (the last one overlapping), two of 1024 (a ragged end)."""
    cfg = tiny_config("model.scorer.num_candidates=2000")
    model = _with_chunk(make_model(cfg, seed=3, perturb=0.05).eval(), chunk)
    context, status = _scene(model, batch_size)
    assert torch.equal(_fast_logits(model, context, status),
                       _plain_logits(model, context, status))


@pytest.mark.parametrize("batch_size", [1, 2])
def test_chunked_fp32_bitwise_at_sumo_width(batch_size):
    """The sumo-6s widths (D 128, FFN 512, 4 heads, 3 layers), 1,800 candidates."""
    cfg = tiny_config("model.dim=128", "model.ffn=512", "model.scorer.num_candidates=1800",
                      "model.scorer.decoder_layers=3", "model.scorer.inference_chunk=768")
    model = make_model(cfg, seed=5, perturb=0.02).eval()
    context, status = _scene(model, batch_size, seed=2)
    assert torch.equal(_fast_logits(model, context, status),
                       _plain_logits(model, context, status))


def test_model_forward_scores_bitwise_and_index_rows(cfg, batch):
    model = make_model(cfg, seed=1, perturb=0.05).eval()
    with torch.no_grad():
        out = model(batch)
    context = torch.cat([out.scene_queries, out.memory], dim=1)
    plain = _plain_logits(model, context, ego_status_features(batch.inputs.current))
    scores = aggregate_score(plain[..., 0], plain[..., 1:], cfg.model.scorer.imitation_weight)
    assert torch.equal(out.scores, scores)
    assert torch.equal(out.score.best, scores.argmax(-1))
    context, status = _scene(model, 2)
    index = torch.tensor([5, 0, 63, 17])
    with torch.no_grad():  # a subset of rows: other (small) kernels, so close, not bitwise
        sub = model.scorer(model.vocab, context, status, index)
        full = model.scorer(model.vocab, context, status, torch.arange(64))
    torch.testing.assert_close(sub.subscore_logits, full.subscore_logits[:, index])
    assert sub.best.tolist() == index[sub.scores.argmax(-1)].tolist()


def test_first_layer_query_cache_follows_the_weights(cfg):
    model = make_model(cfg, seed=2, perturb=0.05).eval()
    context, status = _scene(model, 2)
    before = _fast_logits(model, context, status)
    with torch.no_grad():
        model.scorer.decoder[0].cross_attn.in_proj_weight[:4].mul_(3.0)  # W_q rows only
    after = _fast_logits(model, context, status)
    assert not torch.equal(before, after)
    assert torch.equal(after, _plain_logits(model, context, status))


def test_gradients_use_the_plain_path(cfg, batch):
    model = make_model(cfg).eval()
    out = model(batch)  # grad enabled: differentiable
    out.scores.sum().backward()
    assert model.scorer.decoder[0].ffn[0].weight.grad is not None


def test_score_offset_is_added_to_every_scene_and_ranks(cfg):
    """The imitation prior's correction enters as an offset (N,) of S: bitwise S + offset on
    the scored rows, and the plan is the argmax of the corrected S."""
    model = make_model(cfg, seed=6, perturb=0.05).eval()
    context, status = _scene(model, 2)
    index = torch.arange(model.vocab.shape[0])
    offset = torch.linspace(-3.0, 3.0, model.vocab.shape[0])
    with torch.no_grad():
        plain = model.scorer(model.vocab, context, status, index)
        shifted = model.scorer(model.vocab, context, status, index, offset)
    assert torch.equal(shifted.scores, plain.scores + offset)
    assert torch.equal(shifted.best, (plain.scores + offset).argmax(-1))
