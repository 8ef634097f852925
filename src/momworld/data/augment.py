"""Training-sample augmentation: left-right mirroring of a sample together with its map
(`data.augment.mirror`) and ego-pose perturbation with a return to the logged path
(`data.augment.perturb`).

A sample is mirrored about the x axis of its ego frame: every y coordinate, heading, lateral
velocity / acceleration and the yaw rate change sign, lane polylines keep their direction of
travel and their attributes (speed limit, width, route flag, light state: each light stays on
its own polyline), the route commands LEFT and RIGHT swap. Every observation of a sample is in
the ego frame of its own step, and mirroring each about its own x axis is the same as mirroring
the whole world about a line and re-encoding it, so the history, the future observations and
the targets stay consistent with each other. The world the mirrored sample shows drives on the
LEFT (the ego keeps its lane, which now lies left of the oncoming traffic): the augmentation
teaches left-hand traffic as well, which is the price of doubling the geometry the planner sees.

The cached candidate sub-scores (`targets/`) belong to the vocabulary entries in the unmirrored
scene: candidate k of the mirrored sample takes the scores of the entry nearest to k's mirror
image (`mirror_index`; exact for a mirror-symmetric vocabulary, `mirror_residual` says how far
from it a vocabulary is).

Perturbation (ChauffeurNet-style recovery samples, Bansal et al. 2018): the expert of the
logs stays on its lane centre, so plain imitation never shows how to come back to it.
`perturbed_scene` moves the logged ego at step t by `lateral` metres across its heading and
turns it by `heading` radians (velocity and acceleration turn with it: the same motion state
at another pose); over the next `return_time` seconds the offset e(tau) decays to 0 as a cubic
Hermite blend with e(0) = lateral, de/dtau(0) = v(0) tan(heading) and e = de/dtau = 0 at
`return_time`, each future pose is the logged one moved by e(tau) across the logged heading
and turned by atan2(de/dtau, v(tau)) (the direction of the blended path; v the logged speed),
so the future rejoins the logged one smoothly and equals it from `return_time` on. Steps
before t (the history frame) stay as logged: the ego drifted during the last interval. The
sample is then built from this scene by the dataset's own code (`MomWorldDataset.perturbed`),
so every input (agents, map, lights, route, ego status) and every target is in the perturbed
ego frame. The yaw rate stays as logged. The cached candidate sub-scores belong to the
unperturbed start: a perturbed sample marks them invalid (`SampleTargets.
candidate_scores_valid`) and the sub-score loss leaves it out.

A `longitudinal` offset (`data.augment.perturb_longitudinal`, off by default) also moves the
ego along its heading: e_lon(tau) decays from `longitudinal` to 0 over `return_time` with zero
rate at both ends, so the ego starts at the logged speed, closer to (or farther from) what is
ahead, and its future falls back to the logged one by driving slower (or faster) by
de_lon/dtau; velocity follows the new speed along the path. Acceleration and yaw rate stay as
logged (the ego's past motion), so the input does not hint at the braking to come. A start
whose moved box would overlap an agent at t is not made.

Glossary: N vocabulary entries, T waypoints.
"""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np

from momworld.data.batch import EgoStatusIndex, FutureAgentIndex, FutureEgoIndex, TrajIndex
from momworld.data.collate import Sample, SampleInputs, SampleMetaArrays, SampleTargets
from momworld.data.features import ObservationArrays
from momworld.data.geometry import rotate, wrap_angle
from momworld.data.schema import AgentIndex, Command, EgoIndex, Scene

__all__ = ["mirror_index", "mirror_observation", "mirror_residual", "mirror_sample",
           "perturbation_draw", "perturbation_offsets", "perturbed_scene", "recovery_draw"]

_SWAP_COMMAND = np.array([int(Command.RIGHT), int(Command.STRAIGHT), int(Command.LEFT),
                          int(Command.UNKNOWN)], np.int64)
assert [int(c) for c in Command] == [0, 1, 2, 3]


def _negate(array: np.ndarray, columns) -> np.ndarray:
    out = array.copy()
    out[..., list(columns)] = -out[..., list(columns)]
    return out


def mirror_observation(obs: ObservationArrays) -> ObservationArrays:
    """One observation (any leading dims) mirrored about its ego frame's x axis."""
    return ObservationArrays(
        agents=_negate(obs.agents, (AgentIndex.Y, AgentIndex.HEADING, AgentIndex.VY)),
        agent_types=obs.agent_types.copy(),
        agent_mask=obs.agent_mask.copy(),
        map_points=_negate(obs.map_points, (1,)),
        map_attrs=obs.map_attrs.copy(),
        map_mask=obs.map_mask.copy(),
        ego_status=_negate(obs.ego_status, (EgoStatusIndex.VY, EgoStatusIndex.AY,
                                            EgoStatusIndex.YAW_RATE)),
        command=_SWAP_COMMAND[obs.command])


