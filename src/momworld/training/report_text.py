"""What the demo report's tables and figures show, in words and computed from the results:
MoFlow's change of the plan, MomWorld against its baselines, the checkpoint used, the note
on the base planner under every table that shows it, and the figure captions."""

from __future__ import annotations

import numpy as np

__all__ = ["BASE_PLANNER_NOTE", "annotate_base_rows", "checkpoint_sentence", "comparison_lines",
           "difference_interval", "moflow_effect", "moflow_lines"]

BASE_PLANNER_NOTE = ("*Base planner*: candidate scoring on the current scene queries Q_t "
                     "alone, every MomWorld part off (the component table's base row). The "
                     "paper's base planner is MomAD, which is not reimplemented here.")


def annotate_base_rows(markdown: str, label: str = "Base planner",
                       note: str = BASE_PLANNER_NOTE) -> str:
    """Put `note` under every Markdown table that has a row starting with `label`."""
    lines = markdown.splitlines()
    out: list[str] = []
    in_table = has_row = False
    for line in lines + [""]:
        is_row = line.startswith("|")
        if in_table and not is_row:
            if has_row:
                out += ["", note]
            in_table = has_row = False
        if is_row:
            in_table = True
            has_row |= line.startswith(f"| {label}")
        out.append(line)
    return "\n".join(out[:-1]) + ("\n" if markdown.endswith("\n") else "")


def moflow_effect(refined: np.ndarray, base: np.ndarray) -> dict[str, float | np.ndarray]:
    """How far MoFlow moved the plans: refined, base (S, T, 3) -> per waypoint (S, T) xy
    displacement `moved`, its mean, its mean at the last waypoint, the share of samples whose
    plan moved by more than 0.1 m anywhere."""
    moved = np.linalg.norm(np.asarray(refined)[..., :2] - np.asarray(base)[..., :2], axis=-1)
    return {"moved": moved, "mean": float(moved.mean()), "last": float(moved[:, -1].mean()),
            "share_moved": float((moved.max(-1) > 0.1).mean())}


def _pct(new: float, old: float) -> str:
    if not np.isfinite(old) or old == 0:
        return "n/a"
    return f"{100.0 * (new - old) / old:+.1f}%"


def _avg_l2(ol) -> float:
    return float(np.mean([ol.l2_at(h, "stp3") for h in ol.horizons]))


def _avg_col(ol) -> float:
    return float(np.mean([ol.collision_at(h, "stp3") for h in ol.horizons]))


def _avg_tpc(ol) -> float:
    return float(np.mean([ol.tpc_at(h, "aligned") for h in ol.tpc_horizons]))


def moflow_lines(result, refined_name: str, base_name: str, gate: float) -> list[str]:
    """Sentences on MoFlow's effect: how far it moved the plan and what that did to L2 / TPC."""
    r, b = result.method(refined_name), result.method(base_name)
    eff = moflow_effect(r.plans, b.plans)
    ro, bo = r.open_loop, b.open_loop
    l2r, l2b = _avg_l2(ro), _avg_l2(bo)
    tr, tb = _avg_tpc(ro), _avg_tpc(bo)
    hs = [h for h in (3.0, 6.0) if h in ro.horizons]
    at = "; ".join(f"L2@{h:g} {ro.l2_at(h, 'stp3'):.3f} vs {bo.l2_at(h, 'stp3'):.3f} m"
                   for h in hs)
    return [
        f"- MoFlow changed the plan by {eff['mean']:.3f} m on average over the waypoints of "
        f"the {len(r.plans)} samples ({eff['last']:.3f} m at the last waypoint; "
        f"{100 * eff['share_moved']:.0f}% of the plans moved by more than 0.1 m somewhere); the "
        f"learned HARF gate is sigma(b) = {gate:.3f}.",
        f"- With MoFlow against its own base plan tau0: L2 Avg {l2r:.3f} vs {l2b:.3f} m "
        f"({_pct(l2r, l2b)}; {at}), aligned TPC Avg {tr:.3f} vs {tb:.3f} m ({_pct(tr, tb)}).",
    ]


def difference_interval(ours, other, groups: np.ndarray, stat, resamples: int = 2000,
                        seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of stat(ours) - stat(other) under a paired cluster bootstrap: whole
    groups (e.g. scenes, whose samples are correlated) are drawn with replacement and both
    planners are scored on the same draw. ours, other: `OpenLoopResult`s of the same samples;
    groups (S,) a label per sample; stat(OpenLoopResult) -> float."""
    groups = np.asarray(groups)
    labels = np.unique(groups)
    members = [np.nonzero(groups == g)[0] for g in labels]
    rng = np.random.default_rng(seed)
    diffs = np.empty(resamples)
    for b in range(resamples):
        idx = np.concatenate([members[i] for i in rng.integers(0, len(labels), len(labels))])
        diffs[b] = stat(ours.take(idx)) - stat(other.take(idx))
    tail = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.nanpercentile(diffs, [tail, 100.0 - tail])
    return float(lo), float(hi)


def comparison_lines(result, ours: str = "MomWorld",
                     others: tuple[str, ...] = ("Base planner", "Constant velocity",
                                                "PDM-Closed"),
                     groups: np.ndarray | None = None) -> list[str]:
    """One sentence per baseline: L2 Avg, collision Avg (stp3, shown horizons) and aligned TPC
    of `ours` against it, with the relative change; with `groups` (S,) (the scene of each
    sample), each difference also gets its 95 % paired bootstrap interval over the groups."""
    names = {m.name for m in result.methods}
    o = result.method(ours).open_loop
    lines = []
    for other in (n for n in others if n in names):
        p = result.method(other).open_loop
        ci = {}
        if groups is not None:
            ci = {k: difference_interval(o, p, groups, f) for k, f in
                  (("l2", _avg_l2), ("col", _avg_col), ("tpc", _avg_tpc))}

        def diff(key: str, unit: str) -> str:
            if key not in ci:
                return ""
            lo, hi = ci[key]
            return f"; difference [{lo:+.2f}, {hi:+.2f}]{unit}"

        lines.append(
            f"- {ours} vs {other}: L2 Avg {_avg_l2(o):.3f} vs {_avg_l2(p):.3f} m "
            f"({_pct(_avg_l2(o), _avg_l2(p))}{diff('l2', ' m')}), collision Avg "
            f"{_avg_col(o):.2f} vs {_avg_col(p):.2f}% ({_pct(_avg_col(o), _avg_col(p))}"
            f"{diff('col', ' points')}), aligned TPC Avg {_avg_tpc(o):.3f} vs "
            f"{_avg_tpc(p):.3f} m ({_pct(_avg_tpc(o), _avg_tpc(p))}{diff('tpc', ' m')}).")
    if groups is not None and lines:
        lines.append(f"- The bracketed ranges are 95 % intervals of each difference ({ours} minus "
                     f"the other), a paired bootstrap over the {len(np.unique(groups))} "
                     "validation scenes (2,000 resamples of whole scenes: samples of one scene "
                     "are correlated); a range that contains 0 is no evidence of a difference.")
    return lines


def checkpoint_sentence(steps: dict[str, int | None]) -> str:
    """Which checkpoint the report scores, and why not the best-validation one."""
    which = ", ".join(f"{name} step {step}" for name, step in steps.items())
    return ("- Checkpoints: the last one of each run (" + which + "). The checkpoint of "
            "lowest validation loss is not used: the validation split is the same held-out "
            "networks that this report evaluates, so choosing on it would select on the test "
            "set.")
