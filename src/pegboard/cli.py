"""The ``pegboard`` command line: parses arguments, calls one library function, prints with rich.

Exit codes: 0 success, 1 a negative verdict (e.g. a plan that is not executable), 2 bad input.
Errors are one line naming the file, field and problem; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from pydantic import TypeAdapter, ValidationError
from rich.console import Console
from rich.table import Table

from pegboard.io import InputError, atomic_write_text, describe_validation_error, load_model, user_cache_dir
from pegboard.model import ARTIFACTS, CheckReport, GlobalPlan, LocalPlan, PlanStep, Scene, Suite
from pegboard.scenes import SUITES, generate_suite, load_suite, suite_json, suite_path, suite_stats
from pegboard.world import ACTION_TABLE, OracleError, dry_run, global_plan, unknown_references

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__, pretty_exceptions_enable=False)
scenes_app = typer.Typer(no_args_is_help=True, help="Benchmark suites and scenes.")
app.add_typer(scenes_app, name="scenes")
train_app = typer.Typer(no_args_is_help=True, help="Train the learned components (fixed seeds, reproducible).")
app.add_typer(train_app, name="train")
eval_app = typer.Typer(no_args_is_help=True, help="Evaluate one stage in isolation.")
app.add_typer(eval_app, name="eval")

out = Console()
err = Console(stderr=True)

EXIT_NOT_EXECUTABLE = 1
EXIT_BAD_INPUT = 2


@app.callback()
def _root(
    ctx: typer.Context,
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")] = False,
) -> None:
    ctx.obj = {"debug": debug}


def _load_scene(path: Path) -> Scene:
    """Load a Scene file; a suite file given by mistake gets an error that says so."""
    try:
        head = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        head = None  # load_model reports these with file, line and column
    if isinstance(head, dict) and "scenes" in head and "parts" not in head:
        raise InputError(f"{path}: this is a suite file, not a scene; use 'pegboard scenes export' to split it")
    return load_model(path, Scene)


def _find_scene(ref: str) -> Scene:
    """A scene from a JSON file path, or ``SUITE/ID`` / a bare scene id looked up in the committed suites."""
    path = Path(ref)
    if path.suffix == ".json" or path.exists():
        return _load_scene(path)
    suite_name, _, scene_id = ref.rpartition("/")
    names = [suite_name] if suite_name else list(SUITES)
    for name in names:
        try:
            suite = load_suite(name)
        except KeyError as e:
            raise InputError(str(e)) from None
        for scene in suite.scenes:
            if scene.id == scene_id:
                return scene
    raise InputError(f"{ref}: no such scene file, and no scene with that id in suites {', '.join(names)}")


def _load_plan(path: Path, scene: Scene) -> tuple[list[PlanStep], list[str | None]]:
    """Read a GlobalPlan, a LocalPlan, or a bare JSON list of steps; check it names only scene parts."""
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    steps: list[PlanStep]
    gids: list[str | None]
    if isinstance(raw, dict) and "steps" in raw:
        plan = load_model(path, GlobalPlan)
        if plan.scene_id != scene.id:
            raise InputError(f"{path}: scene_id: plan is for scene {plan.scene_id!r}, not {scene.id!r}")
        steps, gids = [s.step for s in plan.steps], [s.gid for s in plan.steps]
    elif isinstance(raw, dict) and "nodes" in raw:
        local = load_model(path, LocalPlan)
        order = local.topological_order()
        steps, gids = order, [f"{local.pair_id}::{s.id}" for s in order]
    else:
        try:
            steps = TypeAdapter(list[PlanStep]).validate_python(raw)
        except ValidationError as e:
            raise InputError(f"{path}: {describe_validation_error(e)}") from None
        gids = [None] * len(steps)
    problems = unknown_references(scene, steps)
    if problems:
        raise InputError(f"{path}: {problems[0]}" + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""))
    return steps, gids


def _print_report(report: CheckReport) -> None:
    verdict = "[bold green]EXECUTABLE[/]" if report.executable else "[bold red]NOT EXECUTABLE[/]"
    out.print(f"dry run of {report.step_count} steps on scene {report.scene_id}: {verdict}")
    for e in report.errors:
        out.print(f"  [red]error[/] {e}")
    for u in report.unmet:
        where = u.gid or f"step {u.step_index}"
        out.print(f"  [red]FAIL[/] {where} {u.step}: unmet {', '.join(u.missing)}")
    for g in report.goals:
        mark = "[green]assembled[/]" if g.met else "[red]not assembled[/]"
        out.print(f"  goal {g.pair_id} {g.token}: {mark}")


def _print_scene(scene: Scene) -> None:
    out.print(f"[bold]{scene.id}[/]  {scene.dependency.value}  variants: {', '.join(v.value for v in scene.variants)}")
    out.print(
        f"task ({scene.task.mode.value}): [italic]{scene.task.instruction}[/] -> {', '.join(scene.task.selected_pairs)}"
    )
    parts = Table("part", "kind", "shape", "size", "mm", "x, y, z (m)", "yaw", "state", box=None)
    for p in scene.parts:
        state = []
        if p.in_gripper:
            state.append("in gripper")
        if p.rests_on:
            state.append(f"{p.rest_relation.value if p.rest_relation else 'on'} on {p.rests_on}")
        if p.mounted_on:
            state.append(f"mounted on {p.mounted_on}")
        parts.add_row(
            p.id,
            p.kind.value,
            p.shape.value,
            p.size.value,
            f"{p.nominal_mm:g}",
            f"{p.pose.x_m:.3f}, {p.pose.y_m:.3f}, {p.pose.z_m:.3f}",
            f"{p.pose.yaw_deg:g}",
            "; ".join(state),
        )
    out.print(parts)
    pairs = Table("pair", "type", "male", "female", "goal", box=None)
    for pair in scene.pairs:
        pairs.add_row(
            pair.id, pair.type.value, pair.male, pair.female, "yes" if pair.id in scene.task.selected_pairs else ""
        )
    out.print(pairs)


def _print_plan(plan: GlobalPlan) -> None:
    table = Table("#", "gid", "step", box=None)
    for i, s in enumerate(plan.steps, 1):
        table.add_row(str(i), s.gid, s.step.describe())
    out.print(f"[bold]{plan.planner}[/] global plan for {plan.scene_id}: {len(plan.steps)} steps")
    out.print(table)


@app.command()
def schema(name: Annotated[str, typer.Argument(help=f"One of: {', '.join(ARTIFACTS)}.")]) -> None:
    """Print the JSON Schema of a stage artifact."""
    if name not in ARTIFACTS:
        raise InputError(f"unknown schema {name!r}; known: {', '.join(ARTIFACTS)}")
    out.print_json(json.dumps(ARTIFACTS[name].model_json_schema()))


@app.command()
def actions() -> None:
    """Print the action table: every action's roles, preconditions and effects."""
    table = Table("action", "roles", "pre", "add", "delete", box=None)
    for schema_ in ACTION_TABLE.values():
        roles = ", ".join(f"{r.name}:{r.source.value}{'' if r.required else '?'}" for r in schema_.roles)
        table.add_row(
            schema_.name.value,
            roles,
            " ".join(map(str, schema_.pre)),
            " ".join(map(str, schema_.add)),
            " ".join(map(str, schema_.delete)),
        )
    out.print(table)


