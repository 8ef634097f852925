"""Closed-loop data aggregation: drive logs -> pinned training scenes labelled by the PDM oracle
(`momworld.sim.aggregate`, `momworld aggregate`)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from momworld.data.batch import SubScore
from momworld.data.config import DataConfig
from momworld.data.dataset import MomWorldDataset
from momworld.data.manifest import read_manifest
from momworld.data.schema import AgentIndex
from momworld.data.scene_io import load_scene
from momworld.sim.aggregate import AggregateError, aggregate_drives, oracle_scene, oracle_scores
from momworld.sim.log_io import save_drive_log

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from cli_helpers import expect_refusal  # noqa: E402
from drive_factories import agent, constant_speed, drive_log  # noqa: E402
from scene_factories import synthetic_scenes, write_data_folder  # noqa: E402

CONFIG = DataConfig()  # 12 waypoints at 0.5 s, history 0.5 s
SPEEDS = np.arange(0.0, 15.0, 2.0)  # (8,) m/s


def straight_vocab() -> np.ndarray:
    """(16, 12, 3) straight entries along +x: constant speeds 0..14 m/s, and braking from 10 m/s
    to a stop at 1, 2, ... m/s^2 (stands once stopped)."""
    t = CONFIG.waypoint_interval * np.arange(1, CONFIG.num_waypoints + 1)
    rows = [v * t for v in SPEEDS]
    for decel in (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0):
        stop = 10.0 / decel
        tb = np.minimum(t, stop)
        rows.append(10.0 * tb - 0.5 * decel * tb ** 2)
    x = np.stack(rows)
    return np.stack([x, np.zeros_like(x), np.zeros_like(x)], -1)


def leader_log(gap: float = 35.0, seconds: float = 3.0):
    """The ego at 10 m/s along lane 0 towards a car standing `gap` m ahead; the log ends after
    `seconds` (the route was cut short), before the sample's 6 s future."""
    ego = constant_speed(10.0, seconds)
    still = np.repeat([[gap, 0.0]], len(ego), 0)
    mover = constant_speed(8.0, seconds, x0=-20.0, y=-3.5)  # the next lane, going on
    log = drive_log(ego, [agent(still), agent(mover)])
    log.scene.metadata.network = "net-a"
    return log


@pytest.mark.parametrize("label", ["vocab", "pdm-closed"])
def test_labels_brake_for_a_standing_leader_and_pad_the_future(label):
    vocab = straight_vocab()
    log = leader_log()
    t = 10
    cut = oracle_scene(log.scene, t, vocab, CONFIG, "cl-x", "net-a", label)
    # the sample covers one history interval before t and its whole 6 s future
    assert cut.num_steps == 5 + 60 + 1
    assert cut.metadata.extra["sample_step"] == 5 and cut.metadata.extra["drive_step"] == t
    # agents past the log's end go on at constant velocity; the standing car stays
    last = log.scene.num_steps - 1 - (t - 5)  # the log's last frame in the cut
    mover = cut.agents.states[:, 1]
    k = cut.num_steps - 1 - last
    assert mover[-1, AgentIndex.X] == pytest.approx(mover[last, AgentIndex.X] + 8.0 * 0.1 * k,
                                                    abs=1e-6)
    assert cut.agents.states[-1, 0, AgentIndex.X] == pytest.approx(35.0)
    assert cut.agents.valid[-1].all()
    # going on at 10 m/s hits the car inside 4 s; the label stops short of it, in its lane
    from momworld.data.targets import trajectory

    wp = 5 + 5 * np.arange(1, 13)
    plan = trajectory(cut, 5, wp)  # (12, 3) the sample's target, frame of t
    gap = 35.0 - 10.0 - (4.6 + 4.5) / 2
    # PDM-Closed's label is its plan as the tracker drives it: the tracker's lag carries it
    # about a metre past the plan's stop, still 4 m short of the car
    lag = 1.5 if label == "pdm-closed" else 0.0
    assert plan[:, 0].max() < gap + lag and plan[-1, 0] > 5.0
    assert np.abs(plan[:, 1]).max() < 0.5
    extra = cut.metadata.extra
    assert extra["label"] == label and 0 < extra["label_score"] <= 1
    if label == "vocab":  # the target is that entry exactly
        assert extra["label_entry"] >= len(SPEEDS)
        np.testing.assert_allclose(plan, vocab[extra["label_entry"]], atol=1e-9)


