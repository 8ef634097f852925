"""Bad input to every command: one line naming the problem, exit status 2, no traceback and
nothing left behind (the folders the command would touch are byte-for-byte as before).

Each case runs the real entry point (`momworld.cli.main.main`) in this process; one case runs
the installed console script in a fresh interpreter, with `click` made unimportable."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from cli_helpers import expect_refusal, run_cli as _run

from momworld.config import preset_config
from momworld.model.io import config_path, save_model
from momworld.model.planner import MomWorld

# not writable even for root (permission bits do not stop root; /sys refuses new files)
UNWRITABLE = "/sys/momworld-bad-input"


@dataclass(frozen=True)
class Case:
    """`argv` and `phrase` may name {tmp} {data} {file} {world} {vocab} {ckpt} {badckpt}."""

    id: str
    argv: tuple[str, ...]
    phrase: str
    code: int = 2


CASES = [
    # typer's own usage errors (its vendored click): one line, exit 2
    Case("bad-int", ("generate", "--out", "{tmp}/w", "--scenes", "1", "--workers", "two"),
         "Invalid value for '--workers'"),
    Case("missing-option", ("generate", "--out", "{tmp}/w"), "Missing option '--scenes'"),
    Case("no-such-option", ("generate", "--out", "{tmp}/w", "--scenes", "1", "--bogus"),
         "No such option: --bogus"),
    Case("no-such-command", ("frobnicate",), "No such command 'frobnicate'"),
    # output paths, checked before the work: a file, under a file, not writable
    Case("generate-out-file", ("generate", "--out", "{file}", "--scenes", "1"),
         "{file}: is a file, not a folder"),
    Case("generate-out-under-file", ("generate", "--out", "{file}/w", "--scenes", "1"),
         "{file} is a file, not a folder"),
    Case("generate-out-unwritable", ("generate", "--out", UNWRITABLE, "--scenes", "1"),
         "cannot write in /sys"),
    Case("vocab-out-folder", ("vocab", "{data}", "--size", "4", "--out", "{tmp}"),
         "is a folder; give a file name"),
    Case("vocab-out-under-file", ("vocab", "{data}", "--size", "4", "--out", "{file}/v.npy"),
         "{file} is a file, not a folder"),
    Case("vocab-out-unwritable", ("vocab", "{data}", "--size", "4", "--out",
                                  UNWRITABLE + "/v.npy"), "cannot write in /sys"),
    Case("vocab-size-0", ("vocab", "{data}", "--size", "0", "--out", "{tmp}/v.npy"),
         "--size 0: a vocabulary needs at least 1 entry"),
    Case("targets-cache-is-file", ("targets", "{world}", "--vocab", "{vocab}",
                                   "--preset", "tiny"), "targets: is a file, not a folder"),
    Case("train-out-file", ("train", "{data}", "--preset", "tiny", "--vocab", "{vocab}",
                            "--out", "{file}"), "{file}: is a file, not a folder"),
    Case("train-out-under-file", ("train", "{data}", "--preset", "tiny", "--vocab", "{vocab}",
                                  "--out", "{file}/run"), "{file} is a file, not a folder"),
    Case("train-out-unwritable", ("train", "{data}", "--preset", "tiny", "--vocab", "{vocab}",
                                  "--out", UNWRITABLE), "cannot write in /sys"),
    Case("eval-out-file", ("eval", "{data}", "--checkpoint", "{ckpt}", "--out", "{file}"),
         "{file}: is a file, not a folder"),
    Case("eval-out-under-file", ("eval", "{data}", "--checkpoint", "{ckpt}", "--out",
                                 "{file}/e"), "{file} is a file, not a folder"),
    Case("eval-out-unwritable", ("eval", "{data}", "--checkpoint", "{ckpt}", "--out",
                                 UNWRITABLE), "cannot write in /sys"),
    Case("viz-out-folder", ("viz", "scene", "{data}", "--out", "{tmp}"),
         "is a folder; give a file name"),
    Case("viz-out-under-file", ("viz", "scene", "{data}", "--out", "{file}/s.png"),
         "{file} is a file, not a folder"),
    Case("viz-out-unwritable", ("viz", "scene", "{data}", "--out", UNWRITABLE + "/s.png"),
         "cannot write in /sys"),
    Case("demo-out-file", ("demo", "--quick", "--out", "{file}"),
         "{file}: is a file, not a folder"),
    # values that are not numbers, not positive or not a device
    Case("generate-seconds-nan", ("generate", "--out", "{tmp}/w", "--scenes", "1",
                                  "--seconds", "nan"), "--seconds nan: not a finite number"),
    Case("generate-seconds-inf", ("generate", "--out", "{tmp}/w", "--scenes", "1",
                                  "--seconds", "inf"), "--seconds inf: not a finite number"),
    Case("viz-time-nan", ("viz", "scene", "{data}", "--time", "nan", "--out", "{tmp}/s.png"),
         "--time nan: not a finite number"),
    Case("train-max-steps-0", ("train", "{data}", "--out", "{tmp}/run", "--max-steps", "0"),
         "Invalid value for '--max-steps'"),
    Case("bench-scorer-0-candidates", ("bench", "scorer", "--candidates", "0"),
         "Invalid value for '--candidates'"),
    Case("bench-planner-tpu", ("bench", "planner", "--device", "tpu"),
         "--device 'tpu': choose cpu, cuda or cuda:K"),
    Case("eval-config-weights-disagree", ("eval", "{data}", "--checkpoint", "{badckpt}",
                                          "--out", "{tmp}/e", "--no-pdm"),
         "bad.json: not the config bad.safetensors was saved with"),
    Case("eval-split", ("eval", "{data}", "--checkpoint", "{ckpt}", "--split", "test",
                        "--out", "{tmp}/e"), "--split 'test': choose val, train, all or heldout"),
    Case("eval-pdm-convention", ("eval", "{data}", "--checkpoint", "{ckpt}", "--pdm-convention",
                                 "nuplan", "--out", "{tmp}/e"),
         "--pdm-convention 'nuplan': choose navsim or momworld"),
    # refused commands leave nothing behind
    Case("generate-other-arguments", ("generate", "--out", "{world}", "--scenes", "1",
                                      "--seconds", "5", "--warmup", "2", "--workers", "1",
                                      "--networks", "1", "--seed", "3"),
         "holds scenes made with other arguments (seed differ)"),
    Case("generate-bad-net", ("generate", "--out", "{tmp}/w", "--scenes", "1", "--net",
                              "{tmp}/broken.net.xml"), "not a readable SUMO network"),
    Case("generate-missing-net", ("generate", "--out", "{tmp}/w", "--scenes", "1", "--net",
                                  "{tmp}/missing.net.xml"),
         "--net {tmp}/missing.net.xml: no such file"),
    Case("train-accelerator-tpu", ("train", "{data}", "--preset", "tiny", "--vocab", "{vocab}",
                                   "--out", "{tmp}/run", "--accelerator", "tpu"),
         "--accelerator 'tpu': choose cpu, gpu or auto"),
]


def _tree(folder: Path) -> dict[str, str]:
    """Every file and folder under `folder` -> sha256 of its bytes ('dir' for folders)."""
    tree = {}
    for path in sorted(folder.rglob("*")):
        rel = str(path.relative_to(folder))
        tree[rel] = "dir" if path.is_dir() else hashlib.sha256(path.read_bytes()).hexdigest()
    return tree


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    """A real one-scene SUMO world, made by the CLI; its targets cache path is a file."""
    folder = tmp_path_factory.mktemp("world") / "w"
    argv = ["generate", "--out", str(folder), "--scenes", "1", "--seconds", "5", "--warmup",
            "2", "--workers", "1", "--networks", "1"]
    _run(argv)
    (folder / "targets").write_text("not a folder\n")
    return folder


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> dict[str, Path]:
    """A tiny checkpoint, and one whose config JSON disagrees with its weights."""
    folder = tmp_path_factory.mktemp("models")
    cfg = preset_config("tiny")
    vocab = torch_vocab(cfg)
    good, bad = folder / "good.safetensors", folder / "bad.safetensors"
    save_model(MomWorld(cfg, vocab), good)
    save_model(MomWorld(cfg, vocab), bad)
    other = json.loads(config_path(bad).read_text())
    other["model"]["dim"] = 2 * other["model"]["dim"]
    config_path(bad).write_text(json.dumps(other))
    import numpy as np

    np.save(folder / "vocab.npy", vocab.numpy())
    return {"ckpt": good, "badckpt": bad, "vocab": folder / "vocab.npy"}


def torch_vocab(cfg):
    from momworld.model.example_inputs import arc_vocabulary

    d = cfg.data
    return arc_vocabulary(cfg.model.scorer.num_candidates, d.num_waypoints, d.waypoint_interval)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case, tmp_path, data_dir, world, models, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file.txt").write_text("a file where a folder is expected\n")
    (tmp_path / "broken.net.xml").write_text("<net>not a network")
    names = {"tmp": tmp_path, "data": data_dir, "file": tmp_path / "file.txt", "world": world,
             **models}
    fill = lambda text: text.format(**{k: str(v) for k, v in names.items()})  # noqa: E731
    watched = [tmp_path, data_dir, world, models["ckpt"].parent]
    before = [_tree(folder) for folder in watched]
    expect_refusal([fill(a) for a in case.argv], capsys, fill(case.phrase), code=case.code)
    assert [_tree(folder) for folder in watched] == before, "a refused command left files"


def test_console_script_without_click(tmp_path):
    """The installed entry point in a fresh interpreter, `click` unimportable: one line."""
    code = ("import sys; sys.modules['click'] = None; sys.argv = ['momworld', 'generate', "
            f"'--out', {str(tmp_path / 'w')!r}, '--scenes', '1', '--workers', 'two']; "
            "from momworld.cli.main import main; main()")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, env=dict(os.environ, COLUMNS="80"))
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "Invalid value for '--workers'" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "w").exists()


def test_an_internal_error_is_not_masked(monkeypatch):
    """A bug (not a user's mistake) keeps its traceback: it is raised, not turned into exit 2."""
    from momworld.cli import viz

    def broken(*args, **kwargs):
        raise RuntimeError("internal failure")

    monkeypatch.setattr(viz, "check_finite", broken)
    with pytest.raises(RuntimeError, match="internal failure"):
        _run(["viz", "scene", "anywhere"])


def _can_mount_read_only(tmp: Path) -> bool:
    """Whether this machine lets us bind a folder read-only in a private mount namespace."""
    if shutil.which("unshare") is None:
        return False
    (tmp / "probe-src").mkdir()
    (tmp / "probe-mnt").mkdir()
    script = (f"mount --bind {tmp}/probe-src {tmp}/probe-mnt && "
              f"mount -o remount,bind,ro {tmp}/probe-mnt")
    return subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True,
                          timeout=30).returncode == 0