@app.command()
def check(
    scene_file: Annotated[Path, typer.Argument(help="Scene JSON file.")],
    plan_file: Annotated[Path, typer.Argument(help="GlobalPlan, LocalPlan or list-of-steps JSON file.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the CheckReport as JSON.")] = False,
) -> None:
    """Dry-run a plan on the scene's true state. Exit 0 when executable, 1 when not."""
    scene = _load_scene(scene_file)
    steps, gids = _load_plan(plan_file, scene)
    report = dry_run(scene, steps, gids=gids)
    if as_json:
        out.print_json(report.model_dump_json())
    else:
        _print_report(report)
    raise typer.Exit(0 if report.executable else EXIT_NOT_EXECUTABLE)


@app.command()
def oracle(
    scene_file: Annotated[Path, typer.Argument(help="Scene JSON file.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the GlobalPlan as JSON.")] = False,
    output: Annotated[Path | None, typer.Option("--out", "-o", help="Also write the GlobalPlan here.")] = None,
) -> None:
    """Print the oracle's minimal global plan for a scene."""
    scene = _load_scene(scene_file)
    try:
        plan = global_plan(scene)
    except OracleError as e:
        raise InputError(str(e)) from None
    if output is not None:
        atomic_write_text(output, plan.model_dump_json(indent=2) + "\n")
    if as_json:
        out.print_json(plan.model_dump_json())
    else:
        _print_plan(plan)