def test_a_gate_every_entry_fails_is_left_out_but_never_nc():
    sub = np.ones((3, 7))
    sub[:, SubScore.DAC] = 0.0  # everyone leaves the road: says nothing
    sub[1, SubScore.NC] = 0.0  # one of them also collides
    progress = np.array([10.0, 30.0, 20.0])
    scores, dropped = oracle_scores(sub, progress)
    assert dropped == ["DAC"]
    assert scores[1] == 0.0
    # EP from the progress of the entries that pass the remaining gates: 10 / 20, 20 / 20
    assert scores[0] == pytest.approx((5 + 5 * 0.5 + 2) / 12)
    assert scores[2] == pytest.approx(1.0)
    assert int(np.argmax(scores)) == 2
    sub[:, SubScore.NC] = 0.0  # every entry collides: nothing to learn, not "drive on"
    scores, dropped = oracle_scores(sub, progress)
    assert dropped == ["DAC"] and not scores.any()


def test_oracle_needs_a_history_frame_and_a_known_label():
    with pytest.raises(ValueError, match="history frame"):
        oracle_scene(leader_log().scene, 2, straight_vocab(), CONFIG, "cl-x", "net-a")
    with pytest.raises(ValueError, match="label 'sumo'"):
        oracle_scene(leader_log().scene, 10, straight_vocab(), CONFIG, "cl-x", "net-a", "sumo")


@pytest.fixture()
def data_folder(tmp_path):
    return write_data_folder(tmp_path / "data", synthetic_scenes())


def _save(log, folder: Path, name: str) -> Path:
    path = folder / "logs" / f"{name}.drive.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    save_drive_log(log, path)
    return path


def test_aggregated_samples_train_like_any_scene(data_folder, tmp_path):
    vocab = straight_vocab()
    logs = _save(leader_log(), tmp_path / "drive", "r00")
    out = tmp_path / "agg"
    report = aggregate_drives(data_folder, [logs], out, vocab, CONFIG, label="vocab")
    # planner calls at 0, 0.5, ... 2.5 s: those with a history frame, 0.5 s on; at 2 and 2.5 s
    # the car is too close to stop for (every entry collides): no label
    assert report.calls == 5 and report.samples == 3 and report.hopeless == 2
    before = MomWorldDataset(data_folder, CONFIG, "train", vocab=vocab)
    after = MomWorldDataset(out, CONFIG, "train", vocab=vocab)
    assert len(after) == len(before) + 3
    val_before = MomWorldDataset(data_folder, CONFIG, "val", vocab=vocab)
    val_after = MomWorldDataset(out, CONFIG, "val", vocab=vocab)
    assert len(val_after) == len(val_before) and val_after.val_networks == ["net-c"]
    picked = 0
    for i in range(len(after)):
        si, _ = after.sample_key(i)
        extra = after.scene(si).metadata.extra
        if "label_entry" not in extra:
            continue
        picked += 1
        sample = after[i]
        np.testing.assert_allclose(sample.targets.trajectory, vocab[extra["label_entry"]],
                                   atol=1e-6)
        assert sample.inputs.history_valid == 1.0
    assert picked == 3
    # a second run resumes: the same manifest
    text = (out / "manifest.json").read_text()
    again = aggregate_drives(data_folder, [logs], out, vocab, CONFIG, label="vocab")
    assert again.samples == 3 and (out / "manifest.json").read_text() == text
    # another label rebuilds the scenes
    closed = aggregate_drives(data_folder, [logs], out, vocab, CONFIG, label="pdm-closed")
    from momworld.data.scene_io import load_scene

    labels = {load_scene(out / e.file).metadata.extra.get("label")
              for e in read_manifest(out).scenes}
    assert labels == {None, "pdm-closed"} and closed.samples >= 1


