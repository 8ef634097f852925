"""Road networks: procedural ones made with SUMO's `netgenerate`, or a user's `.net.xml`.

A `NetworkSpec` is drawn deterministically from a seed; its name (e.g. `grid-3x3-s17`) is the
network's identity in scene metadata, used to split train/validation by map. A user's file is
named after its stem and its content (`user-osm-1a2b3c4d`), so two different files of the same
name stay two networks.

A stored network carries no header: SUMO's leading comment (the tool's configuration, with the
time of the run and the absolute output path) is dropped, so a folder made twice is the same
bytes and names no path of the machine that made it.
"""

from __future__ import annotations

import gzip
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from momworld.data.process_guard import die_with_parent

__all__ = ["KINDS", "NetworkError", "NetworkSpec", "build_network", "draw_network_specs",
           "netgenerate_binary", "strip_header", "user_network_spec"]

KINDS = ("grid", "spider", "random")
USER_HASH_CHARS = 8  # hex digits of the content hash in a user network's name
# comments before the root element: SUMO's "generated on <time> by ..." configuration header
_HEADER = re.compile(rb"\A(\s*<\?xml[^>]*\?>)?((?:\s*<!--.*?-->)+)", re.DOTALL)


class NetworkError(ValueError):
    """A network file is missing or unreadable, or no network could be built."""


@dataclass(frozen=True)
class NetworkSpec:
    """How to obtain one network: `kind` is grid/spider/random (netgenerate) or `file`.

    options: netgenerate options (kind-specific), as flat (name, value) pairs.
    """

    name: str
    kind: str
    options: tuple[tuple[str, str], ...] = ()
    source: str = ""
    pedestrians: bool = False
    meta: dict = field(default_factory=dict, compare=False, hash=False)


def netgenerate_binary() -> str:
    """The netgenerate executable: SUMO_HOME/bin (eclipse-sumo package) or the PATH."""
    try:
        import sumo

        candidate = os.path.join(sumo.SUMO_HOME, "bin", "netgenerate")
        if os.path.isfile(candidate):
            return candidate
    except ImportError:
        pass
    found = shutil.which("netgenerate")
    if found is None:
        raise NetworkError("netgenerate not found: install eclipse-sumo (pip install eclipse-sumo)")
    return found


def _draw_one(kind: str, rng: np.random.Generator, net_seed: int, pedestrians: bool) -> NetworkSpec:
    lanes = int(rng.integers(1, 4))  # 1-3 lanes
    speed = float(rng.choice([8.33, 11.11, 13.89, 16.67]))  # 30-60 km/h
    common = [("default.lanenumber", str(lanes)), ("default.speed", f"{speed:.2f}"),
              ("seed", str(net_seed)),
              # sum of incoming lane speeds (km/h) above which a junction gets a signal
              ("tls.guess.threshold", str(int(rng.choice([10, 10, 120]))))]
    if kind == "grid":
        nx, ny = int(rng.integers(2, 5)), int(rng.integers(2, 5))
        block = int(rng.integers(8, 19)) * 10  # 80-180 m
        opts = [("grid", ""), ("grid.x-number", str(nx)), ("grid.y-number", str(ny)),
                ("grid.x-length", str(block)), ("grid.y-length", str(int(block * rng.uniform(0.7, 1.3)))),
                ("grid.attach-length", str(int(rng.integers(6, 13)) * 10))]
        name = f"grid-{nx}x{ny}-l{lanes}-s{net_seed}"
    elif kind == "spider":
        arms, circles = int(rng.integers(4, 7)), int(rng.integers(2, 4))
        opts = [("spider", ""), ("spider.arm-number", str(arms)),
                ("spider.circle-number", str(circles)),
                ("spider.space-radius", str(int(rng.integers(8, 15)) * 10)),
                ("spider.omit-center", "true")]
        name = f"spider-{arms}x{circles}-l{lanes}-s{net_seed}"
    elif kind == "random":
        iters = int(rng.integers(15, 40))
        opts = [("rand", ""), ("rand.iterations", str(iters)),
                ("rand.min-distance", str(int(rng.integers(60, 100)))),
                ("rand.max-distance", str(int(rng.integers(150, 250)))),
                ("rand.min-angle", "60")]
        name = f"random-{iters}-l{lanes}-s{net_seed}"
    else:
        raise NetworkError(f"unknown network kind {kind!r}: choose from {', '.join(KINDS)}")
    return NetworkSpec(name + ("-ped" if pedestrians else ""), kind, tuple(opts + common), "",
                       pedestrians, {"lanes": lanes, "speed_limit": speed})


