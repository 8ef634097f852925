"""Report figures: candidate-score heat maps, consecutive planning frames, momentum gates over
the rollout, training curves. Each function writes one PNG (atomically) and returns its path."""

from __future__ import annotations

import csv
import os
import tempfile
from pathlib import Path

import numpy as np

from momworld.viz.scene import draw_scene

__all__ = ["LOSS_FAMILIES", "METHOD_COLOURS", "PLAN_COLOURS", "loss_series", "plot_candidates",
           "plot_consecutive", "plot_gates", "plot_training_curves"]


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


# plan colours: none is a light-state colour (green, amber, red), the ego's orange, an agent's
# box colour or the candidate heat (grey scale)
PLAN_COLOURS = {"refined": "#00bcd4", "base": "#e7298a", "gt": "black"}
METHOD_COLOURS = ["#00bcd4", "#e7298a", "#6a3d9a", "#8c564b"]
CANDIDATE_CMAP = "Greys"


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
    finite = np.flatnonzero(np.isfinite(scores))
    order = finite[np.argsort(scores[finite])][-top:]  # ascending: best drawn last
    s = scores[order]
    norm = (s - s.min()) / max(float(s.max() - s.min()), 1e-9)
    cmap = plt.get_cmap(CANDIDATE_CMAP)
    for i, w in zip(order, norm):
        xy = np.concatenate([np.zeros((1, 2)), vocab[i, :, :2]])
        ax.plot(xy[:, 0], xy[:, 1], color=cmap(0.25 + 0.75 * w), lw=0.7, alpha=0.3 + 0.6 * w,
                zorder=7)
    _trajectory(ax, gt, PLAN_COLOURS["gt"], "GT (expert future)", "--")
    _trajectory(ax, base_plan, PLAN_COLOURS["base"], "base plan (tau0)")
    _trajectory(ax, refined_plan, PLAN_COLOURS["refined"], "refined plan (MoFlow + HARF)",
                ":", lw=2.2, z=10)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(float(s.min()), float(s.max())))
    fig.colorbar(sm, ax=ax, fraction=0.046, pad=0.04, label=f"score S_i (top {len(order)})")
    _zoom(ax, [gt, base_plan, refined_plan, vocab[order[-20:]].reshape(-1, 3)])
    ax.legend(loc="upper left", fontsize=7)
    ax.set_xlabel("x in the ego frame [m]")
    ax.set_ylabel("y in the ego frame [m]")
    ax.set_title(title, fontsize=9)
    return _save(fig, out)


def plot_consecutive(scene, steps: list[int], plans: dict[str, list[np.ndarray]],
                     gts: list[np.ndarray], out: str | Path, title: str = "") -> Path:
    """Consecutive planning frames of one scene: per frame, each method's plan and the GT.
    plans: method -> one (T, 3) plan per frame (ego frame of that frame)."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(steps), figsize=(5 * len(steps), 5))
    for j, (ax, step) in enumerate(zip(np.atleast_1d(axes), steps)):
        draw_scene(ax, scene, step, radius=60.0, future=0.0)
        for (name, per_frame), colour in zip(plans.items(), METHOD_COLOURS):
            _trajectory(ax, per_frame[j], colour, name)
        _trajectory(ax, gts[j], PLAN_COLOURS["gt"], "GT (expert future)", "--")
        _zoom(ax, [gts[j], *[p[j] for p in plans.values()]])
        ax.set_title(f"t = {step * scene.dt:.1f} s", fontsize=9)
        ax.set_xlabel("x in the ego frame [m]")
        ax.set_ylabel("y in the ego frame [m]")
    _one_legend(fig, axes)
    fig.suptitle(title, fontsize=10)
    return _save(fig, out)


def _one_legend(fig, axes, ncol: int = 4) -> None:
    """The figure's single legend (each label once, from all panels), below the panels."""
    seen: dict[str, object] = {}
    for ax in np.atleast_1d(axes):
        for handle, label in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(label, handle)
        if ax.get_legend() is not None:  # e.g. the scene's own history / future legend
            ax.get_legend().remove()
    handles, labels = list(seen.values()), list(seen)
    if handles:
        fig.tight_layout()
        fig.legend(handles, labels, loc="upper center", ncol=ncol, fontsize=8, frameon=False,
                   bbox_to_anchor=(0.5, 0.0))