@scenes_app.command("list")
def scenes_list(suite: Annotated[str, typer.Argument(help=f"Suite: {', '.join(SUITES)}.")]) -> None:
    """List the scenes of a committed suite."""
    s = _suite(suite)
    table = Table("scene", "dependency", "pairs", "task", "variants", box=None)
    for scene in s.scenes:
        table.add_row(
            scene.id,
            scene.dependency.value,
            str(len(scene.goal_pairs)),
            scene.task.instruction,
            ", ".join(v.value for v in scene.variants),
        )
    out.print(table)


@scenes_app.command("show")
def scenes_show(scene: Annotated[str, typer.Argument(help="Scene file, SUITE/ID or a scene id.")]) -> None:
    """Show a scene: its parts, states and pairs."""
    _print_scene(_find_scene(scene))


@scenes_app.command("export")
def scenes_export(
    suite: Annotated[str, typer.Argument(help="Suite name.")],
    directory: Annotated[Path, typer.Argument(help="Output directory (one JSON file per scene).")],
) -> None:
    """Write one JSON file per scene of a suite."""
    s = _suite(suite)
    for scene in s.scenes:
        atomic_write_text(directory / f"{scene.id}.json", scene.model_dump_json(indent=2) + "\n")
    out.print(f"wrote {len(s.scenes)} scenes to {directory}")


@scenes_app.command("stats")
def scenes_stats(
    suite: Annotated[str, typer.Argument(help="Suite name.")],
    as_json: Annotated[bool, typer.Option("--json")] = False,
) -> None:
    """Counts of a suite: scenes, independent/dependent split, goal pairs by type, variants."""
    stats = suite_stats(_suite(suite))
    if as_json:
        out.print_json(json.dumps(stats))
        return
    table = Table("statistic", "value", box=None)
    for key, value in stats.items():
        table.add_row(key, json.dumps(value) if isinstance(value, dict) else str(value))
    out.print(table)


@scenes_app.command("generate")
def scenes_generate(
    suite: Annotated[str, typer.Argument(help=f"Suite: {', '.join(SUITES)}.")],
    seed: Annotated[int | None, typer.Option(help="Seed (default: the suite's documented seed).")] = None,
    output: Annotated[
        Path | None, typer.Option("--out", "-o", help="Where to write (default: the committed copy).")
    ] = None,
) -> None:
    """Regenerate a suite from its seed and write it (default: over the committed copy)."""
    if suite not in SUITES:
        raise InputError(f"unknown suite {suite!r}; known: {', '.join(SUITES)}")
    target = output or suite_path(suite)
    s = generate_suite(suite, seed)
    atomic_write_text(target, suite_json(s))
    out.print(f"wrote suite {suite} ({len(s.scenes)} scenes, seed {s.seed}) to {target}")


def _suite(name: str) -> Suite:
    try:
        return load_suite(name)
    except KeyError as e:
        raise InputError(str(e).strip("'\"")) from None


@app.command()
def demo(
    scene: Annotated[str, typer.Option(help="Scene to demo (SUITE/ID or file).")] = "bench100/b100_d06",
    execute_plan: Annotated[bool, typer.Option("--execute/--no-execute", help="Run the plan in MuJoCo.")] = True,
    cache_dir: Annotated[Path | None, typer.Option(help="Stage cache (default: a fresh temporary one).")] = None,
) -> None:
    """The whole loop on one scene: show it, plan it with C0 (perception stand-in -> embedded LLM -> JS-Trans ->
    TOPO), check the plan against the truth and the oracle, and execute it in the simulated cell.

    LLM responses for the benchmark scenes ship in the response cache, so the embedded model only runs on a
    cache miss. The exit code is 0 when the demo ran; the verdicts are printed.
    """
    import tempfile

    from pegboard.evaluation.cache import StageCache
    from pegboard.evaluation.pipeline import Pipeline
    from pegboard.evaluation.stages import c0_config, default_registry

    s = _find_scene(scene)
    _print_scene(s)
    out.print()
    stage_cache = StageCache(cache_dir or Path(tempfile.mkdtemp(prefix="pegboard-demo-")))
    run_dir = Path(tempfile.mkdtemp(prefix=f"pegboard-demo-{s.id}-"))
    result = Pipeline(c0_config(), default_registry(), stage_cache).run(s, run_dir=run_dir)
    for local, aug in zip(result.local_plans.plans, result.augmented.plans, strict=True):
        steps = " -> ".join(n.describe() for n in local.topological_order())
        out.print(f"D  {local.pair_id} ({local.source.value}, {len(local.attempts)} LLM attempt(s)): {steps}")
        for attempt in local.attempts:
            for line in (*attempt.fail, *attempt.guide):
                out.print(f"     attempt {attempt.index}: {line}", highlight=False)
        added = [n.describe() for n in aug.nodes if n.id in aug.supportive_added]
        if added:
            out.print(f"S    + supportive: {', '.join(added)}")
    if result.global_plan is None or result.report is None:
        out.print(f"[red]T  no global plan[/]: {result.error}")
        return
    out.print()
    _print_plan(result.global_plan)
    _print_report(result.report)
    oracle_steps = len(global_plan(s).steps)
    out.print(f"oracle minimal plan: {oracle_steps} steps; C0 plan: {len(result.global_plan.steps)} steps")
    if execute_plan and result.report.executable:
        from pegboard.execution.commands import execute as run_execute

        scene_file, plan_file = run_dir / "scene.json", run_dir / "global_plan.json"
        observation_file = run_dir / "observation.json"
        atomic_write_text(scene_file, s.model_dump_json(indent=2) + "\n")
        out.print()
        out.print("X  executing in the simulated UR3 cell (MuJoCo) on the pipeline's observation ...")
        run_execute(scene_file, plan_file, observation_file=observation_file)
    out.print(f"stage artifacts in {run_dir}")