def mirror_index(vocab: np.ndarray) -> np.ndarray:
    """(N,) int64: for each entry k of an (N, T, 3) vocabulary the entry nearest (mean
    waypoint distance) to k's mirror image (x, -y, -heading)."""
    xy = np.asarray(vocab, np.float64)[..., :2]
    mirrored = xy * np.array([1.0, -1.0])
    d = np.linalg.norm(mirrored[:, None] - xy[None], axis=-1).mean(-1)  # (N, N)
    return np.argmin(d, axis=1).astype(np.int64)


def mirror_residual(vocab: np.ndarray, index: np.ndarray | None = None) -> float:
    """Mean over entries of the mean waypoint distance (m) between an entry's mirror image and
    the entry `mirror_index` substitutes for it (0 for a mirror-symmetric vocabulary)."""
    xy = np.asarray(vocab, np.float64)[..., :2]
    index = mirror_index(vocab) if index is None else index
    return float(np.linalg.norm(xy * np.array([1.0, -1.0]) - xy[index], axis=-1).mean())


def mirror_sample(sample: Sample, index: np.ndarray | None = None) -> Sample:
    """A sample mirrored left-right with its map (module docstring). `index`: the vocabulary's
    `mirror_index`, needed when the sample carries candidate sub-scores."""
    t = sample.targets
    scores = t.candidate_scores
    if scores is not None:
        if index is None:
            raise ValueError("mirror_sample: the sample has candidate sub-scores; pass the "
                             "vocabulary's mirror_index")
        scores = scores[index]
    targets = SampleTargets(
        trajectory=_negate(t.trajectory, (TrajIndex.Y, TrajIndex.HEADING)),
        future_observations=mirror_observation(t.future_observations),
        future_ego=_negate(t.future_ego, (FutureEgoIndex.Y, FutureEgoIndex.HEADING)),
        future_agents=_negate(t.future_agents, (FutureAgentIndex.Y, FutureAgentIndex.HEADING,
                                                FutureAgentIndex.VY)),
        future_presence=t.future_presence.copy(),
        eval_boxes=_negate(t.eval_boxes, (1, 2)),  # x, y, heading, length, width
        eval_boxes_mask=t.eval_boxes_mask.copy(),
        candidate_scores=scores,
        candidate_scores_valid=t.candidate_scores_valid,
        trajectory_valid=t.trajectory_valid)
    inputs = SampleInputs(mirror_observation(sample.inputs.current),
                          mirror_observation(sample.inputs.history), sample.inputs.history_valid)
    meta: SampleMetaArrays = replace(sample.meta, ego_pose=_negate(sample.meta.ego_pose, (1, 2)))
    return Sample(inputs, targets, meta)


def perturbation_draw(seed: int, epoch: int, index: int, probability: float, lateral: float,
                      heading_deg: float, longitudinal: float = 0.0
                      ) -> tuple[float, float, float] | None:
    """(lateral m, heading rad, longitudinal m) of sample `index` in `epoch`, or None (not
    perturbed): with `probability` an offset uniform in +-`lateral` m, a turn uniform in
    +-`heading_deg` degrees and a shift uniform in +-`longitudinal` m, a pure function of
    (seed, epoch, index) (the training loader's stream, so a vocabulary built with the same
    seed sees the starts training draws; the lateral and heading draws do not depend on
    `longitudinal`)."""
    if probability <= 0:
        return None
    u, lat, head, lon = np.random.default_rng(
        [int(seed), 2_000_003, int(epoch), int(index)]).random(4)
    if u >= probability:
        return None
    return ((2 * lat - 1) * lateral, float(np.deg2rad((2 * head - 1) * heading_deg)),
            (2 * lon - 1) * longitudinal)


RECOVERY_STREAM = 3_000_017  # the recovery cache's draw stream (`recovery_draw`)


def recovery_draw(seed: int, index: int, lateral: float, heading_deg: float,
                  longitudinal: float = 0.0) -> tuple[float, float, float]:
    """(lateral m, heading rad, longitudinal m) of sample `index`'s fixed recovery start: the
    start the recovery target cache scores (`momworld targets --recovery`) and training with
    `data.augment.perturb_targets` uses whenever it perturbs that sample; uniform in
    +-`lateral` m, +-`heading_deg` degrees and +-`longitudinal` m, a pure function of
    (seed, index)."""
    lat, head, lon = np.random.default_rng([int(seed), RECOVERY_STREAM, int(index)]).random(3)
    return ((2 * lat - 1) * lateral, float(np.deg2rad((2 * head - 1) * heading_deg)),
            (2 * lon - 1) * longitudinal)