def test_refuses_drives_on_validation_networks(data_folder, tmp_path):
    log = leader_log()
    log.scene.metadata.network = "net-c.net.xml"  # the synthetic folder's validation network
    path = _save(log, tmp_path / "drive", "r00")
    with pytest.raises(AggregateError, match="validation network"):
        aggregate_drives(data_folder, [path], tmp_path / "agg", straight_vocab(), CONFIG)
    assert not (tmp_path / "agg").exists()
    with pytest.raises(AggregateError, match="must not be the data folder"):
        aggregate_drives(data_folder, [path], data_folder, straight_vocab(), CONFIG)


def test_cli_refuses_a_folder_without_drive_logs(data_folder, tmp_path, capsys):
    vocab = tmp_path / "vocab.npy"
    np.save(vocab, straight_vocab().astype(np.float32))
    (tmp_path / "empty").mkdir()
    expect_refusal(["aggregate", tmp_path / "empty", "--data", data_folder, "--vocab", vocab,
                    "--out", tmp_path / "agg"], capsys, "no drive logs")
    assert not (tmp_path / "agg").exists()


def test_cli_aggregates(data_folder, tmp_path, capsys):
    from cli_helpers import run_cli

    vocab = tmp_path / "vocab.npy"
    np.save(vocab, straight_vocab().astype(np.float32))
    _save(leader_log(), tmp_path / "drive", "r00")
    code = run_cli(["aggregate", tmp_path / "drive", "--data", data_folder, "--vocab", vocab,
                    "--out", tmp_path / "agg", "--every", "2", "--label", "vocab"])
    assert code == 0, capsys.readouterr().err
    assert "1 closed-loop sample from 2 planner calls" in capsys.readouterr().err
    assert len(read_manifest(tmp_path / "agg").scenes) == len(synthetic_scenes()) + 1


def test_two_workers_write_the_same_folder(data_folder, tmp_path):
    vocab = straight_vocab()
    slow = leader_log()
    slow.scene.metadata.network = "net-b"
    logs = [_save(leader_log(), tmp_path / "drive", "r00"), _save(slow, tmp_path / "drive", "r01")]
    one = aggregate_drives(data_folder, logs, tmp_path / "one", vocab, CONFIG)
    two = aggregate_drives(data_folder, logs, tmp_path / "two", vocab, CONFIG, workers=2)
    assert one.per_log == two.per_log
    assert sorted(name.split("-")[0] for name in one.per_log) == ["r00", "r01"]
    manifest = [(e.scene_id, e.network, e.sha256) for e in read_manifest(tmp_path / "one").scenes]
    assert manifest == [(e.scene_id, e.network, e.sha256)
                        for e in read_manifest(tmp_path / "two").scenes]


def test_unlabelled_samples_train_the_subscores_only(data_folder, tmp_path):
    from momworld.data.collate import collate

    vocab = straight_vocab()
    log = leader_log()
    out = tmp_path / "agg"
    report = aggregate_drives(data_folder, [_save(log, tmp_path / "drive", "r00")], out, vocab,
                              CONFIG, label="none")
    assert report.samples == report.calls == 5  # a collision ahead is no reason to skip
    ds = MomWorldDataset(out, CONFIG, "train", vocab=vocab)
    kinds = {}
    for i in range(len(ds)):
        si, t = ds.sample_key(i)
        extra = ds.scene(si).metadata.extra
        sample = ds[i]
        kinds[extra.get("label")] = sample.targets.trajectory_valid
        if extra.get("label") == "none":  # the future is the planner's own, as it drove
            step = extra["drive_step"]
            assert ds.scene(si).ego.states[t, 0] == pytest.approx(log.scene.ego.states[step, 0])
    assert kinds == {None: True, "none": False}
    mixed = collate([ds[0], ds[len(ds) - 1]])
    assert mixed.targets.trajectory_valid.tolist() == [False, True]
    assert collate([ds[len(ds) - 1]]).targets.trajectory_valid is None


