"""The imitation prior (accumulated by the training loss) and the inference-time prior
correction of the candidate score (model.scorer.prior_correction)."""

from __future__ import annotations

import torch
from safetensors.torch import load_file, save_file

from momworld.model.io import load_model
from momworld.model.scorer import imitation_target

from conftest import make_model, tiny_config


def _example(cfg, seed=0):
    from momworld.model.example_inputs import example_batch

    return example_batch(cfg.data, batch_size=3, num_candidates=cfg.model.scorer.num_candidates,
                         seed=seed)


def test_the_training_loss_accumulates_the_mean_imitation_target():
    cfg = tiny_config()
    model = make_model(cfg)
    assert model.imitation_prior_excess() is None  # nothing seen yet: no correction
    batches = [_example(cfg, seed) for seed in (0, 1)]
    model.train()
    for b in batches:
        model.loss(b, model(b))
    model.eval()
    model.loss(batches[0], model(batches[0]))  # validation adds nothing
    expert = torch.cat([b.targets.trajectory for b in batches])
    want = imitation_target(model.vocab, expert, cfg.model.scorer.imitation_sigma, 1).mean(0)
    assert float(model.imitation_prior_count) == 6
    torch.testing.assert_close(model.imitation_prior_sum / 6, want.double(), rtol=1e-5, atol=1e-7)
    n = want.shape[0]
    excess = torch.log(n * want / want.sum()).clamp(min=0)  # common entries only
    torch.testing.assert_close(model.imitation_prior_excess(), excess, rtol=1e-5, atol=1e-5)
    assert (excess > 0).any() and (excess == 0).any()


def test_the_correction_subtracts_w_tau_log_prior_and_moves_the_plan():
    plain_cfg = tiny_config("model.scorer.imitation_weight=2")
    cfg = tiny_config("model.scorer.imitation_weight=2", "model.scorer.prior_correction=0.5")
    plain = make_model(plain_cfg, perturb=0.05).eval()
    corrected = make_model(cfg, perturb=0.05).eval()
    batch = _example(cfg)
    n = cfg.model.scorer.num_candidates
    with torch.no_grad():
        before = plain(batch.inputs).score
        top = int(before.best[0])
        for m in (plain, corrected):  # every training target on the first scene's plan
            m.imitation_prior_sum.zero_()[top] = 10.0
            m.imitation_prior_count.fill_(10.0)
        after = corrected(batch.inputs).score
        unchanged = plain(batch.inputs).score  # tau = 0: the paper's score, prior or not
    torch.testing.assert_close(unchanged.scores, before.scores)
    excess = corrected.imitation_prior_excess()
    assert abs(float(excess[top]) - float(torch.log(torch.tensor(float(n))))) < 1e-5
    assert float(excess.abs().sum() - excess[top]) == 0.0  # the rare entries are not promoted
    torch.testing.assert_close(after.scores, before.scores - 2 * 0.5 * excess)
    torch.testing.assert_close(after.best, after.scores.argmax(-1))
    # the frequent entry lost 2 x 0.5 x log N against every other one
    gap = before.scores[0, top] - before.scores[0].topk(2).values[1]
    assert (int(after.best[0]) != top) == bool(gap < float(torch.log(torch.tensor(float(n)))))


def test_a_checkpoint_without_the_prior_loads_with_no_correction(tmp_path):
    cfg = tiny_config("model.scorer.prior_correction=1")
    model = make_model(cfg)
    model.imitation_prior_sum.fill_(1.0)
    model.imitation_prior_count.fill_(4.0)
    path = tmp_path / "m.safetensors"
    model.save(path)
    assert float(load_model(path).imitation_prior_count) == 4.0  # saved with the weights
    state = load_file(str(path))
    meta = __import__("safetensors").safe_open(str(path), "pt").metadata()
    for key in ("imitation_prior_sum", "imitation_prior_count"):
        del state[key]
    save_file(state, str(path), metadata=meta)
    old = load_model(path)
    assert old.imitation_prior_excess() is None
