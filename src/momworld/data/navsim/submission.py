"""Plans in NAVSIM's submission layout, to score them with the official devkit.

navsim's `run_create_submission_pickle.py` writes `submission.pkl`: a dict with `team_name`,
`authors`, `email`, `institution`, `country / region` and, since navsim v2,
`first_stage_predictions: [ {token: Trajectory} ]` (the log scenes) and
`second_stage_predictions: [ {token: Trajectory} ]` (navhard's synthetic stage-two scenes,
empty for one-stage splits), which `run_pdm_score_from_submission.py` reads; navsim v1.x read
`predictions: [ {token: Trajectory} ]`, written too (the stage-one plans) so either devkit
scores the file. `Trajectory` `navsim.common.dataclasses.Trajectory` holds `poses` (num_poses, 3),
x, y, heading of the future rear axle in the current rear-axle frame, and a nuPlan
`TrajectorySampling` (8 poses at 0.5 s, or 40 at 0.1 s: a 4 s horizon). This module writes
that file without navsim installed: the two classes are pickled by their navsim / nuPlan
names with their fields as state, so the devkit unpickles its own classes.

Which tokens (navsim v2 `run_create_submission_pickle.py`, `SceneLoader`): the first stage is
every stage-one scene of the split (`tokens_stage_one`), the second stage the converted
synthetic scenes named in the filter's `reactive_synthetic_initial_tokens`
(`reactive_tokens_stage_two`, keyed by the synthetic scene's `initial_token`); navhard_two_stage
lists every stage-two scene of its mapping there. A filter without that list (navsim then has
no second stage to run) puts every converted stage-two scene in the second stage. Stage-two
scenes log no future: they are planned as target-free samples
(`MomWorldDataset(targets="optional")`), from the history and current frame alone.

momworld plans describe the box centre in the current box-centre frame; each pose is moved
back 1.461 m along its heading to the rear axle, and the frame's origin to the current rear
axle (1.461 m behind the current centre).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from momworld.data.navsim.foreign_pickle import Named, dump_foreign
from momworld.data.navsim.logs import NavsimError
from momworld.data.navsim.scene import CENTRE_OFFSET
from momworld.data.scene_io import atomic_write_bytes

__all__ = ["HORIZON", "SubmissionInfo", "TokenSample", "rear_axle_poses", "submission_bytes",
           "submitted", "token_samples", "write_submission"]

HORIZON = 4.0  # seconds, navsim's scored plan
_TRAJECTORY = ("navsim.common.dataclasses", "Trajectory")
_SAMPLING = ("nuplan.planning.simulation.trajectory.trajectory_sampling", "TrajectorySampling")


@dataclass(frozen=True)
class SubmissionInfo:
    team_name: str = ""
    authors: str = ""
    email: str = ""
    institution: str = ""
    country: str = ""


def rear_axle_poses(plans: np.ndarray, offset: float = CENTRE_OFFSET) -> np.ndarray:
    """(S, T, 3) box-centre poses in the current box-centre frame -> rear-axle poses in the
    current rear-axle frame."""
    out = np.array(plans, np.float64, copy=True)
    heading = out[..., 2]
    out[..., 0] += offset - offset * np.cos(heading)
    out[..., 1] -= offset * np.sin(heading)
    return out


def submission_bytes(tokens: list[str], poses: np.ndarray, interval: float,
                     info: SubmissionInfo = SubmissionInfo(),
                     stage_two: frozenset[str] = frozenset()) -> bytes:
    """The pickled submission of (S, T, 3) rear-axle poses, one plan per token; tokens in
    `stage_two` go to the second-stage predictions."""
    count = poses.shape[1]
    if poses.ndim != 3 or poses.shape[2] != 3 or len(tokens) != len(poses):
        raise NavsimError(f"plans: expected (tokens, T, 3), got {poses.shape} for "
                          f"{len(tokens)} tokens")
    if abs(count * interval - HORIZON) > 1e-6:
        raise NavsimError(f"plans: {count} poses at {interval:g} s cover {count * interval:g} "
                          f"s; navsim scores a {HORIZON:g} s plan (8 at 0.5 s or 40 at 0.1 s)")
    sampling = Named(*_SAMPLING, {"num_poses": count, "time_horizon": HORIZON,
                                  "interval_length": interval})
    predictions = {str(t): Named(*_TRAJECTORY, {"poses": p.astype(np.float32),
                                                "trajectory_sampling": sampling})
                   for t, p in zip(tokens, poses)}
    first = {t: p for t, p in predictions.items() if t not in stage_two}
    second = {t: p for t, p in predictions.items() if t in stage_two}
    submission = {"team_name": info.team_name, "authors": info.authors, "email": info.email,
                  "institution": info.institution, "country / region": info.country,
                  "first_stage_predictions": [first], "second_stage_predictions": [second],
                  "predictions": [first]}
    return dump_foreign(submission, protocol=2)


@dataclass(frozen=True)
class TokenSample:
    index: int  # sample index in the dataset
    token: str  # navsim token (a synthetic scene's initial_token for stage two)
    stage: int  # 1, or 2 for navhard's synthetic scenes
    reactive: bool = False  # stage two: in the filter's reactive_synthetic_initial_tokens


def token_samples(dataset) -> list[TokenSample]:
    """The samples planned at a scene's current frame (a navsim token), in dataset order."""
    picked = []
    for index in range(len(dataset)):
        scene_index, t = dataset.sample_key(index)
        extra = dataset.scene(scene_index).metadata.extra
        if extra.get("sample_step") == t and "token" in extra:
            two = extra.get("two_stage") or {}
            picked.append(TokenSample(index, str(extra["token"]), int(two.get("stage", 1)),
                                      bool(two.get("reactive", False))))
    return picked


def submitted(picked: list[TokenSample]) -> tuple[list[TokenSample], int]:
    """(the token samples navsim's submission holds, stage-two samples left out): every
    stage-one token and the reactive stage-two ones, or every stage-two one when none is
    marked reactive (see the module docstring)."""
    two = [p for p in picked if p.stage == 2]
    reactive = {p.token for p in two if p.reactive}
    keep = [p for p in picked if p.stage != 2 or not reactive or p.token in reactive]
    return keep, len(picked) - len(keep)


def write_submission(path: Path, tokens: list[str], plans: np.ndarray, interval: float,
                     info: SubmissionInfo = SubmissionInfo(),
                     stage_two: frozenset[str] = frozenset()) -> None:
    """(S, T, 3) momworld plans (box centre) written as navsim's submission.pkl."""
    atomic_write_bytes(Path(path), submission_bytes(tokens, rear_axle_poses(plans), interval,
                                                    info, stage_two))