def test_a_second_round_keeps_both_drives_of_a_route_and_reuses_the_targets(data_folder,
                                                                             tmp_path):
    from momworld.data.target_build import build_target_cache

    vocab = straight_vocab()
    first = _save(leader_log(), tmp_path / "round1", "r00")
    round1 = tmp_path / "agg1"
    made = aggregate_drives(data_folder, [first], round1, vocab, CONFIG, label="none").samples
    cache = build_target_cache(MomWorldDataset(round1, CONFIG, "train", vocab=vocab), vocab,
                               shard_size=4)
    before = {p.name: p.read_bytes() for p in cache.folder.iterdir()}
    # the next planner drives the same route (the log has the same name) differently
    second = _save(leader_log(gap=45.0), tmp_path / "round2", "r00")
    round2 = tmp_path / "agg2"
    report = aggregate_drives(round1, [second], round2, vocab, CONFIG, label="none")
    ids = [e.scene_id for e in read_manifest(round2).scenes]
    assert len(ids) == len(set(ids)) == len(synthetic_scenes()) + made + report.samples
    assert report.samples == made  # as many calls, none of them mistaken for the first's
    dataset = MomWorldDataset(round2, CONFIG, "train", vocab=vocab)
    again = build_target_cache(dataset, vocab, shard_size=4)
    # the shards over the first round's samples are kept; the new samples are scored
    assert again.shards_skipped >= 1 and 0 < again.samples < len(dataset)
    assert {p.name: p.read_bytes() for p in cache.folder.iterdir()} == before
    with pytest.raises(AggregateError, match="the same drive log"):
        aggregate_drives(round1, [second, second], tmp_path / "agg3", vocab, CONFIG)
    assert not (tmp_path / "agg3").exists()


def test_the_pdm_closed_label_is_driven_not_teleported():
    """An ego standing 1.2 m right of its lane's centre line: PDM-Closed's path starts on the
    centre line, and the label is that plan as the tracker drives it, so it leaves from the
    ego's own pose (no sideways jump) and steers back towards the centre over the 6 s."""
    stand = np.repeat([[0.0, -1.2]], 20, 0)
    go = constant_speed(6.0, 2.0, x0=0.0, y=-1.2)
    log = drive_log(np.concatenate([stand, go]), [])
    t = 10
    cut = oracle_scene(log.scene, t, straight_vocab(), CONFIG, "cl-x", "net-a", "pdm-closed")
    assert cut.metadata.extra["label_tracked"] == 1
    s = cut.ego.states[5:]  # from the sample step on, world frame (the lane runs along +x)
    assert abs(s[1, 1] - s[0, 1]) < 0.05  # 0.1 s ahead: still where it stood
    assert abs(s[1, 2] - s[0, 2]) < np.radians(3.0)
    assert s[-1, 0] - s[0, 0] > 5.0  # it pulls away
    assert abs(s[-1, 1]) < 1.2 - 0.15  # and steers back towards the centre line


def test_a_raw_pdm_closed_scene_is_labelled_again(data_folder, tmp_path):
    """Resuming into a folder written before labels were tracked: its pdm-closed scenes carry
    no `label_tracked`, so they are rebuilt, not kept."""
    from momworld.data.scene_io import save_scene

    log = leader_log()
    path = _save(log, tmp_path / "drive", "r00")
    out = tmp_path / "agg"
    aggregate_drives(data_folder, [path], out, straight_vocab(), CONFIG)
    cl = [e for e in read_manifest(out).scenes if e.scene_id.startswith("cl-")]
    old = load_scene(out / cl[0].file)
    old.metadata.extra.pop("label_tracked")
    old.ego.states[6:, 1] += 2.0  # what a raw label might hold
    save_scene(old, out / cl[0].file)
    aggregate_drives(data_folder, [path], out, straight_vocab(), CONFIG)
    again = load_scene(out / cl[0].file)
    assert again.metadata.extra["label_tracked"] == 1
    assert np.abs(again.ego.states[6:, 1]).max() < 0.5