def _stage_cache_dir() -> Path:
    return user_cache_dir() / "stages"


@app.command()
def plan(
    scene: Annotated[str, typer.Argument(help="Scene file, SUITE/ID or a scene id.")],
    task: Annotated[str | None, typer.Option("--task", help="Instruction (default: the scene's task).")] = None,
    llm: Annotated[str | None, typer.Option("--llm", help="LLM backend or profile name (default: configured).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the GlobalPlan as JSON.")] = False,
    run_dir: Annotated[Path | None, typer.Option(help="Write stage artifacts here (default runs/SCENE).")] = None,
    cache_dir: Annotated[Path | None, typer.Option(help="Stage cache for replay (default: user cache).")] = None,
    perception_seed: Annotated[int, typer.Option(help="Seed of the perception stand-in.")] = 0,
) -> None:
    """Plan a scene with C0: perception -> LLM local graphs -> JS-Trans -> TOPO, then dry-run on the truth.

    Exit 0 when the plan is executable, 1 when not. Every stage output is cached: rerunning replays it.
    """
    from pegboard.evaluation.cache import StageCache
    from pegboard.evaluation.pipeline import Pipeline, PipelineError
    from pegboard.evaluation.stages import c0_config, default_registry
    from pegboard.llm import LLMError

    s = _find_scene(scene)
    config = c0_config(llm=llm, perception_seed=perception_seed)
    pipeline = Pipeline(config, default_registry(), StageCache(cache_dir or _stage_cache_dir()))
    target = run_dir or Path("runs") / s.id
    try:
        result = pipeline.run(s, instruction=task, run_dir=target)
    except (PipelineError, LLMError) as e:
        raise InputError(str(e)) from None
    if as_json:
        if result.global_plan is None:
            raise InputError(f"no global plan: {result.error}")
        out.print_json(result.global_plan.model_dump_json())
    else:
        replayed = ", ".join(k for k, v in result.replayed.items() if v) or "none"
        out.print(f"[bold]{s.id}[/]: [italic]{task or s.task.instruction}[/] (stages replayed from cache: {replayed})")
        for local, aug in zip(result.local_plans.plans, result.augmented.plans, strict=True):
            attempts = len(local.attempts)
            steps = " -> ".join(n.describe() for n in local.topological_order())
            out.print(f"  [bold]{local.pair_id}[/] ({local.source.value}, {attempts} attempt(s)): {steps}")
            added = [n.describe() for n in aug.nodes if n.id in aug.supportive_added]
            if added:
                out.print(f"      + supportive: {', '.join(added)}")
        if result.global_plan is not None:
            _print_plan(result.global_plan)
        else:
            out.print(f"[red]no global plan[/]: {result.error}")
        if result.report is not None:
            _print_report(result.report)
        out.print(f"stage artifacts in {target}")
    raise typer.Exit(0 if result.report is not None and result.report.executable else EXIT_NOT_EXECUTABLE)


