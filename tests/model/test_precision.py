"""Reduced-precision inference of the candidate decoder: the flag, where it is allowed, and
that bf16 changes the arithmetic but not the ranking of a clear-cut scene."""

import json

import pytest
import torch
from typer.testing import CliRunner

from conftest import make_model, tiny_config
from momworld.cli.main import app
from momworld.model.config import Precision
from momworld.model.precision import cpu_has_fast_bf16, precision_supported, with_precision

needs_bf16 = pytest.mark.skipif(not cpu_has_fast_bf16(), reason="no AMX / AVX-512-BF16")


def test_precision_is_a_config_field_with_fp32_default():
    assert tiny_config().model.scorer.precision == Precision.FP32
    assert tiny_config("model.scorer.precision=bf16").model.scorer.precision == Precision.BF16


def test_precision_supported_by_device():
    assert precision_supported("fp32", "cpu") is None
    assert "GPU" in precision_supported("fp16", "cpu")
    assert (precision_supported("bf16", "cpu") is None) == cpu_has_fast_bf16()


@needs_bf16
def test_bf16_scores_differ_in_rounding_only(batch):
    # no fp32 rescoring: every score is the bf16 decoder's
    model = make_model(tiny_config("model.scorer.rescore_top=0"), seed=1, perturb=0.05).eval()
    with torch.no_grad():
        fp32 = model(batch)
        with_precision(model, "bf16")
        bf16 = model(batch)
    assert model.config.model.scorer.precision == Precision.BF16
    assert bf16.scores.dtype == torch.float32
    assert not torch.equal(fp32.scores, bf16.scores)  # it did run in bf16
    torch.testing.assert_close(bf16.score.subscore_logits, fp32.score.subscore_logits,
                               atol=0.05, rtol=0.05)
    with_precision(model, "fp32")
    with torch.no_grad():
        assert torch.equal(model(batch).scores, fp32.scores)


@needs_bf16
def test_bf16_shortlist_covering_the_vocabulary_is_rescored_in_fp32(cfg, batch):
    # the default shortlist (>= 768 rows on CPU) holds all 64 candidates of the tiny preset:
    # every one is rescored in fp32, so the scores are the fp32 ones
    model = make_model(cfg, seed=1, perturb=0.05).eval()
    assert model.config.model.scorer.rescore_top >= cfg.model.scorer.num_candidates
    with torch.no_grad():
        fp32 = model(batch)
        with_precision(model, "bf16")
        bf16 = model(batch)
    torch.testing.assert_close(bf16.scores, fp32.scores, atol=1e-5, rtol=1e-5)
    assert torch.equal(bf16.score.best, fp32.score.best)


@needs_bf16
def test_bench_planner_reports_precision():
    result = CliRunner().invoke(app, ["bench", "planner", "--preset", "tiny", "--repeats", "1",
                                      "--threads", "1", "--precision", "bf16"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output.strip().splitlines()[-1])["precision"] == "bf16"


def test_bench_planner_rejects_fp16_on_cpu():
    result = CliRunner().invoke(app, ["bench", "planner", "--preset", "tiny", "--precision",
                                      "fp16"])
    assert result.exit_code != 0
    assert "fp16 inference is for GPUs" in result.output + str(result.exception)


def _shortlisted(cfg_args, top, batch_size=2, seed=4):
    """fp32 and bf16-shortlist outputs of one model on `batch_size` random scenes (bf16 runs
    on any CPU: emulated where the CPU lacks it, slower but the same arithmetic)."""
    from momworld.model.example_inputs import example_batch

    cfg = tiny_config(*cfg_args, f"model.scorer.rescore_top={top}")
    model = make_model(cfg, seed=seed, perturb=0.05).eval()
    batch = example_batch(cfg.data, batch_size, seed=seed)
    with torch.no_grad():
        fp32 = model(batch)
        with_precision(model, "bf16")
        short = model(batch)
        model.scorer.cfg = type(model.scorer.cfg)(**{**model.scorer.cfg.__dict__,
                                                     "rescore_top": 0})
        pure = model(batch)
    return fp32, short, pure


@pytest.mark.parametrize("seed", [4, 5])
def test_bf16_shortlist_rescores_its_rows_bitwise_in_fp32(seed):
    """N 2000, one scene (as deployed), shortlist 700 -> 768 rows: those rows carry fp32's
    logits bit for bit, the others bf16's; the plan is the best shortlisted row by fp32
    score, so fp32's own choice whenever that is in the shortlist. (fp32 itself rounds a
    scene differently alone and in a batch, ~3e-7: bitwise is per batch size.)"""
    fp32, short, pure = _shortlisted(["model.scorer.num_candidates=2000"], top=700,
                                     batch_size=1, seed=seed)
    full, mixed = fp32.score.subscore_logits[0], short.score.subscore_logits[0]
    exact = (mixed == full).all(-1)  # (N,) rows equal to fp32's
    approx = (pure.score.subscore_logits[0] == mixed).all(-1)
    assert int(exact.sum()) == 768  # 700 rounded up to an aligned chunk
    assert not approx[exact].any() and approx[~exact].all()
    rows = exact.nonzero()[:, 0]
    assert set(pure.scores[0].topk(768).indices.tolist()) == set(rows.tolist())
    assert short.score.best[0] in rows
    assert fp32.scores[0][short.score.best[0]] == fp32.scores[0][rows].max()
    if fp32.score.best[0] in rows:
        assert short.score.best[0] == fp32.score.best[0]


def test_bf16_shortlist_in_a_batch_chooses_per_scene():
    fp32, short, pure = _shortlisted(["model.scorer.num_candidates=2000"], top=768,
                                     batch_size=3)
    for b in range(3):
        rows = pure.scores[b].topk(768).indices
        torch.testing.assert_close(short.score.subscore_logits[b, rows],
                                   fp32.score.subscore_logits[b, rows], rtol=1e-5, atol=1e-5)
        assert short.score.best[b] in rows


def test_shortlist_covering_the_vocabulary_is_plain_fp32():
    fp32, short, _ = _shortlisted(["model.scorer.num_candidates=64"], top=768, batch_size=3)
    assert torch.equal(short.scores, fp32.scores)
    assert torch.equal(short.score.best, fp32.score.best)


def test_rescore_top_is_validated():
    with pytest.raises(ValueError, match="rescore_top"):
        tiny_config("model.scorer.rescore_top=-1")