def test_read_only_filesystem(tmp_path, data_dir, models):
    """A real read-only filesystem (a read-only bind mount, which stops root too): targets
    cannot write its cache in DATA, vocab / train cannot write their outputs; each says so
    in one line before any work, and nothing appears there."""
    if not _can_mount_read_only(tmp_path):
        pytest.skip("no read-only bind mounts here (needs unshare and mount)")
    ro, src = tmp_path / "ro", tmp_path / "src"
    shutil.copytree(data_dir, src / "data")
    ro.mkdir()
    commands = [
        ["targets", f"{ro}/data", "--vocab", str(models["vocab"]), "--preset", "tiny"],
        ["vocab", f"{ro}/data", "--size", "4", "--out", f"{ro}/v.npy"],
        ["train", f"{ro}/data", "--preset", "tiny", "--vocab", str(models["vocab"]), "--out",
         f"{ro}/run"],
    ]
    # one interpreter runs the three commands (each through the real entry point)
    runner = ("import sys\nfrom momworld.cli.main import main\n"
              f"for argv in {commands!r}:\n"
              "    sys.argv = ['momworld', *argv]\n"
              "    try:\n        main()\n    except SystemExit as exc:\n"
              "        print('status', exc.code, file=sys.stderr, flush=True)\n")
    (tmp_path / "runner.py").write_text(runner)
    script = (f"mount --bind {src} {ro} && mount -o remount,bind,ro {ro} || exit 99\n"
              f"{sys.executable} {tmp_path}/runner.py")
    proc = subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True,
                          text=True, timeout=300)
    lines = proc.stderr.strip().splitlines()
    assert "Traceback" not in proc.stderr and len(lines) == 2 * len(commands), proc.stderr
    for k in range(len(commands)):
        assert "cannot write in" in lines[2 * k] and "Read-only file system" in lines[2 * k]
        assert lines[2 * k + 1] == "status 2"
    assert sorted(p.name for p in src.iterdir()) == ["data"]
    assert _tree(src / "data") == _tree(data_dir)
