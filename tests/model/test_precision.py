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
def test_bf16_scores_differ_in_rounding_only(cfg, batch):
    model = make_model(cfg, seed=1, perturb=0.05).eval()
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