def test_stands_get_the_stand_label_and_the_rest_the_label(data_folder, tmp_path):
    """An ego standing 3 s on a free road, then driving: with `--label none --stand-label
    pdm-closed` the standing calls carry PDM-Closed's plan (it pulls away), the others none."""
    vocab = straight_vocab()
    stand = np.zeros((30, 2))
    go = constant_speed(8.0, 3.0, x0=0.0)
    log = drive_log(np.concatenate([stand, go]), [])
    log.scene.metadata.network = "net-a"
    out = tmp_path / "agg"
    report = aggregate_drives(data_folder, [_save(log, tmp_path / "drive", "r00")], out, vocab,
                              CONFIG, label="none", stand_label="pdm-closed")
    assert 0 < report.stands < report.samples and "at stands" in report.line()
    labels = {}
    for entry in read_manifest(out).scenes:
        if not entry.scene_id.startswith("cl-"):
            continue
        cut = load_scene(out / entry.file)
        extra = cut.metadata.extra
        step, now = extra["drive_step"], extra["sample_step"]
        labels[step] = extra["label"]
        if step < 30:  # standing: the label drives off along the free lane
            assert extra["label"] == "pdm-closed"
            assert cut.ego.states[-1, 0] - cut.ego.states[now, 0] > 5.0
        else:
            assert extra["label"] == "none"
    assert sum(v == "pdm-closed" for v in labels.values()) == report.stands
    assert read_manifest(out).arguments["stand_label"] == "pdm-closed"


def test_stand_where_open_keeps_the_label_at_a_red_light(data_folder, tmp_path):
    """An ego standing 10 m before the junction: red for 2.5 s, then green for 1.5 s, then it
    drives. With `stand_where="open"` only the stands on green take the stand label; those on
    red (a wait the expert's data already holds) keep `label`. `closed_passage` reads the
    light of the route feature's connector."""
    from momworld.sim.aggregate import closed_passage

    vocab = straight_vocab()
    stand = np.repeat([[140.0, 0.0]], 40, 0)
    go = constant_speed(8.0, 3.0, x0=140.0)
    log = drive_log(np.concatenate([stand, go]), [], red=True)
    log.scene.light_states[25:] = 0  # green from 2.5 s on
    log.scene.metadata.network = "net-a"
    closed = closed_passage(log.scene, np.array([10, 20, 25, 35, 60]), CONFIG)
    assert closed.tolist() == [True, True, False, False, False]
    out = tmp_path / "agg"
    report = aggregate_drives(data_folder, [_save(log, tmp_path / "drive", "r00")], out, vocab,
                              CONFIG, label="none", stand_label="pdm-closed",
                              stand_where="open")
    labels = {}
    for entry in read_manifest(out).scenes:
        if entry.scene_id.startswith("cl-"):
            extra = load_scene(out / entry.file).metadata.extra
            labels[extra["drive_step"]] = extra["label"]
    assert labels[5] == labels[20] == "none"  # standing on red
    assert labels[25] == labels[30] == labels[35] == "pdm-closed"  # standing on green
    assert all(v == "none" for k, v in labels.items() if k >= 40)  # driving
    assert report.stands == 3
    assert read_manifest(out).arguments["stand_where"] == "open"
    with pytest.raises(AggregateError, match="stand where"):
        aggregate_drives(data_folder, [_save(log, tmp_path / "drive", "r00")],
                         tmp_path / "agg2", vocab, CONFIG, stand_label="pdm-closed",
                         stand_where="red")


def test_cli_refuses_an_unknown_stand_label(data_folder, tmp_path, capsys):
    vocab = tmp_path / "vocab.npy"
    np.save(vocab, straight_vocab().astype(np.float32))
    _save(leader_log(), tmp_path / "drive", "r00")
    expect_refusal(["aggregate", tmp_path / "drive", "--data", data_folder, "--vocab", vocab,
                    "--out", tmp_path / "agg", "--stand-label", "oracle"], capsys,
                   "--stand-label 'oracle'")
    assert not (tmp_path / "agg").exists()
    expect_refusal(["aggregate", tmp_path / "drive", "--data", data_folder, "--vocab", vocab,
                    "--out", tmp_path / "agg", "--stand-where", "open"], capsys,
                   "needs --stand-label")
    assert not (tmp_path / "agg").exists()