def plot_gates(cases: dict[str, tuple[np.ndarray, np.ndarray]], rollout_interval: float,
               out: str | Path, persistence_init: float | None = None,
               correction: dict | None = None) -> Path:
    """What the gates did. Retention rho_k and reset g_k (mean over D, with the 10-90 % band
    over D) along the rollout, against rho's initial value; cases: label -> (retention (H, D),
    reset (H, D)). correction (optional, the HARF panel): {"time" (T,) s, "moved" (S, T)
    |tau~ - tau0| in m per sample and waypoint, "gate" sigma(b), "gamma" (T,)}."""
    plt = _plt()
    panels = 3 if correction is not None else 2
    fig, axes = plt.subplots(1, panels, figsize=(5 * panels, 3.8))
    colours = ["#1f77b4", "#e7298a", "#6a3d9a", "#8c564b"]
    for (label, (rho, g)), colour in zip(cases.items(), colours):
        k = rollout_interval * np.arange(1, len(rho) + 1)
        for ax, gate in zip(axes[:2], (rho, g)):
            ax.plot(k, gate.mean(-1), color=colour, label=label)
            ax.fill_between(k, np.quantile(gate, 0.1, -1), np.quantile(gate, 0.9, -1),
                            color=colour, alpha=0.15)
    if persistence_init is not None:
        axes[0].axhline(persistence_init, color="grey", ls="--", lw=1,
                        label=f"rho at initialisation ({persistence_init:g})")
        axes[1].axhline(0.5, color="grey", ls=":", lw=1, label="g at initialisation (~0.5)")
    axes[0].set_title("retention gate rho_k (mean over D, 10-90 % band)", fontsize=9)
    axes[1].set_title("reset gate g_k (mean over D, 10-90 % band)", fontsize=9)
    for ax in axes[:2]:
        ax.set_ylabel("gate value")
        ax.set_xlabel("rollout time k dt [s]")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    if correction is not None:
        _correction_panel(axes[2], correction)
    _one_legend(fig, axes, ncol=3)
    return _save(fig, out)


def _correction_panel(ax, c: dict) -> None:
    moved = np.asarray(c["moved"])  # (S, T)
    t = np.asarray(c["time"])
    ax.plot(t, moved.mean(0), color="#00bcd4", label="|tau~ - tau0|, mean over samples")
    ax.fill_between(t, np.quantile(moved, 0.1, 0), np.quantile(moved, 0.9, 0), color="#00bcd4",
                    alpha=0.2, label="10-90 % of samples")
    gamma = np.asarray(c["gamma"])
    ax.set_title(f"HARF: sigma(b) = {c['gate']:.3f}; weight sigma(b) gamma_k "
                 f"{c['gate'] * gamma[0]:.3f} .. {c['gate'] * gamma[-1]:.3f}", fontsize=9)
    ax.set_xlabel("waypoint time [s]")
    ax.set_ylabel("MoFlow's change of the plan [m]")
    ax.grid(alpha=0.3)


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


# loss terms by family (`MomWorld.loss`); anything else in the log (subscores_present, rates)
# is not a loss and is not drawn
LOSS_FAMILIES = {
    "planning (L_plan)": ("imitation", "bce_nc", "bce_dac", "bce_ttc", "bce_ep", "bce_ddc",
                          "bce_lk", "bce_tlc"),
    "world model (L_world)": ("future", "momentum", "aux"),
    "MoFlow (L_MoFlow)": ("fm", "traj"),
}


FAMILY_CMAPS = {"planning (L_plan)": "Blues", "world model (L_world)": "Oranges",
                "MoFlow (L_MoFlow)": "Purples"}


def loss_series(metrics: dict, stage: str = "train") -> dict[str, dict[str, tuple]]:
    """family -> term -> (steps, values) of the logged loss terms of one stage (per step for
    training, per epoch for validation); terms that are all zero (switched off) are left out."""
    suffix = "_step" if stage == "train" else ""
    out: dict[str, dict[str, tuple]] = {}
    for family, terms in LOSS_FAMILIES.items():
        for term in terms:
            key = f"{stage}/{term}{suffix}"
            if key in metrics and np.any(metrics[key][1] > 0):
                out.setdefault(family, {})[term] = metrics[key]
    return out


def _few(steps) -> dict:
    """A marker on every point of a short series (a single logged point draws no line)."""
    return {"marker": "o", "ms": 3} if len(steps) < 20 else {}


def plot_training_curves(runs: dict[str, Path], out: str | Path) -> Path:
    """Panel 1: the total training loss (per step) and validation loss (per epoch) of each
    run. Then one panel per loss family of the first run (planning, world model, MoFlow), each
    term in its own colour. runs: label -> the run's CSV metrics file."""
    plt = _plt()
    first = _read_metrics(next(iter(runs.values())))
    families = loss_series(first)
    fig, axes = plt.subplots(1, 1 + len(families), figsize=(4.6 * (1 + len(families)), 3.8))
    axes = np.atleast_1d(axes)
    for (label, path), colour in zip(runs.items(), METHOD_COLOURS):
        m = _read_metrics(path)
        train_key = "train/loss_step" if "train/loss_step" in m else "train/loss"
        for key, style, what in ((train_key, "-", "training"), ("val/loss", "--", "validation")):
            if key in m:
                marker = {"marker": "o", "ms": 3} if what == "validation" else _few(m[key][0])
                axes[0].plot(*m[key], style, color=colour, lw=1, label=f"{label} {what}",
                             **marker)
    axes[0].set_title("total loss L (Eq. total_loss)", fontsize=9)
    for ax, (family, terms) in zip(axes[1:], families.items()):
        cmap = plt.get_cmap(FAMILY_CMAPS[family])
        shades = np.linspace(0.45, 0.95, max(len(terms), 2))
        for shade, (term, (steps, vals)) in zip(shades, terms.items()):
            ax.plot(steps, vals, color=cmap(shade), lw=1, label=term, **_few(steps))
        ax.set_title(f"{next(iter(runs))}: {family}, training", fontsize=9)
    _one_legend(fig, axes, ncol=8)
    for ax in axes:
        ax.set_xlabel("optimiser step")
        ax.set_ylabel("loss (log scale)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    return _save(fig, out)
