"""A run folder is reused only to continue the same run."""

from __future__ import annotations

import pytest

from momworld.config import preset_config
from momworld.training.run_folder import RUN_RECORD, RunFolderError, RunRecord, VocabRef, \
    prepare_run_folder


def _record(preset: str = "tiny", sha: str = "a" * 64, **overrides) -> RunRecord:
    cfg = preset_config(preset, [f"{k}={v}" for k, v in overrides.items()])
    return RunRecord(preset, cfg.to_dict(), VocabRef("vocab.npy", sha), "data", "f" * 64)


def test_new_folder_is_made_and_recorded(tmp_path):
    out = tmp_path / "run"
    assert prepare_run_folder(out, _record(), resume=False) is None
    assert RunRecord.read(out) == _record()


def test_same_run_needs_resume_and_resumes_from_last(tmp_path):
    out = tmp_path / "run"
    prepare_run_folder(out, _record(), resume=False)
    assert prepare_run_folder(out, _record(), resume=True) is None  # no checkpoint yet
    assert prepare_run_folder(out, _record(), resume=False) is None  # nothing to lose
    (out / "checkpoints").mkdir()
    (out / "checkpoints" / "last.ckpt").write_bytes(b"x")
    with pytest.raises(RunFolderError, match="already holds this run; pass --resume"):
        prepare_run_folder(out, _record(), resume=False)
    assert prepare_run_folder(out, _record(), resume=True) == out / "checkpoints" / "last.ckpt"
    # training longer is the same run
    assert prepare_run_folder(out, _record(**{"train.epochs": 99}), resume=True) is not None


@pytest.mark.parametrize("other, words", [
    (dict(preset="sumo-6s"), "preset ('tiny' there, 'sumo-6s' here)"),
    (dict(sha="b" * 64), "vocabulary"),
    (dict(**{"train.lr": 0.001}), "train.lr (0.0002 there, 0.001 here)"),
])
def test_a_different_run_is_refused_naming_the_difference(tmp_path, other, words):
    out = tmp_path / "run"
    prepare_run_folder(out, _record(), resume=False)
    before = (out / RUN_RECORD).read_bytes()
    for resume in (False, True):
        with pytest.raises(RunFolderError) as info:
            prepare_run_folder(out, _record(**other), resume=resume)
        assert "holds a different run" in str(info.value) and words in str(info.value)
    assert (out / RUN_RECORD).read_bytes() == before


def test_foreign_folder_and_missing_run_are_refused(tmp_path):
    (tmp_path / "stuff").mkdir()
    (tmp_path / "stuff" / "notes.txt").write_text("mine")
    with pytest.raises(RunFolderError, match="not empty and is not a momworld run"):
        prepare_run_folder(tmp_path / "stuff", _record(), resume=False)
    with pytest.raises(RunFolderError, match="holds no run to continue"):
        prepare_run_folder(tmp_path / "nothing", _record(), resume=True)
    assert not (tmp_path / "nothing").exists()
