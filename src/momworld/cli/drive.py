"""`momworld drive`: closed-loop driving in SUMO (see `momworld.sim.runner`), and
`momworld viz drive DIR --route K`: the clip of one driven route."""

from __future__ import annotations

from pathlib import Path

import typer

from momworld.cli.executor_options import executor_option, executor_spec, ray_address_option
from momworld.cli.main import UsageError

__all__ = ["register"]

DEFAULT_ROUTES = 48


def _route_source(sources: list[str], count: int, seed: int):
    """(route set name, [(route, network file)]) of the positional arguments: nothing (the
    frozen default set), route-set names or JSON files, or `.net.xml` files (routes made on
    each with `make_routes`). Raises UsageError for a bad file or route."""
    from momworld.sim.route_gen import make_routes
    from momworld.sim.routes import (DEFAULT_ROUTE_SET, RouteError, load_route_set,
                                     validate_route_set)

    pairs, names = [], []
    try:
        for source in sources or [DEFAULT_ROUTE_SET]:
            if source.endswith((".net.xml", ".net.xml.gz")):
                path = Path(source)
                if not path.is_file():
                    raise UsageError(f"{source}: no such network file")
                routes = make_routes(path, count, seed)
                pairs += [(r, path.resolve()) for r in routes]
                names.append(path.name)
                continue
            route_set = load_route_set(source).first(count)
            validate_route_set(route_set)
            pairs += [(r, route_set.network_path(r)) for r in route_set.routes]
            names.append(route_set.name)
    except RouteError as exc:
        raise UsageError(str(exc)) from None
    if not pairs:
        raise UsageError(f"{', '.join(sources) or DEFAULT_ROUTE_SET}: no routes to drive")
    return "+".join(names), pairs


def _planner_spec(planner: str, checkpoint: Path | None, rate: float,
                  settings: tuple[str, ...] = ()):
    """The checked planner spec and its planning rate in Hz (the run's table states it);
    settings: `--set` overrides of a trained run's inference settings."""
    from momworld.model import CheckpointError
    from momworld.sim.planners import PLANNERS, PlannerSpec, load_streaming

    if planner not in PLANNERS:
        raise UsageError(f"--planner {planner}: unknown; choose one of {', '.join(PLANNERS)}")
    if rate < 0 or rate > 10:
        raise UsageError(f"--rate {rate}: the planning rate must be in (0, 10] Hz (0: the "
                         "preset's)")
    if rate > 0 and abs(10.0 / rate - round(10.0 / rate)) > 1e-6:
        raise UsageError(f"--rate {rate}: must divide the simulator's 10 Hz (10, 5, 2, 1 ...)")
    if planner in ("momworld", "base"):
        if checkpoint is None:
            raise UsageError(f"--planner {planner} needs --checkpoint RUN (a trained run "
                             "folder or .safetensors file)")
        from momworld.model.io import inference_config

        try:
            streaming = load_streaming(checkpoint, rate)
        except (CheckpointError, ValueError, OSError) as exc:
            raise UsageError(f"--checkpoint {checkpoint}: {exc}") from None
        try:
            inference_config(streaming.model.config, settings)
        except ValueError as exc:
            raise UsageError(f"--set {exc}") from None
        hz = rate or 1.0 / streaming.model.config.data.history_interval
        return PlannerSpec(planner, str(Path(checkpoint).resolve()), rate,
                           inference=tuple(settings)), hz
    if settings:
        raise UsageError(f"--set is for the momworld and base planners (a trained run's "
                         f"inference settings), not {planner}")
    if checkpoint is not None:
        raise UsageError(f"--checkpoint is for the momworld and base planners, not {planner}")
    if planner == "expert":
        return PlannerSpec(planner), 10.0
    return PlannerSpec(planner, "", rate), rate or 2.0