def draw_network_specs(count: int, kinds: tuple[str, ...], seed: int,
                       pedestrians: bool = False) -> list[NetworkSpec]:
    """`count` procedural networks, kinds taken in turn; deterministic in `seed`."""
    specs = []
    for k in range(count):
        rng = np.random.default_rng([seed, 7919, k])
        net_seed = int(rng.integers(0, 2**31 - 1)) % 100_000
        specs.append(_draw_one(kinds[k % len(kinds)], rng, net_seed, pedestrians))
    return specs


def user_network_spec(path: str | Path) -> NetworkSpec:
    """A user's `.net.xml` (or `.net.xml.gz`); named `user-<stem>-<8 hex digits of the
    file's sha256>`."""
    path = Path(path)
    if not path.is_file():
        raise NetworkError(f"{path}: no such network file (pass an existing SUMO .net.xml)")
    stem = path.name.removesuffix(".gz").removesuffix(".xml").removesuffix(".net")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:USER_HASH_CHARS]
    return NetworkSpec(f"user-{stem}-{digest}", "file", (), str(path.resolve()))


def strip_header(text: bytes) -> bytes:
    """The network without the comments between the XML declaration and the root element."""
    match = _HEADER.match(text)
    if match is None:
        return text
    declaration, rest = match.group(1), text[match.end():].lstrip()
    return declaration.strip() + b"\n" + rest if declaration else rest


def _store(text: bytes, target: Path) -> None:
    """Write the header-free network to `target` atomically."""
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(strip_header(text))
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _read_network(source: str) -> bytes:
    raw = Path(source).read_bytes()
    if raw[:2] == b"\x1f\x8b":  # gzip
        try:
            return gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise NetworkError(f"{source}: unreadable gzip file ({exc})") from exc
    return raw


def _netgenerate_args(spec: NetworkSpec, out: str) -> list[str]:
    args = [netgenerate_binary()]
    for key, value in spec.options:
        args.append(f"--{key}")
        if value:
            args.append(value)
    args += ["--tls.guess", "true", "--no-turnarounds.except-deadend", "true",
             "--junctions.corner-detail", "5",
             "--junctions.internal-link-detail", "16",  # smooth turns (SUMO's default is 5)
             "--output-file", out, "--no-warnings", "true"]
    if spec.pedestrians:
        args += ["--sidewalks.guess", "true", "--sidewalks.guess.max-speed", "30",
                 "--crossings.guess", "true"]
    return args


def build_network(spec: NetworkSpec, cache_dir: str | Path) -> Path:
    """The network's `.net.xml` in `cache_dir` (made once, written atomically, reused)."""
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    target = cache_dir / f"{spec.name}.net.xml"
    if target.is_file():
        return target
    if spec.kind == "file":
        _store(_read_network(spec.source), target)
        return target
    fd, tmp = tempfile.mkstemp(prefix=f".{spec.name}.", suffix=".net.xml", dir=cache_dir)
    os.close(fd)
    try:
        proc = subprocess.run(_netgenerate_args(spec, tmp), capture_output=True, text=True,
                              timeout=120, preexec_fn=die_with_parent)
        if proc.returncode != 0 or os.path.getsize(tmp) == 0:
            lines = (proc.stderr or proc.stdout).strip().splitlines()
            raise NetworkError(f"netgenerate failed for {spec.name}: "
                               f"{lines[-1] if lines else 'exit ' + str(proc.returncode)}")
        _store(Path(tmp).read_bytes(), target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target
