"""CPU seconds of a closed-loop drive by component, cheap enough to leave on while timing.

`ComponentProfile` wraps the loop's parts (class methods and libsumo's step) for the duration
of a `with` block and charges each call's process CPU time to its component, less the time of
the components called inside it (self time); route set-up (`Simulation.reset`: trip files,
SUMO start, warm-up, inserting the ego) absorbs everything it calls. `other` is the rest of the
block: the drive loop itself, the logs, route bookkeeping not listed here.

CPU time (`time.process_time`: this process, all threads), not wall time: on a machine shared
with other jobs the ratios and CPU seconds are what carry over.
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager

__all__ = ["COMPONENTS", "ComponentProfile"]

# (component, owner, attribute): the owner's attribute is wrapped; owners are imported lazily
COMPONENTS = (
    ("setup", "momworld.sim.simulation:Simulation", "reset"),
    ("sumo step", "libsumo", "simulationStep"),
    ("sumo move ego", "libsumo:vehicle", "moveToXY"),
    ("sumo move ego", "libsumo:vehicle", "setSpeed"),
    ("recording", "momworld.data.sumo.recorder:Recorder", "record"),
    ("pose smoothing", "momworld.sim.simulation:Simulation", "_sumo_ego"),
    ("drivable check", "momworld.sim.simulation:Simulation", "on_drivable"),
    ("route tracking", "momworld.sim.progress:RouteTracker", "update"),
    ("route tracking", "momworld.sim.progress:RouteTracker", "position_on_element"),
    ("route tracking", "momworld.sim.progress:RouteTracker", "distance"),
    ("observation", "momworld.sim.observe:LiveObserver", "current"),
    ("observation", "momworld.sim.observe:LiveObserver", "window_scene"),
    ("model", "momworld.model.streaming:StreamingPlanner", "step"),
    ("planner (rest)", "momworld.sim.planners:ModelDrivePlanner", "plan"),
    ("planner (rest)", "momworld.sim.planners:PDMClosedDrivePlanner", "plan"),
    ("planner (rest)", "momworld.sim.planners:ConstantVelocityDrivePlanner", "plan"),
    ("controller", "momworld.sim.controller:EgoController", "follow"),
)


def _owner(path: str):
    import importlib

    module, _, attr = path.partition(":")
    obj = importlib.import_module(module)
    return getattr(obj, attr) if attr else obj


class ComponentProfile:
    """Self CPU seconds per component over the `with` blocks it is used in (see the module
    docstring). `seconds` maps component -> CPU seconds, `calls` component -> calls; `total`
    is the CPU seconds of the blocks."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.total = 0.0
        self._stack: list[list] = []  # [component, start, child seconds]

    def _wrap(self, name: str, fn):
        profile = self

        def timed(*args, **kwargs):
            stack = profile._stack
            if stack and stack[-1][0] == "setup":  # set-up owns all it calls
                return fn(*args, **kwargs)
            frame = [name, time.process_time(), 0.0]
            stack.append(frame)
            try:
                return fn(*args, **kwargs)
            finally:
                stack.pop()
                spent = time.process_time() - frame[1]
                profile.seconds[name] += spent - frame[2]
                profile.calls[name] += 1
                if stack:
                    stack[-1][2] += spent

        return timed

    @contextmanager
    def measure(self):
        """Wrap the components for the block; its CPU time adds to `total`."""
        saved = []
        for name, owner_path, attr in COMPONENTS:
            try:
                owner = _owner(owner_path)
            except (ImportError, AttributeError):
                continue
            original = owner.__dict__.get(attr) if isinstance(owner, type) else getattr(
                owner, attr, None)
            if original is None:
                continue
            saved.append((owner, attr, original))
            if isinstance(original, staticmethod):  # libsumo's domains are classes of these
                setattr(owner, attr, staticmethod(self._wrap(name, original.__func__)))
            else:
                setattr(owner, attr, self._wrap(name, original))
        start = time.process_time()
        try:
            yield self
        finally:
            self.total += time.process_time() - start
            for owner, attr, original in reversed(saved):
                setattr(owner, attr, original)

    def table(self) -> dict[str, dict[str, float]]:
        """component -> {cpu_s, share, calls}, largest first, `other` last."""
        rows = {k: v for k, v in sorted(self.seconds.items(), key=lambda kv: -kv[1])}
        rows["other"] = self.total - sum(rows.values())
        total = max(self.total, 1e-12)
        return {k: {"cpu_s": round(v, 3), "share": round(v / total, 3),
                    "calls": int(self.calls.get(k, 0))} for k, v in rows.items()}
