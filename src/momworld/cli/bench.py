"""`momworld bench ...`: latency benchmarks. `bench planner` prints one JSON line."""

from __future__ import annotations

import json
from dataclasses import replace

import torch
import typer

__all__ = ["bench_app", "planner", "register", "scorer"]

bench_app = typer.Typer(name="bench", help="Latency benchmarks (one JSON line each).",
                        no_args_is_help=True)


def _check_device(device: str) -> None:
    """cpu, cuda or cuda:K of a visible GPU; anything else is a usage error."""
    from momworld.cli.main import UsageError

    kind, _, index = device.partition(":")
    if kind not in ("cpu", "cuda") or (index and not index.isdigit()) or (kind == "cpu" and index):
        raise UsageError(f"--device {device!r}: choose cpu, cuda or cuda:K")
    if kind == "cuda" and not torch.cuda.is_available():
        raise UsageError(f"--device {device}: CUDA is not available on this machine")
    if kind == "cuda" and index and int(index) >= torch.cuda.device_count():
        raise UsageError(f"--device {device}: this machine has {torch.cuda.device_count()} "
                         "CUDA device(s)")


@bench_app.command("planner")
def planner(
    preset: str = typer.Option("navsim", help="config preset"),
    candidates: int = typer.Option(0, help="vocabulary size N (0: the preset's)"),
    batch_size: int = typer.Option(1, help="scenes per forward pass"),
    repeats: int = typer.Option(5, min=1, help="timed repetitions (median reported)"),
    threads: int = typer.Option(0, help="torch CPU threads (0: torch default)"),
    device: str = typer.Option("cpu", help="cpu or cuda"),
    precision: str = typer.Option("", help="decoder precision fp32, bf16 or fp16 (default: "
                                  "the preset's model.scorer.precision)"),
    set_: list[str] = typer.Option([], "--set", help="dotted config override, repeatable"),
    image_size: str = typer.Option("128x352", help="camera presets: image size HxW of the six "
                                   "rendered views"),
) -> None:
    """Per-component planner latency (encoder, MoLWM, scoring, MoFlow; with a camera preset the
    encoder as image backbone and lifting) on random inputs (camera presets: rendered views)."""
    from momworld.cli.main import UsageError
    from momworld.config import ConfigError, preset_config
    from momworld.model.example_inputs import arc_vocabulary, example_batch
    from momworld.model.planner import MomWorld
    from momworld.model.timing import time_planner

    if threads > 0:
        torch.set_num_threads(threads)
    _check_device(device)
    overrides = list(set_) + ([f"model.scorer.num_candidates={candidates}"] if candidates else [])
    overrides += [f"model.scorer.precision={precision}"] if precision else []
    try:
        cfg = preset_config(preset, overrides)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    from momworld.model.precision import cpu_capability, precision_supported

    unsupported = precision_supported(cfg.model.scorer.precision, device)
    if unsupported:
        raise UsageError(f"--precision {cfg.model.scorer.precision.value}: {unsupported}")
    if batch_size < 1:
        raise UsageError("--batch-size must be >= 1")
    n, d = cfg.model.scorer.num_candidates, cfg.data
    torch.manual_seed(0)
    model = MomWorld(cfg, arc_vocabulary(n, d.num_waypoints, d.waypoint_interval)).to(device)
    inputs = example_batch(d, batch_size).inputs
    camera = cfg.model.encoder.kind.value == "camera"
    if camera:
        inputs = _with_rendered_views(inputs, image_size)
    t = time_planner(model, inputs.to(device), repeats=repeats)
    latency = {"encoder": round(t.encoder_ms, 2)}
    if camera:
        latency |= {"backbone": round(t.backbone_ms, 2), "lifting": round(t.lifting_ms, 2)}
    latency |= {"molwm": round(t.molwm_ms, 2), "scoring": round(t.scoring_ms, 2),
                "moflow": round(t.moflow_ms, 2)}
    print(json.dumps({
        "preset": preset, "candidates": n, "batch_size": batch_size,
        **({"image_size": image_size} if camera else {}),
        "latency_ms": latency,
        "cpu_ms": {k: round(v, 2) for k, v in (t.cpu_ms or {}).items()},
        "cpu_share": {k: round(v, 4) for k, v in t.cpu_shares().items()},
        "total_ms_per_scene": round(t.total_ms / batch_size, 2),
        "moflow_share": round(t.moflow_ms / t.total_ms, 4),
        "precision": cfg.model.scorer.precision.value,
        "device": torch.cuda.get_device_name(0) if device.startswith("cuda") else "cpu",
        "cpu": cpu_capability(),
        "threads": torch.get_num_threads(),
    }))


def _with_rendered_views(inputs, image_size: str):
    """Planner inputs with the six nuScenes-like views of a synthetic scene (current and
    history frames), repeated over the batch."""
    import numpy as np

    from momworld.cli.main import UsageError
    from momworld.data.cameras import SurroundRenderer, nuscenes_like_rig, with_images
    from momworld.data.synthetic import straight_road_scene

    try:
        h, w = (int(x) for x in image_size.lower().split("x"))
        rig = nuscenes_like_rig(h, w)
    except ValueError:
        raise UsageError(f"--image-size: expected HxW such as 128x352, got {image_size!r}") \
            from None
    scene = straight_road_scene(num_steps=10, seed=0)
    renderer, b = SurroundRenderer(rig), inputs.history_valid.shape[0]
    now, before = (np.repeat(renderer.render(scene, s)[None], b, 0) for s in (5, 0))
    return replace(inputs, current=with_images(inputs.current, now, rig),
                   history=with_images(inputs.history, before, rig))


@bench_app.command("scorer")
def scorer(
    candidates: int = typer.Option(16384, min=1, help="candidate plans scored in one scene"),
    agents: int = typer.Option(30, min=0, help="agents in the synthetic scene"),
    reference_subset: int = typer.Option(16, min=1, help="candidates scored by the reference"),
    repeats: int = typer.Option(3, min=1, help="timed repetitions (median reported)"),
    threads: int = typer.Option(1, help="CPU threads for numpy/torch (0: library default)"),
    convention: str = typer.Option("navsim", help="PDM convention: navsim or momworld"),
) -> None:
    """PDM scorer throughput: vectorised scorer vs the shapely reference (one JSON line)."""
    from threadpoolctl import threadpool_limits

    from momworld.metrics.pdm.benchmark import run_scorer_benchmark

    from momworld.cli.main import UsageError

    if convention not in ("navsim", "momworld"):
        raise UsageError(f"--convention {convention!r}: choose navsim or momworld")
    if threads > 0:
        torch.set_num_threads(threads)
    with threadpool_limits(threads if threads > 0 else None):
        out = run_scorer_benchmark(candidates, agents, reference_subset, repeats,
                                   convention=convention)
    print(json.dumps(out | {"threads": threads}))


def register(app: typer.Typer) -> None:
    app.add_typer(bench_app, name="bench")