def _scenarios(value: str, route_ids: list[str]) -> str:
    """The scenario set to drive (`adversarial`: the frozen sumo-adversarial-v1, or a name or
    JSON path), checked to load and to hold events for at least one route ("" for none)."""
    if not value:
        return ""
    from momworld.sim.scenario_gen import ADVERSARIAL_SET
    from momworld.sim.scenarios import ScenarioError, load_scenario_set

    name = ADVERSARIAL_SET if value == "adversarial" else value
    try:
        scenario_set = load_scenario_set(name)
    except (ScenarioError, KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"--scenarios {value}: not a scenario set "
                         f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__}); "
                         "give adversarial, a set name or a JSON file") from None
    if not any(scenario_set.for_route(r) for r in route_ids):
        raise UsageError(f"--scenarios {value}: none of the {len(route_ids)} routes has events "
                         f"in it (its route set: {scenario_set.route_set})")
    return str(Path(name).resolve()) if Path(name).suffix else name


def _corruption(value: str, planner: str) -> str:
    """The checked `--corrupt` setting ("" for none); only the model planners read it."""
    if not value:
        return ""
    from momworld.data.corruptions import CorruptionError, parse_corruptions

    if planner not in ("momworld", "base"):
        raise UsageError(f"--corrupt is for the momworld and base planners, not {planner}")
    try:
        return "+".join(c.label for c in parse_corruptions(value))
    except CorruptionError as exc:
        raise UsageError(str(exc)) from None


def _sweep_axes(values: list[str], planner: str, corrupt: str, base: Path | None,
                scenarios: str):
    """The checked `--corrupt-sweep` axes ([] for none), `--base` only with a sweep."""
    if base is not None and not values:
        raise UsageError("--base is for a --corrupt-sweep (the base planner drives every "
                         "setting beside --planner momworld)")
    if not values:
        return []
    from momworld.data.corruptions import CorruptionError
    from momworld.sim.sweep import parse_sweep

    try:
        axes = [parse_sweep(v) for v in values]
    except CorruptionError as exc:
        raise UsageError(str(exc)) from None
    if planner not in ("momworld", "base"):
        raise UsageError(f"--corrupt-sweep is for the momworld and base planners, not {planner}")
    if corrupt:
        raise UsageError("--corrupt with --corrupt-sweep: the sweep drives each level itself")
    if scenarios:
        raise UsageError("--scenarios with --corrupt-sweep: run them as separate drives")
    if base is not None and planner != "momworld":
        raise UsageError("--base goes with --planner momworld (the base planner beside it)")
    return axes