def perturbation_offsets(tau: np.ndarray, lateral: float, slope: float, return_time: float
                         ) -> tuple[np.ndarray, np.ndarray]:
    """The lateral offset e(tau) (m) and its rate de/dtau (m/s) at times `tau` (s) after the
    perturbed step: the cubic Hermite blend from (lateral, slope) at 0 to (0, 0) at
    `return_time`, 0 after it."""
    s = np.clip(np.asarray(tau, np.float64) / return_time, 0.0, 1.0)
    e = lateral * (2 * s**3 - 3 * s**2 + 1) + slope * return_time * (s**3 - 2 * s**2 + s)
    rate = lateral * (6 * s**2 - 6 * s) / return_time + slope * (3 * s**2 - 4 * s + 1)
    inside = np.asarray(tau) < return_time
    return np.where(inside, e, 0.0), np.where(inside, rate, 0.0)


def perturbed_scene(scene: Scene, t: int, lateral: float, heading: float, return_time: float,
                    min_speed: float, longitudinal: float = 0.0) -> Scene | None:
    """A copy of `scene` whose ego at log step t is moved `lateral` metres to the left of its
    heading and `longitudinal` metres along it and turned by `heading` radians, returning to
    the logged path over `return_time` seconds (module docstring); None when the speed along
    the blended path over [t, t + return_time] falls below `min_speed` m/s, the log ends
    before the return, or (with a longitudinal shift) the moved ego box at t overlaps an
    agent's."""
    dt = scene.metadata.dt
    last = t + int(np.ceil(return_time / dt - 1e-9))
    if last >= scene.num_steps:
        return None
    states = scene.ego.states
    steps = np.arange(t, last + 1)
    logged_speed = np.hypot(states[steps, EgoIndex.VX], states[steps, EgoIndex.VY])
    tau = (steps - t) * dt
    e_lon, rate_lon = perturbation_offsets(tau, longitudinal, 0.0, return_time)
    speed = logged_speed + rate_lon  # (S,) along the path; the logged one without a shift
    if speed.min() < min_speed:
        return None
    e, rate = perturbation_offsets(tau, lateral, speed[0] * np.tan(heading), return_time)
    turn = np.arctan2(rate, speed)  # (S,) heading change along the blended path
    turn[0] = heading  # exactly the drawn one (atan2(v tan h, v) = h up to rounding)
    logged = states[steps]
    cos, sin = np.cos(logged[:, EgoIndex.HEADING]), np.sin(logged[:, EgoIndex.HEADING])
    normal, tangent = np.stack([-sin, cos], -1), np.stack([cos, sin], -1)
    moved = logged.copy()
    moved[:, EgoIndex.X: EgoIndex.Y + 1] += e[:, None] * normal + e_lon[:, None] * tangent
    if longitudinal != 0.0 and _overlaps_agent(scene, t, moved[0]):
        return None
    moved[:, EgoIndex.HEADING] = wrap_angle(moved[:, EgoIndex.HEADING] + turn)
    scale = np.where(logged_speed > 1e-9, speed / np.maximum(logged_speed, 1e-9), 1.0)
    moved[:, EgoIndex.VX: EgoIndex.VY + 1] = rotate(
        logged[:, EgoIndex.VX: EgoIndex.VY + 1] * scale[:, None], turn)
    moved[:, EgoIndex.AX: EgoIndex.AY + 1] = rotate(logged[:, EgoIndex.AX: EgoIndex.AY + 1], turn)
    out = copy.copy(scene)
    out.ego = copy.copy(scene.ego)
    out.ego.states = states.copy()
    out.ego.states[steps] = moved
    return out


def _overlaps_agent(scene: Scene, t: int, ego: np.ndarray) -> bool:
    """Whether the ego box at state `ego` (EgoIndex) overlaps a valid agent's box at step t
    (separating axes of the two rectangles)."""
    agents = scene.agents
    if agents.num_agents == 0:
        return False
    st = agents.states[t][agents.valid[t]]  # (A', 7+)
    if len(st) == 0:
        return False
    half_e = np.array([scene.ego.length, scene.ego.width]) / 2.0
    half_a = st[:, [AgentIndex.LENGTH, AgentIndex.WIDTH]] / 2.0
    h_e, h_a = ego[EgoIndex.HEADING], st[:, AgentIndex.HEADING]
    d = st[:, [AgentIndex.X, AgentIndex.Y]] - ego[[EgoIndex.X, EgoIndex.Y]]
    axes = [np.array([np.cos(h_e), np.sin(h_e)]), np.array([-np.sin(h_e), np.cos(h_e)])]
    separated = np.zeros(len(st), bool)
    for k in range(4):
        if k < 2:
            u = np.broadcast_to(axes[k], d.shape)
        else:
            h = h_a if k == 2 else h_a + np.pi / 2
            u = np.stack([np.cos(h), np.sin(h)], -1)
        r_e = half_e[0] * np.abs((u * axes[0]).sum(-1)) + half_e[1] * np.abs((u * axes[1]).sum(-1))
        ca, sa = np.cos(h_a), np.sin(h_a)
        r_a = half_a[:, 0] * np.abs(u[:, 0] * ca + u[:, 1] * sa) \
            + half_a[:, 1] * np.abs(-u[:, 0] * sa + u[:, 1] * ca)
        separated |= np.abs((d * u).sum(-1)) > r_e + r_a
    return bool((~separated).any())