@app.command()
def execute(
    scene_file: Annotated[Path, typer.Argument(help="Scene JSON file.")],
    plan_file: Annotated[Path, typer.Argument(help="GlobalPlan JSON file.")],
    video: Annotated[Path | None, typer.Option(help="Record an mp4 (cell and wrist cameras).")] = None,
    trace: Annotated[Path | None, typer.Option(help="Write the tick-by-tick trace and F/T stream (JSON).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of sensor noise.")] = 0,
    observation: Annotated[Path | None, typer.Option(
        "--observation", help="Observation JSON the plan was made from (default: the oracle observation).")] = None,
    repair: Annotated[bool, typer.Option("--repair/--no-repair",
                                         help="Compile the explicit, counted repair node (off by default).")] = False,
) -> None:
    """Execute a global plan as a behaviour tree of force-aware skills in the simulated UR3 cell.

    The robot side sees only the Observation and the plan; the scene builds the simulated cell and judges.
    Exit 0 when every goal pair ends assembled in the simulator's true state, 1 when not.
    """
    from pegboard.execution.commands import execute as run_execute

    result = run_execute(scene_file, plan_file, video=video, trace=trace, seed=seed, observation_file=observation,
                         repair=repair)
    raise typer.Exit(0 if result.success else EXIT_NOT_EXECUTABLE)


@app.command("bt")
def bt_command(
    plan_file: Annotated[Path, typer.Argument(help="GlobalPlan JSON file.")],
    dot: Annotated[Path | None, typer.Option(help="Also write the tree as Graphviz dot.")] = None,
    png: Annotated[Path | None, typer.Option(help="Also render a PNG (needs Graphviz).")] = None,
) -> None:
    """Render the behaviour tree compiled from a global plan."""
    from pegboard.execution.commands import bt as render_bt

    render_bt(plan_file, dot=dot, png=png)


@train_app.command("jstrans")
def train_jstrans(
    out_dir: Annotated[
        Path | None, typer.Option("--out", "-o", help="Where to write (default: the shipped copy).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Training seed.")] = 0,
    features: Annotated[str, typer.Option(help="Feature kind: js (paper S0) or logit (A3.2).")] = "js",
) -> None:
    """Train JS-Trans on the train split and write weights + Table V metrics (reproduces the shipped model)."""
    from pegboard.planning.augment.commands import train_jstrans as run_training

    metrics = run_training(out_dir, seed=seed, feature_kind=features)
    out.print_json(json.dumps({k: v for k, v in metrics.items() if k != "paper_s0"}))


@eval_app.command("jstrans")
def eval_jstrans(
    model_dir: Annotated[Path | None, typer.Option("--model", help="Checkpoint directory.")] = None,
    suite: Annotated[str, typer.Option(help="Suite whose goal pairs to evaluate on.")] = "bench100",
    seed: Annotated[int, typer.Option(help="Perception seed.")] = 0,
) -> None:
    """Table V metrics of a JS-Trans checkpoint (labels from the oracle)."""
    from pegboard.planning.augment.commands import evaluate_jstrans

    out.print_json(json.dumps(evaluate_jstrans(model_dir, suite, seed)))


@eval_app.command("topo")
def eval_topo(
    suite: Annotated[str, typer.Option(help="Suite to evaluate on.")] = "bench100",
    perception_seed: Annotated[
        int | None, typer.Option(help="Use the perceived initial state of this perception seed.")
    ] = None,
) -> None:
    """Oracle local plans merged by TOPO and each A4 ablation, dry-run on the true scenes."""
    from pegboard.planning.topo.commands import evaluate_oracle_topo

    results = evaluate_oracle_topo(suite, perception_seed=perception_seed)
    table = Table("variant", "success %", "independent", "dependent", "avg unmet", box=None)
    for name, row in results.items():
        table.add_row(
            name,
            str(row.get("success_rate")),
            str(row.get("independent")),
            str(row.get("dependent")),
            str(row.get("avg_unmet")),
        )
    out.print(table)


def main() -> None:
    """Console-script entry point: input errors become one line on stderr and exit code 2."""
    debug = "--debug" in sys.argv[1:]
    try:
        app()
    except InputError as e:
        if debug:
            raise
        err.print(f"[bold red]error:[/] {e}", highlight=False, soft_wrap=True, markup=True)
        sys.exit(EXIT_BAD_INPUT)
    except KeyboardInterrupt:
        err.print("interrupted")
        sys.exit(130)


if __name__ == "__main__":
    main()
