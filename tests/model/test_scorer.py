"""Candidate scoring (Eq. app_candidate_score), plan losses (PROTOCOLS.md section 4), the
inference cache and vocabulary dropout."""

import math

import pytest
import torch

from conftest import make_model
from momworld.data.batch import SubScore
from momworld.model.scorer import aggregate_score, imitation_target, plan_loss


def test_aggregate_score_exact_coefficients():
    imi = torch.tensor([[0.3, -1.0, 2.0]])
    sub = torch.randn(1, 3, 7)
    s = aggregate_score(imi, sub)
    pi = torch.softmax(imi, -1)[0, 1]
    p = torch.sigmoid(sub[0, 1])
    n = {k: p[k] for k in SubScore}
    expect = (0.03 * math.log(pi) + 0.10 * math.log(n[SubScore.TLC])
              + 0.10 * math.log(n[SubScore.NC]) + 0.90 * math.log(n[SubScore.DAC])
              + 0.20 * math.log(n[SubScore.DDC])
              + 6.0 * math.log(7 * n[SubScore.TTC] + 7 * n[SubScore.EP] + 3 * n[SubScore.LK]))
    assert float(s[0, 1]) == pytest.approx(float(expect), rel=1e-5)


def test_aggregate_score_takes_the_preset_weights():
    imi = torch.tensor([[0.3, -1.0, 2.0]])
    sub = torch.randn(1, 3, 7)
    w = (3.0, 2.0, 5.0, 0.5, 1.5)
    s = aggregate_score(imi, sub, 4.0, w)
    log_pi = torch.log_softmax(imi, -1)[0, 2]
    p = torch.sigmoid(sub[0, 2])
    expect = (4.0 * log_pi + 3.0 * torch.log(p[SubScore.TLC]) + 2.0 * torch.log(p[SubScore.NC])
              + 5.0 * torch.log(p[SubScore.DAC]) + 0.5 * torch.log(p[SubScore.DDC])
              + 1.5 * torch.log(7 * p[SubScore.TTC] + 7 * p[SubScore.EP] + 3 * p[SubScore.LK]))
    assert float(s[0, 2]) == pytest.approx(float(expect), rel=1e-5)
    # a gate weighted up moves the pick away from the entry that head rates unsafe
    imi = torch.tensor([[1.0, 0.0]])
    sub = torch.full((1, 2, 7), 4.0)
    sub[0, 0, SubScore.DAC] = -0.5  # entry 0: imitation's favourite, p(DAC) 0.38
    assert int(aggregate_score(imi, sub, 4.0).argmax()) == 0
    assert int(aggregate_score(imi, sub, 4.0, (0.1, 0.1, 9.0, 0.2, 6.0)).argmax()) == 1


def test_model_scores_with_its_config_weights(cfg, batch):
    from dataclasses import replace

    weights = (1.0, 2.0, 3.0, 4.0, 0.5)
    scorer = replace(cfg.model.scorer, score_weights=weights)
    other = replace(cfg, model=replace(cfg.model, scorer=scorer))
    model = make_model(other, seed=1).eval()
    with torch.no_grad():
        out = model(batch)
    expect = aggregate_score(out.score.imitation_logits, out.score.subscore_logits,
                             scorer.imitation_weight, weights)
    torch.testing.assert_close(out.scores, expect)
    assert torch.equal(out.score.best, expect.argmax(-1))


def test_score_weights_are_checked():
    from momworld.model.config import ScorerConfig

    with pytest.raises(ValueError, match="score_weights needs 5 values"):
        ScorerConfig(score_weights=(1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="score_weights needs 5 values"):
        ScorerConfig(score_weights=(1.0, -1.0, 1.0, 1.0, 1.0))


def test_imitation_target_uses_half_second_grid():
    cands = torch.zeros(2, 4, 3)
    cands[1, 1, 0] = 1.0  # differs only at waypoint index 1 (0.5 s when interval is 0.25)
    expert = torch.zeros(1, 4, 3)
    t = imitation_target(cands, expert, sigma=0.5, stride=2)  # uses waypoints 1 and 3
    torch.testing.assert_close(t[0], torch.softmax(torch.tensor([0.0, -1.0 / 0.5]), 0))
    t = imitation_target(cands, expert, sigma=0.5, stride=4)  # waypoint 3 only: no difference
    torch.testing.assert_close(t[0], torch.tensor([0.5, 0.5]))


def test_plan_loss_binarises_nc_and_ddc_and_weights():
    from momworld.model.scorer import ScoreOutput

    logits = torch.zeros(1, 2, 7)
    out = ScoreOutput(torch.arange(2), torch.zeros(1, 2), logits, torch.zeros(1, 2),
                      torch.zeros(1, dtype=torch.long))
    scores = torch.full((1, 2, 7), 0.5)
    terms = plan_loss(out, torch.zeros(2, 3, 3), torch.zeros(1, 3, 3), scores,
                      (3, 3, 4, 2, 1, 2, 3), 0.5, 1)
    ln2 = math.log(2)
    # zero logits: BCE = ln 2 whatever the target; check the weights
    assert float(terms["bce_ttc"]) == pytest.approx(4 * ln2)
    logits[..., SubScore.NC] = 5.0  # confident "1": a 0.5 target binarised to 0 is expensive
    logits[..., SubScore.DAC] = 5.0
    terms = plan_loss(out, torch.zeros(2, 3, 3), torch.zeros(1, 3, 3), scores,
                      (3, 3, 4, 2, 1, 2, 3), 0.5, 1)
    bce_one = -math.log(1 - torch.sigmoid(torch.tensor(5.0)).item())
    assert float(terms["bce_nc"]) == pytest.approx(3 * bce_one, rel=1e-4)
    half = 0.5 * (bce_one - math.log(torch.sigmoid(torch.tensor(5.0)).item()))
    assert float(terms["bce_dac"]) == pytest.approx(3 * half, rel=1e-4)  # DAC not binarised
    assert "bce_nc" not in plan_loss(out, torch.zeros(2, 3, 3), torch.zeros(1, 3, 3), None,
                                     (1,) * 7, 0.5, 1)


def test_candidate_features_cached_at_inference(cfg, batch):
    model = make_model(cfg).eval()
    calls = []
    orig = model.scorer._embed
    model.scorer._embed = lambda v: calls.append(1) or orig(v)
    first = model(batch).scores
    second = model(batch).scores
    assert len(calls) == 1
    torch.testing.assert_close(first, second)
    with torch.no_grad():  # a weight change invalidates the cache
        model.scorer.candidate_encoder[0].weight.mul_(1.5)
    third = model(batch).scores
    assert len(calls) == 2 and not torch.allclose(first, third)
    model.train()
    model.eval()
    model(batch)
    assert len(calls) == 3


def test_vocabulary_dropout_keeps_half_in_training(cfg, batch):
    model = make_model(cfg).train()
    out = model(batch)
    n = cfg.model.scorer.num_candidates
    assert out.score.candidate_index.shape == (n // 2,)
    assert out.scores.shape == (3, n // 2)
    assert set(out.score.best.tolist()) <= set(out.score.candidate_index.tolist())
    model.eval()
    assert model(batch).scores.shape == (3, n)


def test_base_plan_is_argmax_row(cfg, batch):
    model = make_model(cfg, perturb=0.05).eval()
    out = model(batch)
    best = out.scores.argmax(-1)
    torch.testing.assert_close(out.base_plan, model.vocab[best])
    assert out.subscore_probs.shape == (3, cfg.model.scorer.num_candidates, 7)