def drive_command(
    sources: list[str] = typer.Argument(None, metavar="ROUTES_OR_NETS",
                                        help="Route-set names or JSON files, or SUMO .net.xml "
                                             "files (routes are made on each); default: the "
                                             "frozen set sumo-routes-v1."),
    planner: str = typer.Option(..., "--planner", help="momworld, base, pdm-closed, "
                                                       "constant-velocity or expert; several "
                                                       "comma-separated: each drives, one "
                                                       "table."),
    checkpoint: Path = typer.Option(None, "--checkpoint", help="Run folder (momworld, base)."),
    routes: int = typer.Option(DEFAULT_ROUTES, "--routes", help="Drive the first R routes "
                                                                "(per network for .net.xml)."),
    traffic: str = typer.Option("reactive", "--traffic", help="reactive or replay."),
    workers: int = typer.Option(2, "--workers", help="Parallel worker processes (0: drive "
                                                      "in this process)."),
    seed: int = typer.Option(0, "--seed", help="Run seed (traffic of every route)."),
    out: Path = typer.Option(Path("runs/drive"), "--out", help="Output folder (resumable)."),
    rate: float = typer.Option(0.0, "--rate", help="Planning rate in Hz (0: the preset's)."),
    clips: int = typer.Option(2, "--clips", help="Clips of the worst routes."),
    scenarios: str = typer.Option("", "--scenarios", help="Scripted adversarial events: "
                                                          "adversarial (sumo-adversarial-v1), "
                                                          "or a scenario-set name or JSON."),
    corrupt: str = typer.Option("", "--corrupt", help="Corrupt what the planner sees: "
                                                      "KIND:LEVEL[+KIND:LEVEL] (momworld, "
                                                      "base)."),
    corrupt_seed: int = typer.Option(0, "--corrupt-seed", help="Seed of the corruption draws."),
    corrupt_sweep: list[str] = typer.Option([], "--corrupt-sweep", help="KIND:L1,L2,... "
                                            "(repeatable): drive clean and at every level; "
                                            "table and degradation curves (momworld, base)."),
    base: Path = typer.Option(None, "--base", help="The base planner's run: swept beside "
                                                   "momworld (--corrupt-sweep), or for base "
                                                   "in a --planner list."),
    settings: list[str] = typer.Option([], "--set", help="KEY=VALUE (repeatable): drive a "
                                       "trained run with other inference settings, e.g. "
                                       "model.scorer.score_weights=3,3,3,3,6 (the keys of "
                                       "momworld.model.io.INFERENCE_KEYS)."),
    executor: str = executor_option(),
    ray_address: str = ray_address_option(),
) -> None:
    """Let a planner drive routes in SUMO against traffic; scores, tables and clips."""
    from momworld.cli.paths import check_output_dir
    from momworld.cli.progress import cli_console
    from momworld.sim.runner import DriveRequest, run_drives

    if traffic not in ("reactive", "replay"):
        raise UsageError(f"--traffic {traffic}: choose reactive or replay")
    if routes < 1 or workers < 0 or clips < 0:
        raise UsageError("--routes must be at least 1, --workers and --clips at least 0")
    if "," in planner:
        _compare(planner, checkpoint, base, list(sources or []), routes, traffic, workers, seed,
                 out, rate, clips, scenarios, corrupt, list(corrupt_sweep or []),
                 executor_spec(executor, ray_address), tuple(settings or ()))
        return
    axes = _sweep_axes(list(corrupt_sweep or []), planner, corrupt, base, scenarios)
    corruption = _corruption(corrupt, planner)
    settings = tuple(settings or ())
    spec, hz = _planner_spec(planner, checkpoint, rate, settings)
    specs = [spec] + ([_planner_spec("base", base, rate, settings)[0]] if base is not None
                      else [])
    check_output_dir(out)
    where = executor_spec(executor, ray_address)
    name, pairs = _route_source(list(sources or []), routes, seed)
    scenario_set = _scenarios(scenarios, [r.route_id for r, _ in pairs])
    console = cli_console()
    if axes:
        _sweep(name, pairs, specs, axes, traffic, seed, corrupt_seed, workers, out, hz, where,
               console)
        return
    console.print(f"driving {len(pairs)} routes of {name} with {planner} ({traffic} traffic, "
                  f"planning {hz:g} Hz, {workers} workers"
                  + (f", scenarios {scenario_set}" if scenario_set else "")
                  + (f", corrupt {corruption} seed {corrupt_seed}" if corruption else "")
                  + f") -> {out}")
    request = DriveRequest(name, tuple(pairs), spec, traffic, seed, workers, out, clips, hz,
                           scenario_set, corruption, corrupt_seed, where)
    result = run_drives(request, console)
    console.print(result.table)
    if result.skipped:
        console.print(f"{result.skipped} route(s) were already driven (resumed)")
    console.print(f"wrote {out / 'results.json'}, {out / 'report.md'}"
                  + (f" and {len(result.clips)} clip(s)" if result.clips else ""))


def _sweep(name, pairs, specs, axes, traffic, seed, corrupt_seed, workers, out, hz, where,
           console) -> None:
    from momworld.sim.sweep import SweepRequest, run_sweep, sweep_rich_table, sweep_settings

    settings = sweep_settings(axes)
    console.print(f"sweeping {len(settings)} settings x {len(specs)} planner(s) x {len(pairs)} "
                  f"routes of {name} ({traffic} traffic, planning {hz:g} Hz, {workers} workers, "
                  f"seed {seed}, corruption seed {corrupt_seed}) -> {out}")
    request = SweepRequest(name, tuple(pairs), tuple(specs), tuple(axes), out, traffic, seed,
                           corrupt_seed, workers, hz, where)
    result = run_sweep(request, console)
    console.print(sweep_rich_table(result))
    if result.skipped:
        console.print(f"{result.skipped} drive(s) were already done (resumed)")
    console.print(f"wrote {out / 'sweep.json'}, {out / 'sweep.md'}"
                  + (f" and {result.figure}" if result.figure else ""))


