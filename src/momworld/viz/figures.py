"""Report figures: candidate-score heat maps, consecutive planning frames, momentum gates over
the rollout, training curves. Each function writes one PNG (atomically) and returns its path."""

from __future__ import annotations

import csv
import os
import tempfile
from pathlib import Path

import numpy as np

from momworld.viz.scene import draw_scene

__all__ = ["plot_candidates", "plot_consecutive", "plot_gates", "plot_training_curves"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out: str | Path) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=".png", dir=out.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
        _plt().close(fig)
    return out


def _trajectory(ax, traj: np.ndarray, colour: str, label: str, style: str = "-", lw=1.8, z=9):
    xy = np.concatenate([np.zeros((1, 2)), np.asarray(traj)[:, :2]])  # the current pose first
    ax.plot(xy[:, 0], xy[:, 1], style, color=colour, lw=lw, label=label, zorder=z)
    ax.scatter(xy[1:, 0], xy[1:, 1], s=6, color=colour, zorder=z)


def _zoom(ax, trajs: list[np.ndarray], margin: float = 15.0) -> None:
    pts = np.concatenate([np.asarray(t)[:, :2] for t in trajs] + [np.zeros((1, 2))])
    lo, hi = pts.min(0) - margin, pts.max(0) + margin
    centre, half = (lo + hi) / 2, max(hi - lo) / 2
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)


def plot_candidates(scene, step: int, vocab: np.ndarray, scores: np.ndarray,
                    base_plan: np.ndarray, refined_plan: np.ndarray, gt: np.ndarray,
                    out: str | Path, top: int = 200, title: str = "") -> Path:
    """Bird's-eye view with the `top` best-scored candidates as a heat of trajectories
    (vocab (N, T, 3), scores (N,) S_i), the base plan tau0, the refined plan and the GT."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 7))
    draw_scene(ax, scene, step, radius=60.0, future=0.0)
    order = np.argsort(scores)[-top:]  # ascending: best drawn last
    s = scores[order]
    norm = (s - s.min()) / max(float(s.max() - s.min()), 1e-9)
    cmap = plt.get_cmap("viridis")
    for i, w in zip(order, norm):
        xy = np.concatenate([np.zeros((1, 2)), vocab[i, :, :2]])
        ax.plot(xy[:, 0], xy[:, 1], color=cmap(w), lw=0.7, alpha=0.25 + 0.6 * w, zorder=7)
    _trajectory(ax, gt, "black", "GT", "--")
    _trajectory(ax, base_plan, "#d62728", "base plan (tau0)")
    _trajectory(ax, refined_plan, "#1f77b4", "refined (MoFlow + HARF)")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(float(s.min()), float(s.max())))
    fig.colorbar(sm, ax=ax, fraction=0.046, pad=0.04, label=f"score S_i (top {len(order)})")
    _zoom(ax, [gt, base_plan, refined_plan, vocab[order[-20:]].reshape(-1, 3)])
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title(title, fontsize=9)
    return _save(fig, out)


def plot_consecutive(scene, steps: list[int], plans: dict[str, list[np.ndarray]],
                     gts: list[np.ndarray], out: str | Path, title: str = "") -> Path:
    """Consecutive planning frames of one scene: per frame, each method's plan and the GT.
    plans: method -> one (T, 3) plan per frame (ego frame of that frame)."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(steps), figsize=(5 * len(steps), 5))
    colours = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"]
    for j, (ax, step) in enumerate(zip(np.atleast_1d(axes), steps)):
        draw_scene(ax, scene, step, radius=60.0, future=0.0)
        for (name, per_frame), colour in zip(plans.items(), colours):
            _trajectory(ax, per_frame[j], colour, name)
        _trajectory(ax, gts[j], "black", "GT", "--")
        _zoom(ax, [gts[j], *[p[j] for p in plans.values()]])
        ax.set_title(f"t = {step * scene.dt:.1f} s", fontsize=9)
        ax.legend(loc="upper left", fontsize=7)
    fig.suptitle(title, fontsize=10)
    return _save(fig, out)


def plot_gates(cases: dict[str, tuple[np.ndarray, np.ndarray]], rollout_interval: float,
               out: str | Path) -> Path:
    """Retention rho_k and reset g_k (mean over D, with the 10-90 % band over D) along the
    rollout. cases: label -> (retention (H, D), reset (H, D))."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharex=True)
    for (label, (rho, g)), colour in zip(cases.items(), ["#1f77b4", "#d62728", "#2ca02c"]):
        k = rollout_interval * np.arange(1, len(rho) + 1)
        for ax, gate in zip(axes, (rho, g)):
            ax.plot(k, gate.mean(-1), color=colour, label=label)
            ax.fill_between(k, np.quantile(gate, 0.1, -1), np.quantile(gate, 0.9, -1),
                            color=colour, alpha=0.15)
    axes[0].set_title("retention gate rho_k")
    axes[1].set_title("reset gate g_k")
    for ax in axes:
        ax.set_xlabel("rollout time k dt [s]")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return _save(fig, out)


def _read_metrics(csv_path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Lightning CSVLogger metrics.csv -> column -> (steps, values), NaN rows dropped."""
    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    out = {}
    for col in rows[0].keys() if rows else []:
        if col in ("step", "epoch"):
            continue
        pts = [(float(r["step"]), float(r[col])) for r in rows if r.get(col) not in ("", None)]
        if pts:
            steps, vals = np.array(pts).T
            out[col] = (steps, vals)
    return out


def plot_training_curves(runs: dict[str, Path], out: str | Path) -> Path:
    """Total training and validation loss of each run, plus MomWorld's loss terms.
    runs: label -> the run's CSV metrics file."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for (label, path), colour in zip(runs.items(), ["#1f77b4", "#d62728", "#2ca02c"]):
        m = _read_metrics(path)
        train_key = "train/loss_step" if "train/loss_step" in m else "train/loss"
        for key, style in ((train_key, "-"), ("val/loss", "o--")):
            if key in m:
                axes[0].plot(*m[key], style, color=colour, ms=3, lw=1,
                             label=f"{label} {key.removesuffix('_step')}")
    first = _read_metrics(next(iter(runs.values())))
    terms = [k for k in first if k.startswith("train/") and k.endswith("_step")
             and k != "train/loss_step"]
    for key in terms:
        steps, vals = first[key]
        if np.all(vals > 0):
            axes[1].plot(steps, vals, label=key.removeprefix("train/").removesuffix("_step"),
                         lw=1)
    axes[0].set_title("total loss")
    axes[1].set_title(f"{next(iter(runs))}: loss terms")
    for ax in axes:
        ax.set_xlabel("optimiser step")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    return _save(fig, out)
