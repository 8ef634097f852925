"""Every ablation flag changes the computation it names and nothing upstream of it: for the
same seed the parameters are identical and every earlier stage's output is equal."""

import pytest
import torch

from conftest import make_model, tiny_config

WORLD = "rollout"
MEMORY = "memory"
FLOW = "flow"
REFINE = "refine"

# override -> the first stage whose output must change
FLAGS = {
    "model.world.historical_variation=false": "initial",
    "model.world.smd_horizon_embedding=false": WORLD,
    "model.world.learned_retention=false": WORLD,
    "model.world.proposal=false": WORLD,
    "model.world.reset_gate=false": WORLD,
    "model.world.smd=false": WORLD,
    "model.memory.horizon_embedding=false": MEMORY,
    "model.memory.momentum_injection=false": MEMORY,
    "model.memory.temporal_aggregation=false": MEMORY,
    "model.flow.conditioning=none": FLOW,
    "model.flow.conditioning=p0": FLOW,
    "model.flow.conditioning=memory": FLOW,
    "model.flow.euler_steps=1": FLOW,
    "model.flow.euler_steps=8": FLOW,
    "model.refine.direct_replacement=true": REFINE,
    "model.refine.enabled=false": REFINE,
    "model.refine.residual_clip=false": REFINE,
    "model.refine.horizon_factor=false": REFINE,
    "model.refine.learned_gate=false": REFINE,
}
ORDER = ["initial", WORLD, MEMORY, FLOW, REFINE]


def _stages(out):
    return {
        "queries": out.scene_queries,
        "initial": out.rollout.initial.momentum,
        WORLD: out.rollout.latent,
        MEMORY: out.memory,
        "scores": out.scores,
        FLOW: out.flow_plan,
        REFINE: out.refined_plan,
    }


def _run(overrides, batch):
    model = make_model(tiny_config(*overrides), perturb=0.05).eval()
    with torch.no_grad():
        return model, model(batch)


@pytest.mark.parametrize("flag", list(FLAGS))
def test_flag_changes_only_its_computation(flag, batch):
    full_model, full = _run((), batch)
    model, out = _run((flag,), batch)
    for (k, a), b in zip(full_model.state_dict().items(), model.state_dict().values()):
        torch.testing.assert_close(a, b, msg=f"parameter {k} differs")
    first = ORDER.index(FLAGS[flag])
    a, b = _stages(full), _stages(out)
    torch.testing.assert_close(a["queries"], b["queries"])
    for stage in ORDER[:first]:
        torch.testing.assert_close(a[stage], b[stage], msg=f"{stage} changed")
    if first <= ORDER.index(MEMORY):
        assert not torch.allclose(a["scores"], b["scores"])
    else:
        torch.testing.assert_close(a["scores"], b["scores"])
    assert not torch.allclose(a[FLAGS[flag]], b[FLAGS[flag]]), f"{flag} changed nothing"


def test_no_lwr_keeps_initial_state():
    model = make_model(tiny_config("model.world.smd=false", "model.world.lwr=false"),
                       perturb=0.05)
    from momworld.model.example_inputs import example_batch

    out = model.eval()(example_batch(model.config.data, 2))
    z0 = out.rollout.initial.latent
    torch.testing.assert_close(out.rollout.latent, z0[:, None].expand_as(out.rollout.latent))


def test_no_smd_keeps_constant_momentum(batch):
    model = make_model(tiny_config("model.world.smd=false"), perturb=0.05).eval()
    out = model(batch)
    p0 = out.rollout.initial.momentum
    torch.testing.assert_close(out.rollout.momentum, p0[:, None].expand_as(out.rollout.momentum))
    dz = out.rollout.latent[:, 1] - out.rollout.latent[:, 0]
    torch.testing.assert_close(dz, 0.5 * model.world.momentum_to_latent(p0))


def test_everything_off_is_the_base_planner(batch):
    from momworld.config import ablation_rows

    base = ablation_rows()[0]
    model = make_model(tiny_config(*base.overrides), perturb=0.05).eval()
    out = model(batch)
    assert out.rollout is None and out.memory is None and out.flow_plan is None
    torch.testing.assert_close(out.refined_plan, out.base_plan)
    # candidate scoring on Q_t alone
    score = model.score(out.scene_queries, None, batch.inputs.current)
    torch.testing.assert_close(score.scores, out.scores)
    _, terms = model.train().loss(batch, model.train()(batch))
    assert float(terms["world"]) == 0 and float(terms["moflow"]) == 0