def _compare(planners, checkpoint, base, sources, routes, traffic, workers, seed, out, rate,
             clips, scenarios, corrupt, sweep, where, settings=()) -> None:
    """`--planner a,b,...`: every planner drives the routes (`sim.compare`): momworld with
    --checkpoint, base with --base (both with the `--set` inference settings); one table (and
    the per-event-type rows)."""
    from momworld.cli.paths import check_output_dir
    from momworld.cli.progress import cli_console
    from momworld.sim.compare import CompareRequest, compare_rich_table, parse_planners
    from momworld.sim.planners import PLANNERS

    try:
        names = parse_planners(planners, list(PLANNERS))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if corrupt or sweep:
        raise UsageError("--corrupt / --corrupt-sweep with several planners: corrupt one "
                         "model planner's drive, or sweep with --planner momworld --base RUN")
    runs = {"momworld": (checkpoint, "--checkpoint"), "base": (base, "--base")}
    for name, (run, option) in runs.items():
        if name in names and run is None:
            raise UsageError(f"--planner {planners}: {name} needs {option} RUN")
        if name not in names and run is not None:
            raise UsageError(f"{option} is for the {name} planner, which --planner {planners} "
                             "does not list")
    specs = [_planner_spec(n, runs[n][0] if n in runs else None, rate,
                           settings if n in runs else ()) for n in names]
    check_output_dir(out)
    name, pairs = _route_source(sources, routes, seed)
    scenario_set = _scenarios(scenarios, [r.route_id for r, _ in pairs])
    console = cli_console()
    console.print(f"driving {len(pairs)} routes of {name} with {', '.join(names)} ({traffic} "
                  f"traffic, {workers} workers, seed {seed}"
                  + (f", scenarios {scenario_set}" if scenario_set else "") + f") -> {out}")
    from momworld.sim.compare import run_compare

    request = CompareRequest(name, tuple(pairs), tuple(s for s, _ in specs),
                             tuple(hz for _, hz in specs), out, traffic, seed, workers, clips,
                             scenario_set, where)
    result = run_compare(request, console)
    console.print(compare_rich_table(result))
    if result.skipped:
        console.print(f"{result.skipped} drive(s) were already done (resumed)")
    console.print(f"wrote {out / 'compare.json'}, {out / 'compare.md'} and one folder per "
                  "planner")


def viz_drive_command(
    folder: Path = typer.Argument(..., help="Output folder of `momworld drive`."),
    route: str = typer.Option(..., "--route", help="Route id, or its position in the run."),
    out: Path = typer.Option(None, "--out", help="GIF to write (default DIR/clips/...)."),
    seconds: float = typer.Option(30.0, "--seconds", help="Last seconds of the drive shown."),
) -> None:
    """Animated bird's-eye clip (GIF) of one driven route."""
    import json

    from momworld.sim.clip import render_drive_clip
    from momworld.sim.log_io import load_drive_log

    try:
        per_route = json.loads((folder / "results.json").read_text())["per_route"]
    except (OSError, ValueError, KeyError):
        raise UsageError(f"{folder}: no results.json of `momworld drive` in it") from None
    ran = [r for r in per_route if r.get("log_file")]
    by_id = {r["route_id"]: r for r in ran}
    if route in by_id:
        chosen = by_id[route]
    elif route.isdigit() and int(route) < len(ran):
        chosen = ran[int(route)]
    else:
        raise UsageError(f"--route {route}: not a driven route of {folder} ({len(ran)} routes; "
                         "give an id such as r00 or a position)")
    target = out or folder / "clips" / f"{chosen['log_file'].removesuffix('.drive.npz')}.gif"
    try:
        log = load_drive_log(folder / "logs" / chosen["log_file"])
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    path = render_drive_clip(log, target, seconds=seconds)
    typer.echo(f"wrote {path} ({chosen['route_id']}, {log.planner}, {log.termination.value})")


def register(app: typer.Typer) -> None:
    from momworld.cli.viz import viz_app

    app.command("drive")(drive_command)
    viz_app.command("drive")(viz_drive_command)
