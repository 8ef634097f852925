"""Closed-loop data aggregation (DAgger, with PDM-Closed as the expert).

A planner trained on SUMO's expert driver only ever saw the states that driver visits. Once it
drives, its own errors take it elsewhere: closing fast on a leader, half off its lane, early or
late for a turn. There its sub-score heads are over-confident (they never saw such states) and
the imitation head has no example of how to get out. Aggregation turns the planner's own drive
logs into training samples:

- every k-th planner call of a drive log becomes one sample (a scene pinned to that step, the
  `sample_step` convention of NAVSIM tokens), with the observation and its history exactly as
  the planner saw them;
- the agents' future is what they did in the loop; where the log ends before the sample's
  future does (the route ended: a collision, leaving the road), agents present at the end go on
  at constant velocity and the lights keep their last state;
- the ego's future is the label, written as a 10 Hz track (a cubic spline from the current pose
  and velocity). `pdm-closed` (the default): PDM-Closed's plan over the sample's whole future
  (IDM along the route centreline at several offsets, chosen by the PDM scorer) on the agents
  as they drove, as the tracker and kinematic bicycle of the loop drive it from the ego's
  state; calls where that plan collides give no sample. The plan itself is no label: its
  path starts at the ego's projection on the lane's centre line, so from an ego off that
  line its first pose, 0.1 s ahead, lies sideways (more than 0.3 m in 438 of 902 calls of a
  round's drives, and in 118 of the 161 calls where the ego stood at an open junction). `vocab`: the vocabulary entry
  rated best by NC x DAC x DDC x TLC x (5 TTC + 5 EP + 2 LK) / 12, without the human filter
  (the planner's own drive is no reference); a gate other than NC that every entry fails is
  left out, since it cannot tell them apart, and calls where every entry collides give no
  sample. On the demo world's expert samples the `vocab` pick lies 8.7 m (median ADE over 6 s)
  from what the expert drove and covers 60 m against the expert's 44 m: progress rewards it
  for driving fast. PDM-Closed's plan lies 1.5 m from it. `none`: no label; the ego's future
  is the planner's own, so the sample trains the sub-score heads (and the world model) but not
  imitation or MoFlow (`SampleTargets.trajectory_valid`).
- `stand_label`: another label for the calls where the ego stands. The expert's frames hold
  almost no standing start beside a junction without a red light (of 92 sampled training
  frames standing within 8 m of the route's next connector, 79 face red and 12 a leader), so
  a planner that comes to a stand at an unsignalized junction's entrance stays there; there
  PDM-Closed's plan moves (22 of 22 such calls of a round's drives: median 15.9 m in 6 s), and
  with `stand_label="pdm-closed"` it is the imitation target of exactly those states. Measured
  on the validation networks (3 seeds, README): those stands go, but more stands at signalized
  junctions and more off-road endings take their place (route completion -21 points).

The samples land in a new data folder beside the original scenes (hard links where possible), so
`momworld targets` and `momworld train` read them like any other scene. A second round takes the
first round's folder as its data: each sample's scene is named after its drive log's route and
content (`cl-<route>-<log hash>-<step>`), so a new planner's drive of the same route adds its own
samples, and the data folder's target caches come along (linked), so `momworld targets` scores
only the new samples (the rows of the others are found in the linked shards, wherever the new
samples moved them). Only drive logs on the
data folder's training networks are accepted: a validation network would leak into training.

Glossary: N vocabulary entries, T waypoints.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from momworld.data.config import DataConfig
from momworld.data.dataset import UNLABELLED
from momworld.data.errors import DataError
from momworld.data.geometry import pose_to_global
from momworld.data.manifest import Manifest, SceneEntry, read_manifest, write_manifest
from momworld.data.sampling import SAMPLE_STEP_KEY, interval_steps, split_networks
from momworld.data.batch import SubScore
from momworld.data.schema import AgentIndex, AgentTracks, EgoIndex, EgoTrack, Scene
from momworld.data.scene_io import load_scene, save_scene

__all__ = ["AggregateReport", "aggregate_drives", "closed_passage", "drive_logs", "oracle_scene",
           "oracle_scores"]

# weights of the oracle's weighted mean (the PDMS / EPDMS weights of TTC, EP and LK)
_MEAN_WEIGHTS = {SubScore.TTC: 5.0, SubScore.EP: 5.0, SubScore.LK: 2.0}
_GATES = (SubScore.NC, SubScore.DAC, SubScore.DDC, SubScore.TLC)
_DROPPABLE = (SubScore.DAC, SubScore.DDC, SubScore.TLC)  # never NC: see `oracle_scores`
SOURCE = "sumo-closed-loop-oracle"
LABELS = ("pdm-closed", "vocab", UNLABELLED)
# a planner call is a stand when the ego's speed there is below this (m/s): `stand_label`
STAND_SPEED = 0.5
# where a stand takes `stand_label`: every stand, or only where the route's next junction
# passage is open (its connector neither red nor yellow, as `ego_route_features` reads it)
STAND_WHERE = ("all", "open")
SIM_DT = 0.1  # PDM-Closed plans at the simulator's 10 Hz
# a `pdm-closed` label is PDM-Closed's plan as the tracker drives it (`oracle_scene`); scenes
# written before, with the raw plan, carry no `label_tracked` and are labelled again
PDM_LABEL_TRACKED = 1


def oracle_scores(subscores: np.ndarray, progress: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """The oracle's rating (N,) of each entry from its (N, 7) sub-scores (`SubScore` order)
    and raw progress (N,) m, and the names of the gates it left out.

    A gate among DAC, DDC and TLC that no entry passes says nothing about which entry is better
    (the ego is already half off the road, against the lane direction, or past a red light), so
    it is left out, as EPDMS leaves out a metric the human driver fails too; EP is then
    normalised by the best progress among the entries that pass the remaining gates (PDMS's
    rule, 1 when that is under 5 m). NC stays: when every entry collides, leaving it out would
    reward the entries that get furthest, into the collision; such a call rates all 0."""
    from momworld.metrics.pdm.submetrics import ego_progress_score

    gates = subscores[:, list(_GATES)]  # (N, 4)
    informative = (gates > 0).any(0) | np.array([g not in _DROPPABLE for g in _GATES])
    gate = np.prod(gates[:, informative], axis=1)
    ep = ego_progress_score(progress, gate).values
    total = sum(_MEAN_WEIGHTS.values())
    mean = sum(w * (ep if k == SubScore.EP else subscores[:, k])
               for k, w in _MEAN_WEIGHTS.items()) / total
    return gate * mean, [g.name for g, ok in zip(_GATES, informative) if not ok]


def _padded(scene: Scene, start: int, stop: int) -> Scene:
    """Frames [start, stop) of `scene`; frames past its end: agents present at the last frame
    at constant velocity, lights and commands held, ego held (replaced by the caller)."""
    last = scene.num_steps - 1
    idx = np.minimum(np.arange(start, stop), last)
    beyond = np.maximum(np.arange(start, stop) - last, 0) * scene.dt  # (F,) seconds past the end
    agents = scene.agents.states[idx].copy()  # (F, A, 7)
    agents[..., AgentIndex.X] += agents[..., AgentIndex.VX] * beyond[:, None]
    agents[..., AgentIndex.Y] += agents[..., AgentIndex.VY] * beyond[:, None]
    tracks = AgentTracks(agents, scene.agents.valid[idx].copy(), scene.agents.types.copy(),
                         list(scene.agents.ids))
    ego = EgoTrack(scene.ego.states[idx].copy(), scene.ego.length, scene.ego.width)
    ego.states[beyond > 0, EgoIndex.VX:] = 0.0  # held where it ended
    return Scene(replace(scene.metadata, extra=dict(scene.metadata.extra)), ego, tracks,
                 scene.map, scene.light_states[idx].copy(), list(scene.route),
                 scene.commands[idx].copy())


def _ego_future(now: np.ndarray, poses: np.ndarray, interval: float, dt: float,
                steps: int) -> np.ndarray:
    """(steps, 8) `EgoIndex` states at dt spacing after `now` (8,) through the world-frame
    `poses` (T, 3) `interval` s apart: a cubic spline through the current pose and the
    waypoints, starting at the current velocity."""
    times = np.concatenate([[0.0], interval * np.arange(1, len(poses) + 1)])
    heading = np.unwrap(np.concatenate([[now[EgoIndex.HEADING]], poses[:, 2]]))
    xy = np.concatenate([now[None, :2], poses[:, :2]])
    v0 = now[[EgoIndex.VX, EgoIndex.VY]]
    spline_xy = CubicSpline(times, xy, bc_type=((1, v0), "not-a-knot"))
    spline_h = CubicSpline(times, heading)
    t = dt * np.arange(1, steps + 1)
    out = np.zeros((steps, len(EgoIndex)))
    out[:, [EgoIndex.X, EgoIndex.Y]] = spline_xy(t)
    out[:, [EgoIndex.VX, EgoIndex.VY]] = spline_xy(t, 1)
    out[:, [EgoIndex.AX, EgoIndex.AY]] = spline_xy(t, 2)
    out[:, EgoIndex.HEADING] = (spline_h(t) + np.pi) % (2 * np.pi) - np.pi
    out[:, EgoIndex.YAW_RATE] = spline_h(t, 1)
    return out


def oracle_scene(scene: Scene, t: int, vocab: np.ndarray, config: DataConfig,
                 scene_id: str, network: str, label: str = "pdm-closed") -> Scene | None:
    """The one-step training scene of log step `t` of a drive log `scene`: frames from one
    history interval before t to the end of the sample's future, pinned to t, the ego's future
    the label (`LABELS`): PDM-Closed's plan over the whole future on the agents as they drove,
    as the LQR tracker and bicycle drive it from the ego's state at t, the planner's own future
    (`none`), or the oracle's pick among `vocab` (N, T, 3, ego frame at t,
    `config.waypoint_interval` apart). `metadata.extra` names the label, its rating and (vocab) the entry. None when
    the label collides (PDM-Closed: its plan's NC is 0; vocab: every entry rates 0).
    ValueError when t has no history frame in the log, or for an unknown label."""
    from momworld.data.target_cache import TARGET_CONVENTION
    from momworld.metrics.pdm.closed import pdm_closed_plan
    from momworld.metrics.pdm.scene import build_pdm_scene
    from momworld.metrics.pdm.scorer import score_plans, simulate_plans

    if label not in LABELS:
        raise ValueError(f"label {label!r}: choose one of {', '.join(LABELS)}")
    dt = scene.dt
    history = interval_steps(config.history_interval, dt, "history_interval")
    waypoint = interval_steps(config.waypoint_interval, dt, "waypoint_interval")
    rollout = interval_steps(config.rollout_interval, dt, "rollout_interval")
    future = max(waypoint * config.num_waypoints, rollout * config.rollout_steps)
    if not history <= t < scene.num_steps:
        raise ValueError(f"t={t}: needs a history frame {history} steps earlier inside the "
                         f"log of {scene.num_steps} steps")
    cut = _padded(scene, t - history, t + future + 1)
    local = history  # t in the cut
    interval = config.waypoint_interval
    if label == UNLABELLED:  # the planner's own future: its sub-scores train, not imitation
        extra = {k: v for k, v in cut.metadata.extra.items() if k != "first_step"}
        extra |= {SAMPLE_STEP_KEY: local, "drive_step": int(t), "label": label}
        cut.metadata = replace(cut.metadata, scene_id=scene_id, network=network,
                               source=SOURCE, extra=extra)
        return cut
    if label == "vocab":
        result = score_plans(build_pdm_scene(cut, local), vocab, interval,
                             convention=TARGET_CONVENTION)  # as the target cache scores them
        scores, dropped = oracle_scores(result.subscores(), result.progress)
        top = np.flatnonzero(scores >= scores.max() - 1e-9)
        best = int(top[np.argmax(result.progress[top])])  # ties: the one that gets furthest
        if scores[best] <= 0:
            return None
        plan, plan_dt = vocab[best].astype(np.float64), interval
        info = {"label_entry": best, "label_score": round(float(scores[best]), 6),
                "label_dropped": dropped}
    else:
        pdm_scene = build_pdm_scene(cut, local, horizon=future * dt)
        plan = pdm_closed_plan(pdm_scene)  # (F, 3)
        plan_dt = SIM_DT
        stride = int(round(interval / SIM_DT))
        result = score_plans(build_pdm_scene(cut, local), plan[None, stride - 1::stride],
                             interval, convention=TARGET_CONVENTION)
        if result.nc[0] <= 0:
            return None
        # the label is what the ego drives following that plan (the tracker and bicycle of
        # the loop and the scorer), not the plan: PDM-Closed's proposals start on the lane's
        # centreline, so from an ego off it the plan's first pose 0.1 s ahead lies sideways
        plan = simulate_plans(pdm_scene, plan[None], SIM_DT,
                              convention=TARGET_CONVENTION).poses[0, 1:]
        info = {"label_score": round(float(result.epdms[0]), 6),
                "label_tracked": PDM_LABEL_TRACKED}
    now = cut.ego.states[local]
    poses = pose_to_global(plan, now[: EgoIndex.HEADING + 1])
    cut.ego.states[local + 1:] = _ego_future(now, poses, plan_dt, dt, future)
    extra = {k: v for k, v in cut.metadata.extra.items() if k != "first_step"}
    extra |= {SAMPLE_STEP_KEY: local, "drive_step": int(t), "label": label, **info}
    cut.metadata = replace(cut.metadata, scene_id=scene_id, network=network, source=SOURCE,
                           extra=extra)
    return cut


@dataclass
class AggregateReport:
    """What `aggregate_drives` made: samples per drive log, calls without one."""

    logs: int = 0
    calls: int = 0
    samples: int = 0
    hopeless: int = 0  # calls whose label collides (`oracle_scene` is None)
    stands: int = 0  # samples labelled by the stand label (the ego standing at the call)
    original_scenes: int = 0
    per_log: dict[str, int] = field(default_factory=dict)  # samples by log (name-content hash)

    def line(self) -> str:
        plural = "s" if self.samples != 1 else ""
        stands = f" ({self.stands} at stands, by the stand label)" if self.stands else ""
        return (f"{self.samples} closed-loop sample{plural}{stands} from {self.calls} planner "
                f"calls of {self.logs} drive logs ({self.hopeless} calls where the label "
                f"collides: skipped), beside {self.original_scenes} original scenes")


class AggregateError(DataError):
    """Drive logs that cannot be aggregated into this data folder."""


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        return
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def drive_logs(paths: Iterable[str | Path]) -> list[Path]:
    """The `.drive.npz` files named, or found in `logs/` of each `momworld drive --out` folder
    named (AggregateError for a path that is neither, or a folder without drive logs)."""
    logs: list[Path] = []
    for d in map(Path, paths):
        if d.is_file() and d.name.endswith(".drive.npz"):
            logs.append(d)
        elif d.is_dir():
            found = sorted((d / "logs").glob("*.drive.npz")) or sorted(d.glob("*.drive.npz"))
            if not found:
                raise AggregateError(f"{d}: no drive logs (a `momworld drive --out` folder "
                                     "holds them in logs/)")
            logs += found
        else:
            raise AggregateError(f"{d}: neither a drive folder nor a .drive.npz file")
    return logs


def _log_name(path: Path) -> str:
    return Path(path).name.removesuffix(".drive.npz")


def _network_name(name: str) -> str:
    return name.removesuffix(".net.xml")


def closed_passage(scene: Scene, steps: np.ndarray, config: DataConfig) -> np.ndarray:
    """(K,) bool: at log steps `steps`, the connector of the route's next junction passage
    (`ego_route_features`, read from the observation the planner sees there) is red or
    yellow."""
    import torch

    from momworld.data.collate import stack_observations
    from momworld.data.features import encode_observations
    from momworld.data.map_features import build_map_arrays
    from momworld.model.encoder import ROUTE_FEATURES, ego_route_features

    steps = np.asarray(steps, np.int64)
    if not len(steps):
        return np.zeros(0, bool)
    obs, _ = encode_observations(scene, build_map_arrays(scene), steps, config)
    with torch.no_grad():
        flags = ego_route_features(stack_observations([obs[i] for i in range(len(steps))]),
                                   light=True)[:, ROUTE_FEATURES:]
    return (flags > 0.5).any(-1).numpy()


def _label_current(cut: Scene, label: str) -> bool:
    """A scene written earlier carries `label`, as this version writes it."""
    extra = cut.metadata.extra
    if extra.get("label") != label:
        return False
    return label != "pdm-closed" or extra.get("label_tracked") == PDM_LABEL_TRACKED


def _log_samples(path: str, out: str, vocab: np.ndarray, config: DataConfig, every: int,
                 network: str, label: str, stand_label: str | None, stem: str,
                 stand_where: str = "all") -> tuple[list[SceneEntry], int, int, int]:
    """One chunk: the samples of drive log `path` written under `out` as scenes
    `cl-<stem>-<step>` (scenes already there are kept), labelled by `label`, or by
    `stand_label` where the ego stands (`STAND_SPEED`; None: `label` everywhere; with
    `stand_where="open"` only where `closed_passage` is false). -> (their manifest entries,
    planner calls with a history frame, hopeless, samples of stands)."""
    from momworld.sim.log_io import load_drive_log

    log = load_drive_log(path)
    scene, out = log.scene, Path(out)
    calls = np.round(np.asarray(log.planner_times) / scene.dt).astype(np.int64)[::every]
    history = interval_steps(config.history_interval, scene.dt, "history_interval")
    speed = np.hypot(scene.ego.states[:, EgoIndex.VX], scene.ego.states[:, EgoIndex.VY])
    calls = calls[calls >= history]
    stand = (speed[calls] < STAND_SPEED) if stand_label is not None else np.zeros(len(calls),
                                                                                  bool)
    if stand_where == "open" and stand.any():
        stand[stand] = ~closed_passage(scene, calls[stand], config)
    entries, count, hopeless, stands = [], 0, 0, 0
    for t, standing in zip(calls, stand):
        count += 1
        scene_id = f"cl-{stem}-{int(t):05d}"
        file = f"scenes/{scene_id}.npz"
        here = stand_label if standing else label
        cut = load_scene(out / file) if (out / file).is_file() else None
        if cut is not None and _label_current(cut, here):
            blob = (out / file).read_bytes()  # written by an interrupted run: kept
        else:
            cut = oracle_scene(scene, int(t), vocab, config, scene_id, network, here)
            if cut is None:
                (out / file).unlink(missing_ok=True)  # another label's, from an earlier run
                hopeless += 1
                continue
            blob = save_scene(cut, out / file)
        entries.append(SceneEntry(scene_id, file, network, cut.num_steps,
                                  hashlib.sha256(blob).hexdigest(), seed=scene.metadata.seed,
                                  agents_per_frame=float(cut.agents.valid.sum(1).mean())))
        stands += int(standing)
    return entries, count, hopeless, stands


def aggregate_drives(data: str | Path, logs: Iterable[str | Path], out: str | Path,
                     vocab: np.ndarray, config: DataConfig, every: int = 1, workers: int = 1,
                     executor=None, progress=None, label: str = "pdm-closed",
                     stand_label: str | None = None, stand_where: str = "all"
                     ) -> AggregateReport:
    """Write data folder `out`: the scenes of `data` plus one pinned scene per `every`-th
    planner call of each drive log (`.drive.npz`) in `logs`, labelled by `label` (`LABELS`,
    see `oracle_scene`), or by `stand_label` at the calls where the ego stands (below
    `STAND_SPEED`; None: `label` there too), all of them or (`stand_where="open"`) those
    whose next junction passage is open (`closed_passage`); a log
    is a chunk of `momworld.executor.run_tasks` (`workers`, `executor`).
    Raises AggregateError for a log on a network that is not one of `data`'s training
    networks, or when `out` is `data`. Resumable: scenes already written are kept (the
    manifest is written last). progress: called once each log is done, or None."""
    from momworld.executor import run_tasks
    from momworld.sim.log_io import load_drive_log

    data, out = Path(data), Path(out)
    if every < 1:
        raise AggregateError(f"every={every}: must be >= 1")
    for name, value in (("label", label), ("stand label", stand_label)):
        if value is not None and value not in LABELS:
            raise AggregateError(f"{name} {value!r}: choose one of {', '.join(LABELS)}")
    if stand_where not in STAND_WHERE:
        raise AggregateError(f"stand where {stand_where!r}: choose one of "
                             f"{', '.join(STAND_WHERE)}")
    if out.resolve() == data.resolve():
        raise AggregateError(f"{out}: the output folder must not be the data folder itself")
    manifest = read_manifest(data)
    train, val = split_networks(manifest.networks, config.val_fraction)
    logs = [Path(p) for p in logs]
    if not logs:
        raise AggregateError("no drive logs given")
    tasks, stems = [], {}
    for path in logs:
        # the log's name is its route's (every planner driving a route writes the same name);
        # its content tells one drive from another, so a later round's drives of the same
        # routes, aggregated into a folder that already holds this round's, get their own scenes
        stem = f"{_log_name(path)}-{hashlib.sha256(path.read_bytes()).hexdigest()[:8]}"
        if stem in stems:
            raise AggregateError(f"{path}: the same drive log as {stems[stem]}")
        stems[stem] = path
        net = _network_name(load_drive_log(path).scene.metadata.network)
        if net not in train:
            where = "a validation network" if net in val else "not a network"
            raise AggregateError(f"{path}: drives on {net}, {where} of {data}'s training split "
                                 f"({len(train)} networks); drive on its training networks "
                                 "only")
        tasks.append((str(path), str(out), np.asarray(vocab, np.float64), config, every, net,
                      label, stand_label, stem, stand_where))
    report = AggregateReport(logs=len(logs), original_scenes=len(manifest.scenes))
    entries = list(manifest.scenes)
    for entry in manifest.scenes:
        _link_or_copy(data / entry.file, out / entry.file)
    if (data / "networks").is_dir():
        for net_file in sorted((data / "networks").iterdir()):
            _link_or_copy(net_file, out / "networks" / net_file.name)
    # the target caches: their shards over `data`'s samples keep their keys, so `momworld
    # targets` on `out` computes only the shards that hold new samples (every cache file is
    # replaced by renaming, never written in place: the links never change `data`'s cache)
    for cache in sorted((data / "targets").glob("*/")):
        for file in sorted(cache.iterdir()):
            if file.is_file():
                _link_or_copy(file, out / "targets" / cache.name / file.name)
    done: dict[int, tuple] = {}
    with run_tasks(_log_samples, tasks, workers, executor) as results:
        for i, result in results:
            done[i] = result
            if progress is not None:
                progress()
    for i, path in enumerate(logs):  # in the order given, wherever each chunk ran
        made, calls, hopeless, stands = done[i]
        entries += made
        report.per_log[tasks[i][-2]] = len(made)  # by stem: two drives of a route, apart
        report.samples += len(made)
        report.calls += calls
        report.hopeless += hopeless
        report.stands += stands
    arguments = {**manifest.arguments, "aggregated_from": str(data),
                 "drive_logs": [p.name for p in logs], "every": every, "label": label,
                 "source": SOURCE}
    arguments.pop("stand_label", None)  # a round before this one's
    arguments.pop("stand_where", None)
    if stand_label is not None:
        arguments["stand_label"] = stand_label
        arguments["stand_where"] = stand_where
    write_manifest(out, Manifest(manifest.format_version, arguments, entries))
    return report
