"""The ``pegboard`` command line: parses arguments, calls one library function, prints with rich.

Exit codes: 0 success, 1 a negative verdict (a plan that is not executable, an execution that failed), 2 bad
input (a file, a field, an option value, an output path), 3 an internal error (a bug), 130 interrupted (Ctrl-C).
Errors are one line on stderr naming the file, field and problem; ``--debug`` (before or after the subcommand)
adds the traceback. Every output path is checked before any long work and written atomically (:mod:`pegboard.io`).
"""

from __future__ import annotations

import json
import os
import sys
import traceback
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from pydantic import BaseModel, TypeAdapter, ValidationError
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from pegboard.evaluation.choices import DEFAULT_PERCEPTION, PERCEPTION_CHOICES
from pegboard.evaluation.executors import SceneExecutor
from pegboard.io import (
    InputError,
    OutputError,
    atomic_output,
    atomic_write_bytes,
    atomic_write_dir,
    atomic_write_text,
    check_writable,
    describe_validation_error,
    read_json,
    user_cache_dir,
)
from pegboard.model import ARTIFACTS, CheckReport, GlobalPlan, LocalPlan, PlanSource, PlanStep, Scene, Suite
from pegboard.scenes import SUITES, generate_suite, load_suite, suite_json, suite_path, suite_stats
from pegboard.world import ACTION_TABLE, OracleError, dry_run, global_plan, unknown_references

try:  # typer vendors its own copy of click (typer._click); its usage errors are that copy's classes
    from typer._click.exceptions import NoArgsIsHelpError, UsageError
except ImportError:  # older typer runs on the click package itself
    from click.exceptions import NoArgsIsHelpError, UsageError  # type: ignore[assignment,no-redef,unused-ignore]

M = TypeVar("M", bound=BaseModel)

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
EXIT_INTERNAL_ERROR = 3
EXIT_INTERRUPTED = 130

SEED_MAX = 2**32 - 1
"""Largest seed accepted on the command line (numpy's and torch's seeding take at most 32 and 64 bits)."""

SeedOption = dict(min=0, max=SEED_MAX)
"""Range of every seed option: a negative or huge seed is a usage error (exit 2), not a traceback deep inside."""


def _esc(value: object) -> str:
    """``value`` as text safe to print through rich: ``parts[peg_1]`` and ``[bold]x.json`` print as they are."""
    return escape(str(value))


@app.callback()
def _root(
    ctx: typer.Context,
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")] = False,
) -> None:
    ctx.obj = {"debug": debug}


def _validate(path: Path, data: Any, model: type[M]) -> M:
    """Validate parsed JSON as ``model``; a schema problem is one line naming the file and the field."""
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise InputError(f"{path}: {describe_validation_error(e)}") from None


def _load_scene(path: Path) -> Scene:
    """Load a Scene file (bounded, strict UTF-8, finite numbers); a suite file given by mistake is named as such."""
    data = read_json(path)
    if isinstance(data, dict) and "scenes" in data and "parts" not in data:
        raise InputError(f"{path}: this is a suite file, not a scene; use 'pegboard scenes export' to split it")
    return _validate(path, data, Scene)


def _suite(name: str) -> Suite:
    """A committed suite by its registered name (never a path)."""
    try:
        return load_suite(name)
    except KeyError as e:
        raise InputError(str(e.args[0])) from None


def _check_suite_name(name: str, option: str = "suite") -> str:
    if name not in SUITES:
        raise InputError(f"{option}: unknown suite {name!r}; known: {', '.join(SUITES)}")
    return name


def _find_scene(ref: str) -> Scene:
    """A scene from a JSON file path, or ``SUITE/ID`` / a bare scene id looked up in the committed suites."""
    path = Path(ref)
    if path.suffix == ".json" or os.path.lexists(path):
        return _load_scene(path)
    suite_name, _, scene_id = ref.rpartition("/")
    names = [_check_suite_name(suite_name, ref)] if suite_name else list(SUITES)
    for name in names:
        for scene in _suite(name).scenes:
            if scene.id == scene_id:
                return scene
    raise InputError(f"{ref}: no such scene file, and no scene with that id in suites {', '.join(names)}")


def _load_plan(path: Path, scene: Scene) -> tuple[list[PlanStep], list[str | None]]:
    """Read a GlobalPlan, a LocalPlan, or a bare JSON list of steps; check it names only scene parts."""
    raw = read_json(path)
    steps: list[PlanStep]
    gids: list[str | None]
    if isinstance(raw, dict) and "steps" in raw:
        plan = _validate(path, raw, GlobalPlan)
        if plan.scene_id != scene.id:
            raise InputError(f"{path}: scene_id: plan is for scene {plan.scene_id!r}, not {scene.id!r}")
        steps, gids = [s.step for s in plan.steps], [s.gid for s in plan.steps]
    elif isinstance(raw, dict) and "nodes" in raw:
        local = _validate(path, raw, LocalPlan)
        order = local.topological_order()
        steps, gids = order, [f"{local.pair_id}::{s.id}" for s in order]
    elif isinstance(raw, list):
        try:
            steps = TypeAdapter(list[PlanStep]).validate_python(raw)
        except ValidationError as e:
            raise InputError(f"{path}: {describe_validation_error(e)}") from None
        gids = [None] * len(steps)
    else:
        raise InputError(f"{path}: expected a GlobalPlan, a LocalPlan or a list of steps, got {type(raw).__name__}")
    problems = unknown_references(scene, steps)
    if problems:
        raise InputError(f"{path}: {problems[0]}" + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""))
    return steps, gids


def _check_dir(path: Path, option: str) -> Path:
    """A directory option (``--run-dir``, ``--cache-dir``): an existing writable directory, or one that can be made."""
    shown = f"{option} {path}"
    if not os.fspath(path):
        raise OutputError(f"{option}: empty path")
    if os.path.lexists(path):
        if not path.is_dir():
            raise OutputError(f"{shown}: exists and is not a directory")
        if not os.access(path, os.W_OK | os.X_OK):
            raise OutputError(f"{shown}: directory is not writable")
        return path
    existing = path.absolute().parent
    while not os.path.lexists(existing) and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise OutputError(f"{shown}: {existing} is not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"{shown}: cannot create it in {existing} (permission denied)")
    return path


def _print_report(report: CheckReport) -> None:
    verdict = "[bold green]EXECUTABLE[/]" if report.executable else "[bold red]NOT EXECUTABLE[/]"
    out.print(f"dry run of {report.step_count} steps on scene {_esc(report.scene_id)}: {verdict}")
    for e in report.errors:
        out.print(f"  [red]error[/] {_esc(e)}")
    for u in report.unmet:
        where = u.gid or f"step {u.step_index}"
        out.print(f"  [red]FAIL[/] {_esc(where)} {_esc(u.step)}: unmet {_esc(', '.join(u.missing))}")
    for g in report.goals:
        mark = "[green]assembled[/]" if g.met else "[red]not assembled[/]"
        out.print(f"  goal {_esc(g.pair_id)} {_esc(g.token)}: {mark}")


def _print_scene(scene: Scene) -> None:
    out.print(f"[bold]{_esc(scene.id)}[/]  {scene.dependency.value}  "
              f"variants: {', '.join(v.value for v in scene.variants)}")
    out.print(f"task ({scene.task.mode.value}): [italic]{_esc(scene.task.instruction)}[/] -> "
              f"{_esc(', '.join(scene.task.selected_pairs))}")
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
            _esc(p.id),
            p.kind.value,
            p.shape.value,
            p.size.value,
            f"{p.nominal_mm:g}",
            f"{p.pose.x_m:.3f}, {p.pose.y_m:.3f}, {p.pose.z_m:.3f}",
            f"{p.pose.yaw_deg:g}",
            _esc("; ".join(state)),
        )
    out.print(parts)
    pairs = Table("pair", "type", "male", "female", "goal", box=None)
    for pair in scene.pairs:
        pairs.add_row(_esc(pair.id), pair.type.value, _esc(pair.male), _esc(pair.female),
                      "yes" if pair.id in scene.task.selected_pairs else "")
    out.print(pairs)


def _print_plan(plan: GlobalPlan) -> None:
    table = Table("#", "gid", "step", box=None)
    for i, s in enumerate(plan.steps, 1):
        table.add_row(str(i), _esc(s.gid), _esc(s.step.describe()))
    out.print(f"[bold]{_esc(plan.planner)}[/] global plan for {_esc(plan.scene_id)}: {len(plan.steps)} steps")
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
            _esc(schema_.name.value),
            _esc(roles),
            _esc(" ".join(map(str, schema_.pre))),
            _esc(" ".join(map(str, schema_.add))),
            _esc(" ".join(map(str, schema_.delete))),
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
    if output is not None:
        check_writable(output, inputs=[scene_file], parents=True)
    scene = _load_scene(scene_file)
    try:
        plan = global_plan(scene)
    except OracleError as e:
        raise InputError(f"{scene_file}: {e}") from None
    if output is not None:
        atomic_write_text(output, plan.model_dump_json(indent=2) + "\n", inputs=[scene_file])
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
            _esc(scene.id),
            scene.dependency.value,
            str(len(scene.goal_pairs)),
            _esc(scene.task.instruction),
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
    directory: Annotated[Path, typer.Argument(help="Output directory (one JSON file per scene), new or empty.")],
    replace: Annotated[bool, typer.Option("--replace", help="Replace a non-empty directory as a whole.")] = False,
) -> None:
    """Write one JSON file per scene of a suite (all of them or, after any failure or Ctrl-C, none)."""
    s = _suite(suite)
    with atomic_write_dir(directory, replace=replace) as tmp:
        for scene in s.scenes:
            (tmp / f"{scene.id}.json").write_text(scene.model_dump_json(indent=2) + "\n", encoding="utf-8")
    out.print(f"wrote {len(s.scenes)} scenes to {_esc(directory)}")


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
        table.add_row(_esc(key), _esc(json.dumps(value) if isinstance(value, dict) else value))
    out.print(table)


@scenes_app.command("generate")
def scenes_generate(
    suite: Annotated[str, typer.Argument(help=f"Suite: {', '.join(SUITES)}.")],
    seed: Annotated[int | None, typer.Option(help="Seed (default: the suite's documented seed).", **SeedOption)] = None,
    output: Annotated[
        Path | None, typer.Option("--out", "-o", help="Where to write (default: the committed copy).")
    ] = None,
) -> None:
    """Regenerate a suite from its seed and write it (default: over the committed copy)."""
    _check_suite_name(suite)
    target = check_writable(output or suite_path(suite), parents=True)
    s = generate_suite(suite, seed)
    atomic_write_text(target, suite_json(s))
    out.print(f"wrote suite {_esc(suite)} ({len(s.scenes)} scenes, seed {s.seed}) to {_esc(target)}")


def _check_llm(llm: str | None) -> None:
    """Resolve ``--llm`` (and the LLM config file and environment) before any work: a bad name is exit 2."""
    from pegboard.llm import LLMConfigError, make_llm

    try:
        make_llm(llm)  # builds the backend object only; nothing is loaded or contacted
    except (LLMConfigError, ValueError) as e:
        raise InputError(f"--llm {llm or '(configured default)'}: {e}") from None




def _check_perception(name: str) -> str:
    if name not in PERCEPTION_CHOICES:
        raise InputError(f"--perception: unknown choice {name!r}; known: {', '.join(PERCEPTION_CHOICES)}")
    return name


@app.command()
def demo(
    scene: Annotated[str, typer.Option(help="Scene to demo (SUITE/ID or file).")] = "bench100/b100_d06",
    execute_plan: Annotated[bool, typer.Option("--execute/--no-execute", help="Run the plan in MuJoCo.")] = True,
    cache_dir: Annotated[Path | None, typer.Option(help="Stage cache (default: a fresh temporary one).")] = None,
    perception: Annotated[str, typer.Option(help="Stage P: learned (from pixels), learned-masks, learned-pretrained "
                                                 "or noisy-truth.")] = DEFAULT_PERCEPTION,
) -> None:
    """The whole loop on one scene: show it, plan it with C0 (perception -> embedded LLM -> JS-Trans -> TOPO),
    check the plan against the truth and the oracle, and execute it in the simulated cell. With learned
    perception it also writes the picture of what the camera saw, with the perceived instances drawn on it.

    LLM responses for the benchmark scenes ship in the response cache, so the embedded model only runs on a
    cache miss. The exit code is 0 when the demo ran; the verdicts are printed.
    """
    import tempfile

    from pegboard.evaluation.cache import StageCache
    from pegboard.evaluation.pipeline import Pipeline
    from pegboard.evaluation.stages import c0_config, default_registry

    if cache_dir is not None:
        _check_dir(cache_dir, "--cache-dir")
    s = _find_scene(scene)
    _check_llm(None)
    perception = _check_perception(perception)
    _print_scene(s)
    out.print()
    stage_cache = StageCache(cache_dir or Path(tempfile.mkdtemp(prefix="pegboard-demo-")))
    run_dir = Path(tempfile.mkdtemp(prefix=f"pegboard-demo-{s.id}-"))
    result = Pipeline(c0_config(perception=perception), default_registry(), stage_cache).run(s, run_dir=run_dir)
    out.print(f"P  {_esc(result.observation.backend)}: {len(result.observation.instances)} instances "
              f"({', '.join(_esc(i.id) for i in result.observation.instances)})")
    if perception != "noisy-truth":
        sheet = _camera_picture(s, result.observation, run_dir / "camera.png")
        out.print(f"   what the camera saw: {_esc(sheet)}")
    for local, aug in zip(result.local_plans.plans, result.augmented.plans, strict=True):
        steps = " -> ".join(n.describe() for n in local.topological_order())
        out.print(f"D  {_esc(local.pair_id)} ({local.source.value}, {len(local.attempts)} LLM attempt(s)): "
                  f"{_esc(steps)}")
        for attempt in local.attempts:
            for line in (*attempt.fail, *attempt.guide):
                out.print(f"     attempt {attempt.index}: {_esc(line)}", highlight=False)
        added = [n.describe() for n in aug.nodes if n.id in aug.supportive_added]
        if added:
            out.print(f"S    + supportive: {_esc(', '.join(added))}")
    if result.global_plan is None or result.report is None:
        out.print(f"[red]T  no global plan[/]: {_esc(result.error)}")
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
    out.print(f"stage artifacts in {_esc(run_dir)}")


def _camera_picture(scene: Scene, observation: Any, path: Path) -> Path:
    """Render the scene's observation frame again (same seed) and draw the perceived instances on it."""
    from pegboard.execution.render import ObservationRenderer
    from pegboard.perception.sheet import contact_sheet, png_bytes

    with ObservationRenderer() as renderer:
        render = renderer.render(scene, seed=observation.seed or 0, alone_counts=False)
    boxes = [(inst.box_px, inst.id) for inst in observation.instances if inst.score > 0.0]
    image = contact_sheet(render.frame, boxes=boxes, title=f"{scene.id}: {observation.backend}")
    atomic_write_bytes(path, png_bytes(image))
    return path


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
    perception_seed: Annotated[int, typer.Option(help="Seed of the perception stand-in or of the render's depth "
                                                      "noise.", **SeedOption)] = 0,
    perception: Annotated[str, typer.Option(help="Stage P: learned (from pixels), learned-masks, learned-pretrained "
                                                 "or noisy-truth.")] = DEFAULT_PERCEPTION,
) -> None:
    """Plan a scene with C0: perception -> LLM local graphs -> JS-Trans -> TOPO, then dry-run on the truth.

    Exit 0 when the plan is executable, 1 when not. Every stage output is cached: rerunning replays it.
    """
    from pegboard.evaluation.cache import StageCache
    from pegboard.evaluation.pipeline import Pipeline, PipelineError
    from pegboard.evaluation.stages import c0_config, default_registry
    from pegboard.llm import LLMError

    if task is not None and not task.strip():
        raise InputError("--task: empty instruction")
    s = _find_scene(scene)
    _check_llm(llm)
    target = _check_dir(run_dir or Path("runs") / s.id, "--run-dir")
    stage_dir = _check_dir(cache_dir or _stage_cache_dir(), "--cache-dir")
    config = c0_config(llm=llm, perception_seed=perception_seed, perception=_check_perception(perception))
    pipeline = Pipeline(config, default_registry(), StageCache(stage_dir))
    try:
        result = pipeline.run(s, instruction=task, run_dir=target)
    except (PipelineError, LLMError) as e:
        raise InputError(str(e)) from None
    if _llm_failed_everywhere(result.local_plans.plans):
        # Not a bad input, and the plan may still be executable (every pair got the fallback template), but a
        # run that never heard from its language model must not look like one that did.
        err.print(f"warning: the language model failed on every call of every pair ({_esc(llm or 'configured')});"
                  " every local plan is the fallback template")
    if as_json:
        if result.global_plan is None:
            raise InputError(f"no global plan: {result.error}")
        out.print_json(result.global_plan.model_dump_json())
    else:
        replayed = ", ".join(k for k, v in result.replayed.items() if v) or "none"
        out.print(f"[bold]{_esc(s.id)}[/]: [italic]{_esc(task or s.task.instruction)}[/] "
                  f"(stages replayed from cache: {replayed})")
        for local, aug in zip(result.local_plans.plans, result.augmented.plans, strict=True):
            attempts = len(local.attempts)
            steps = " -> ".join(n.describe() for n in local.topological_order())
            out.print(f"  [bold]{_esc(local.pair_id)}[/] ({local.source.value}, {attempts} attempt(s)): {_esc(steps)}")
            added = [n.describe() for n in aug.nodes if n.id in aug.supportive_added]
            if added:
                out.print(f"      + supportive: {_esc(', '.join(added))}")
        if result.global_plan is not None:
            _print_plan(result.global_plan)
        else:
            out.print(f"[red]no global plan[/]: {_esc(result.error)}")
        if result.report is not None:
            _print_report(result.report)
        out.print(f"stage artifacts in {_esc(target)}")
    raise typer.Exit(0 if result.report is not None and result.report.executable else EXIT_NOT_EXECUTABLE)


def _find_render_scene(ref: str) -> tuple[Scene, list[Path]]:
    """The scene to render (as ``_find_scene``, also accepting ``SUITE:ID``) and the input files it came from."""
    path = Path(ref)
    suite_name, colon, scene_id = ref.partition(":")
    if colon and path.suffix != ".json" and not os.path.lexists(path):
        if suite_name not in SUITES:  # the message quotes ref whole: rich would read 'a:x:' as an emoji code
            raise InputError(f"unknown suite {suite_name!r} in {ref!r}; known: {', '.join(SUITES)}")
        for candidate in _suite(suite_name).scenes:
            if candidate.id == scene_id:
                return candidate, []
        raise InputError(f"suite {suite_name} has no scene {scene_id!r} (from {ref!r})")
    return _find_scene(ref), ([path] if os.path.lexists(path) else [])


@app.command("export-pddl")
def export_pddl(
    source: Annotated[Path, typer.Argument(help="A Scene JSON (the truth) or an Observation JSON (what C2 plans on).")],
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="Directory for domain.pddl and problem.pddl.")],
    task: Annotated[str | None, typer.Option("--task", help="Instruction (an Observation needs one).")] = None,
    variant: Annotated[str, typer.Option(help="complete, or paper (no cross-pair stacking fluents).")] = "complete",
) -> None:
    """Write the PDDL domain generated from the action table and the problem of a scene or observation."""
    from pegboard.baselines.pddl import PddlInputError, export_pddl_files

    if variant not in ("complete", "paper"):
        raise InputError(f"--variant: unknown variant {variant!r}; known: complete, paper")
    target = _check_dir(out_dir, "--out")
    try:
        written = export_pddl_files(source, target, task, variant=variant)
    except PddlInputError as e:
        raise InputError(str(e)) from None
    for path in written:
        out.print(_esc(path))


@app.command("bench")
def bench(
    config: Annotated[str | None, typer.Option("--config", help="Configuration (C0, C1, C2, ..., A4-stage).")] = None,
    suite: Annotated[str, typer.Option(help="Suite to run.")] = "bench100",
    out_dir: Annotated[Path, typer.Option("--out", help="Results directory.")] = Path("results"),
    cache_dir: Annotated[Path | None, typer.Option(help="Stage cache (default: user cache).")] = None,
    work_dir: Annotated[Path | None, typer.Option(help="Per-scene results to resume from (default: user cache).")
                        ] = None,
    replay: Annotated[bool, typer.Option("--replay", help="LLM responses only from the response cache.")] = False,
    limit: Annotated[int | None, typer.Option(help="Only the first N scenes.", min=1)] = None,
    list_configs: Annotated[bool, typer.Option("--list", help="List the configurations and exit.")] = False,
    perception: Annotated[str, typer.Option(help="Stage P for every configuration not defined by its own: "
                                                 f"{', '.join(PERCEPTION_CHOICES)}.")] = DEFAULT_PERCEPTION,
    run_all: Annotated[bool, typer.Option("--all", help="Replay every configuration that can run, then draw the "
                                                        "evaluation figures (from the caches; implies --replay).")]
    = False,
    figures_dir: Annotated[Path, typer.Option("--figures", help="With --all: where the figures go.")]
    = Path("benchmarks/results/figures/evaluation"),
    executor: Annotated[str, typer.Option(help="Where scenes run: local (this process) or ray (one Ray task per "
                                               "scene; LLM calls follow the PEGBOARD_LLM* environment).")]
    = "local",
    ray_address: Annotated[str | None, typer.Option(help="With --executor ray: the cluster to join (auto, "
                                                         "ray://host:10001); default: a local Ray instance.")]
    = None,
) -> None:
    """Run (or replay) one configuration over a suite and write results/<config>/<suite>.json and .md
    (<suite>@<perception> with another --perception), beside the paper's row. Every configuration gets C0's
    cached stage-P Observations of the same perception. Resumable after Ctrl-C."""
    from pegboard.evaluation.bench import CONFIGS, BenchError, run_bench
    from pegboard.evaluation.cache import StageCache
    from pegboard.evaluation.executors import ExecutorError, ExecutorKind, make_executor

    if executor not in {k.value for k in ExecutorKind}:
        raise InputError(f"--executor: unknown executor {executor!r}; known: "
                         f"{', '.join(k.value for k in ExecutorKind)}")
    try:
        runner = make_executor(executor, address=ray_address)
    except ExecutorError as e:
        raise InputError(str(e)) from None

    if list_configs:
        for c in CONFIGS.values():
            state = f"pending: {c.pending}" if c.pending else ("baseline" if c.baseline else "pipeline")
            out.print(f"{c.name:10s} {_esc(c.description)} [{_esc(state)}]", highlight=False)
        return
    if run_all:
        if config is not None:
            raise InputError("--all and --config: give one of them")
        _bench_all(suite, out_dir, cache_dir, work_dir, limit, perception, figures_dir, runner)
        return
    if config is None:
        raise InputError("--config: required (see --list)")
    if config not in CONFIGS:
        raise InputError(f"--config: unknown configuration {config!r}; known: {', '.join(CONFIGS)}")
    if CONFIGS[config].pending:
        raise InputError(f"--config {config}: cannot run yet ({CONFIGS[config].pending})")
    _check_perception(perception)
    scenes, target, stage_dir, work = _bench_inputs(suite, limit, out_dir, cache_dir, work_dir)
    if replay:
        os.environ["PEGBOARD_LLM_CACHE_MODE"] = "replay"
    try:
        summary = run_bench(config, scenes, suite, cache=StageCache(stage_dir), work_dir=work, out_dir=target,
                            perception=perception, executor=runner)
    except (BenchError, ExecutorError) as e:
        raise InputError(str(e)) from None
    from pegboard.evaluation.bench import markdown

    skipped = len(summary["skipped"])
    if replay and skipped and summary["scenes"] == 0:
        raise InputError(f"--replay: no scene of {suite} is in the LLM response cache for {config} "
                         f"({skipped} cache misses); run without --replay to record them")
    if skipped:
        err.print(f"warning: {skipped} scene(s) skipped, not in the LLM response cache")
    out.print(_esc(markdown(summary)), highlight=False, soft_wrap=True)


def _bench_inputs(suite: str, limit: int | None, out_dir: Path, cache_dir: Path | None, work_dir: Path | None
                  ) -> tuple[list[Scene], Path, Path, Path]:
    """The scenes, results, stage-cache and per-scene directories of a bench run, each checked before work."""
    scenes = _suite(suite).scenes[:limit] if limit else _suite(suite).scenes
    return (list(scenes), _check_dir(out_dir, "--out"), _check_dir(cache_dir or _stage_cache_dir(), "--cache-dir"),
            _check_dir(work_dir or user_cache_dir() / "bench", "--work-dir"))


def _bench_all(suite: str, out_dir: Path, cache_dir: Path | None, work_dir: Path | None, limit: int | None,
               perception: str, figures_dir: Path, runner: SceneExecutor) -> None:
    """``bench --all``: every runnable configuration replayed over the suite, a summary table, the figures."""
    from pegboard.evaluation.bench import CONFIGS, BenchError, run_bench
    from pegboard.evaluation.cache import StageCache
    from pegboard.evaluation.executors import ExecutorError

    _check_perception(perception)
    scenes, target, stage_dir, work = _bench_inputs(suite, limit, out_dir, cache_dir, work_dir)
    figures = _check_dir(figures_dir, "--figures")
    os.environ["PEGBOARD_LLM_CACHE_MODE"] = "replay"
    table = Table("config", "scenes", "skipped", "success %", "indep.", "dep.", "avg unmet", box=None)
    for name, c in CONFIGS.items():
        if c.pending is not None or (c.perception is not None and perception not in (DEFAULT_PERCEPTION,
                                                                                     c.perception)):
            continue
        try:
            summary = run_bench(name, scenes, suite, cache=StageCache(stage_dir), work_dir=work, out_dir=target,
                                perception=perception, executor=runner)
        except (BenchError, ExecutorError) as e:
            raise InputError(str(e)) from None
        t = summary["table2"] or {}
        table.add_row(name, str(summary["scenes"]), str(len(summary["skipped"])),
                      *(str(t.get(k, "-")) for k in ("success_rate_global", "success_rate_independent",
                                                     "success_rate_dependent", "avg_unmet")))
    out.print(table)
    from pegboard.evaluation.figures import regenerate_figures

    try:
        result = regenerate_figures(suite, cache=StageCache(stage_dir), figure_dir=figures,
                                    json_path=target / f"morphology_{suite}.json", limit=limit)
    except ValueError as e:  # nothing to draw: every scene of the figure configurations missed the LLM cache
        err.print(f"warning: no figures drawn ({e})")
        return
    out.print(f"figures: {', '.join(result['figures'])} in {figures}", highlight=False)


@app.command("perceive")
def perceive(
    frame_dir: Annotated[Path, typer.Argument(help="Directory with rgb.png, depth.png (16-bit mm) and camera.json.")],
    output: Annotated[Path, typer.Option("--out", "-o", help="Observation JSON to write.")],
    detector: Annotated[str, typer.Option(help="maskrcnn (learned).")] = "maskrcnn",
    semantic: Annotated[str, typer.Option(help="CLIP stage: finetuned or pretrained (ablation A1).")] = "finetuned",
    scene_id: Annotated[str | None, typer.Option(help="Scene id to record (default: the directory name).")] = None,
) -> None:
    """Learned perception on one RGB-D frame from files (as ``pegboard render`` writes them): Mask R-CNN, CLIP
    semantic groups and geometry from depth, to an Observation. A frame with nothing detected gives an empty
    Observation and a warning."""
    from pegboard.perception.frames import read_frame

    if detector != "maskrcnn":
        raise InputError(f"--detector: unknown detector {detector!r} for image files; known: maskrcnn "
                         "(the masks oracle needs the renderer's truth)")
    if semantic not in ("finetuned", "pretrained"):
        raise InputError(f"--semantic: unknown stage {semantic!r}; known: finetuned, pretrained")
    check_writable(output, inputs=[frame_dir])
    frame = read_frame(frame_dir)
    from pegboard.evaluation.stages import perception_models
    from pegboard.perception.learned.pipeline import FramePerception

    models = perception_models(detector, semantic)
    perception = FramePerception(semantic=models.semantic, calibration=models.calibration,
                                 backend=f"learned:{detector}:{semantic}")
    observation = perception.observe(frame, models.detector.detect(frame),
                                     scene_id=scene_id or frame_dir.resolve().name)
    if not observation.instances:
        err.print(f"warning: no part is in view in {_esc(frame_dir)}; the Observation is empty")
    atomic_write_text(output, observation.model_dump_json(indent=1) + "\n", inputs=[frame_dir])
    out.print(f"{len(observation.instances)} instances -> {_esc(output)}")


@app.command("render")
def render_command(
    scene: Annotated[str, typer.Argument(help="Scene file, SUITE/ID, SUITE:ID or a scene id.")],
    output: Annotated[Path, typer.Option("--out", "-o", help="Output directory, new or empty.")],
    seed: Annotated[int, typer.Option(help="Seed of the depth noise (and of --randomise).", **SeedOption)] = 0,
    randomise: Annotated[bool, typer.Option(
        "--randomise/--no-randomise", help="Domain-randomised look (lights, colours, table, camera jitter).")] = False,
    replace: Annotated[bool, typer.Option("--replace", help="Replace a non-empty output directory whole.")] = False,
) -> None:
    """Render a scene from the observation camera: rgb.png, depth.png (16-bit mm), seg.png + seg.json (renderer
    labels), camera.json and a contact sheet, sheet.png.

    The directory appears whole or not at all. A scene with no part in view is still rendered, with a warning.
    """
    import time

    import numpy as np

    from pegboard.execution.cell import CellBuildError
    from pegboard.execution.render import ObservationRenderer, random_appearance
    from pegboard.model import PartKind
    from pegboard.perception.sheet import RENDER_FILES, write_render_files

    s, inputs = _find_render_scene(scene)
    look = random_appearance(s, np.random.default_rng(seed)) if randomise else None
    with atomic_write_dir(output, inputs=inputs, replace=replace) as tmp:  # refuses a bad --out before rendering
        start = time.perf_counter()
        try:
            with ObservationRenderer() as renderer:
                result = renderer.render(s, look, seed=seed, alone_counts=False)
        except CellBuildError as e:
            raise InputError(f"{scene}: cannot build the cell to render: {e}") from None
        elapsed = time.perf_counter() - start
        write_render_files(tmp, s, result)
    truth = result.truth
    kinds = {p.id: p.kind for p in s.parts}
    unseen = [pid for pid, px in zip(truth.part_ids, truth.visible_px, strict=True)
              if px == 0 and kinds[pid] is not PartKind.GRIPPER]
    if len(unseen) == sum(kind is not PartKind.GRIPPER for kind in kinds.values()):
        err.print(f"warning: no part is in view of the observation camera in scene {_esc(s.id)}; "
                  "the images show the table and the gripper only", highlight=False, soft_wrap=True)
    elif unseen:
        err.print(f"warning: {len(unseen)} part(s) have no visible pixel: {_esc(', '.join(unseen))}",
                  highlight=False, soft_wrap=True)
    out.print(f"rendered {_esc(s.id)} in {elapsed:.2f} s ({'randomised' if randomise else 'cell look'}, "
              f"seed {seed}): {', '.join(RENDER_FILES)} in {_esc(output)}", soft_wrap=True)


def _check_outputs(outputs: dict[str, Path | None], inputs: Sequence[Path | None]) -> None:
    """Check every output option up front: writable, not an input, and no two options naming one file."""
    given = {name: path for name, path in outputs.items() if path is not None}
    real_inputs = [p for p in inputs if p is not None]
    for name, path in given.items():
        try:
            check_writable(path, inputs=real_inputs, parents=True)
        except OutputError as e:
            raise OutputError(f"{name}: {e}") from None
    seen: dict[str, str] = {}
    for name, path in given.items():
        key = os.path.realpath(path)
        if key in seen:
            raise OutputError(f"{name} {path}: is also the path of {seen[key]}")
        seen[key] = name


@app.command()
def execute(
    scene_file: Annotated[Path, typer.Argument(help="Scene JSON file.")],
    plan_file: Annotated[Path, typer.Argument(help="GlobalPlan JSON file.")],
    video: Annotated[Path | None, typer.Option(help="Record an mp4 (cell and wrist cameras).")] = None,
    trace: Annotated[Path | None, typer.Option(help="Write the tick-by-tick trace and F/T stream (JSON).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of sensor noise.", **SeedOption)] = 0,
    observation: Annotated[Path | None, typer.Option(
        "--observation", help="Observation JSON the plan was made from (default: the oracle observation).")] = None,
    repair: Annotated[bool, typer.Option("--repair/--no-repair",
                                         help="Compile the explicit, counted repair node (off by default).")] = False,
    insertion: Annotated[str, typer.Option(help="After capture: spiral (compliant push) or hybrid (the insertion "
                                                "policy takes over).")] = "spiral",
    policy_dir: Annotated[Path | None, typer.Option(help="With --insertion hybrid: the policy directory "
                                                         "(default: the shipped policy).")] = None,
    hand_off: Annotated[str, typer.Option(help="With --insertion hybrid: where the policy takes over: drop (at "
                                               "the spiral's depth drop), lifted (the environment's free, tared "
                                               "start above the contact) or confirmed (after the capture is "
                                               "confirmed).")] = "drop",
) -> None:
    """Execute a global plan as a behaviour tree of force-aware skills in the simulated UR3 cell.

    The robot side sees only the Observation and the plan; the scene builds the simulated cell and judges.
    Exit 0 when every goal pair ends assembled in the simulator's true state, 1 when not. ``--trace`` and
    ``--video`` are checked before the simulation and appear together, whole, only when the run completes.
    """
    from pegboard.execution.commands import execute as run_execute

    inputs = [p for p in (scene_file, plan_file, observation) if p is not None]
    _check_outputs({"--video": video, "--trace": trace}, inputs)
    _load_scene(scene_file)  # the scene and plan files are read with the same limits and messages as elsewhere
    _validate(plan_file, read_json(plan_file), GlobalPlan)
    with ExitStack() as stack:
        # Both outputs go to temp files renamed only when the whole run (simulation and encoding) succeeded.
        tmp_video = stack.enter_context(atomic_output(video, inputs=inputs, keep_suffix=True)) if video else None
        tmp_trace = stack.enter_context(atomic_output(trace, inputs=inputs)) if trace else None
        result = run_execute(scene_file, plan_file, video=tmp_video, trace=tmp_trace, seed=seed,
                             observation_file=observation, repair=repair, insertion=insertion,
                             policy_dir=policy_dir, hand_off=hand_off)
    raise typer.Exit(0 if result.success else EXIT_NOT_EXECUTABLE)


@app.command("bt")
def bt_command(
    plan_file: Annotated[Path, typer.Argument(help="GlobalPlan JSON file.")],
    dot: Annotated[Path | None, typer.Option(help="Also write the tree as Graphviz dot.")] = None,
    png: Annotated[Path | None, typer.Option(help="Also render a PNG (needs Graphviz).")] = None,
) -> None:
    """Render the behaviour tree compiled from a global plan."""
    import shutil

    from pegboard.execution.bt import render_dot, render_text
    from pegboard.execution.executor import tree_for

    _check_outputs({"--dot": dot, "--png": png}, [plan_file])
    if png is not None and shutil.which("dot") is None:
        raise InputError("--png needs Graphviz's `dot` on PATH")
    plan_ = _validate(plan_file, read_json(plan_file), GlobalPlan)
    root = tree_for(plan_)
    out.print(render_text(root), markup=False, highlight=False)
    if dot is not None:
        atomic_write_text(dot, render_dot(root), inputs=[plan_file])
    if png is not None:
        import py_trees

        graph = py_trees.display.dot_tree(root)
        with atomic_output(png, inputs=[plan_file], keep_suffix=True) as tmp:
            graph.write(str(tmp), format="png")


_CHECKPOINT_FILES = frozenset({"config.json", "weights.pt", "weights.safetensors", "metrics.json"})
"""What ``train jstrans`` and ``train grhp`` write; a directory holding anything else is not replaced."""


def _refuse_foreign_files(target: Path, allowed: frozenset[str], what: str) -> None:
    """Refuse an ``--out`` directory that holds anything but ``allowed`` (it is about to be replaced whole)."""
    if not os.path.isdir(target) or os.path.islink(target):
        return
    try:
        names = {entry.name for entry in os.scandir(target)}
    except OSError as e:
        raise OutputError(f"--out {target}: cannot read directory ({e.strerror or e})") from None
    foreign = sorted(names - allowed)
    if foreign:
        raise OutputError(f"--out {target}: holds files that are not {what} "
                          f"({', '.join(foreign[:3])}); refusing to replace it")


@contextmanager
def _checkpoint_dir(target: Path) -> Iterator[Path]:
    """A temp directory that replaces the checkpoint ``target`` whole on success (weights and config together)."""
    _refuse_foreign_files(target, _CHECKPOINT_FILES, "a model checkpoint")
    try:
        with atomic_write_dir(target, replace=True) as tmp:
            yield tmp
    except OutputError as e:
        raise OutputError(f"--out {e}") from None


@train_app.command("grhp")
def train_grhp(
    out_dir: Annotated[
        Path | None, typer.Option("--out", "-o", help="Where to write (default: the shipped copy).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Training seed.", **SeedOption)] = 0,
) -> None:
    """Train the C4 baseline's GNN (GRHP-style) by imitation of oracle plans on the train split (reproduces the
    shipped weights byte for byte with the same seed). The output directory is replaced whole."""
    from pegboard.baselines.grhp import shipped_model_dir
    from pegboard.baselines.grhp_training import train_grhp as run_training

    with _checkpoint_dir(out_dir or shipped_model_dir()) as tmp:
        metrics = run_training(tmp, seed=seed)
    out.print_json(json.dumps(metrics, default=str))


@train_app.command("jstrans")
def train_jstrans(
    out_dir: Annotated[
        Path | None, typer.Option("--out", "-o", help="Where to write (default: the shipped copy).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Training seed.", **SeedOption)] = 0,
    features: Annotated[str, typer.Option(
        help="Feature kind: js (paper S0), logits (A3.2) or embedding (A3.1, needs --perception learned).")] = "js",
    perception: Annotated[str, typer.Option(
        help="Perception of the training data: the stand-in's finetuned or pretrained profile, or learned "
             "(from pixels; about a second a scene).")] = "finetuned",
) -> None:
    """Train JS-Trans on the train split and write weights + Table V metrics (reproduces the shipped model).

    The output directory is checked before training and replaced whole (weights, config and metrics together).
    """
    from pegboard.planning.augment import FeatureKind
    from pegboard.planning.augment.commands import train_jstrans as run_training
    from pegboard.planning.augment.dataset import LEARNED_PROFILE, PERCEPTION_PROFILES
    from pegboard.planning.augment.network import shipped_model_dir

    try:
        kind = FeatureKind(features)
    except ValueError:
        raise InputError(f"--features: unknown feature kind {features!r}; "
                         f"known: {', '.join(k.value for k in FeatureKind)}") from None
    if perception not in PERCEPTION_PROFILES:
        raise InputError(f"--perception: unknown perception {perception!r}; known: {', '.join(PERCEPTION_PROFILES)}")
    if kind is FeatureKind.EMBEDDING and perception != LEARNED_PROFILE:
        raise InputError(f"--features embedding: the {perception} stand-in has no image encoder; "
                         f"use --perception {LEARNED_PROFILE}")
    with _checkpoint_dir(out_dir or shipped_model_dir()) as tmp:
        metrics = run_training(tmp, seed=seed, feature_kind=features, perception=perception)
    out.print_json(json.dumps({k: v for k, v in metrics.items() if k != "paper_s0"}))


_INSERTION_FILES = frozenset({"policy.zip", "policy.json", "metrics.json", "eval_episodes.json",
                              "learning_curve.png"})
"""What ``train insertion`` writes; a directory holding anything else is not replaced."""


@train_app.command("insertion")
def train_insertion(
    out_dir: Annotated[
        Path | None, typer.Option("--out", "-o", help="Where to write (default: the shipped policy).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Training seed.", **SeedOption)] = 0,
    steps: Annotated[int | None, typer.Option(help="Environment steps (default: the shipped run's).", min=1)] = None,
    envs: Annotated[int, typer.Option(help="Environments, one worker process each.", min=1, max=64)] = 2,
    run_dir: Annotated[Path | None, typer.Option(help="Checkpoints to resume from (default: user cache).")] = None,
    wall_cap: Annotated[float | None, typer.Option(
        help="Stop after this many seconds of training in this call (checkpointed; call again to resume).",
        min=0)] = None,
    fresh: Annotated[bool, typer.Option("--fresh", help="Ignore an existing checkpoint and start over.")] = False,
    recipe: Annotated[str, typer.Option(
        help="Curriculum, reward and evaluation grid: 'shipped' (the shipped policy's run) or 'grasp' (the hybrid "
             "skill's hand-offs, off-centre grasps, the reward's grasp terms; needs --out).")] = "shipped",
) -> None:
    """Train the fine-insertion policy with PPO on pegboard/PegInsert-v0 (curriculum over clearance, XY error and
    tilt) and evaluate it against pushing straight down on a held-out grid; reproduces the shipped policy.

    Ctrl-C or --wall-cap stops at a rollout boundary with a checkpoint; the same command resumes. The output
    directory (policy.zip, policy.json, metrics.json, eval_episodes.json, learning_curve.png) is replaced whole,
    and only when the run has finished.
    """
    from pegboard.execution.insertion.policy import shipped_policy_dir
    from pegboard.execution.insertion.training import DEFAULT_TOTAL_STEPS, RECIPES
    from pegboard.execution.insertion.training import train_insertion as run_training

    if recipe not in RECIPES:
        raise InputError(f"--recipe {recipe!r}: not a training recipe; known: {sorted(RECIPES)}")
    if recipe != "shipped" and out_dir is None:
        # The shipped policy is the shipped recipe's run (a test checks); another recipe writes elsewhere.
        raise InputError(f"--recipe {recipe}: needs --out (the shipped policy is the 'shipped' recipe's run)")
    chosen = RECIPES[recipe]
    target = out_dir or shipped_policy_dir()
    _refuse_foreign_files(target, _INSERTION_FILES, "an insertion policy")
    default_runs = f"run-seed{seed}" if recipe == "shipped" else f"run-{recipe}-seed{seed}"
    runs = _check_dir(run_dir or user_cache_dir() / "insertion" / default_runs, "--run-dir")
    total = steps or DEFAULT_TOTAL_STEPS
    stopped: dict[str, Any] = {}
    try:
        with atomic_write_dir(target, replace=True) as tmp:
            result = run_training(tmp, seed=seed, total_steps=total, n_envs=envs, run_dir=runs,
                                  resume=not fresh, wall_cap_s=wall_cap, curriculum=chosen.curriculum,
                                  weights=chosen.weights, eval_grid=chosen.eval_grid)
            if not result.finished:
                stopped = {"finished": False, "stopped_by": result.stopped_by, "steps_done": result.steps_done,
                           "total_steps": total, "stage": result.stage, "run_dir": str(runs)}
                raise _NotFinished
    except _NotFinished:
        out.print_json(json.dumps(stopped))  # nothing replaced; the same command resumes from run_dir
        return
    except OutputError as e:
        raise OutputError(f"--out {e}") from None
    metrics = result.metrics or {}
    out.print_json(json.dumps({"finished": True, "out": str(target), "steps_done": result.steps_done,
                               "train_wall_s": result.train_wall_s,
                               "eval_seated_pct": {k: metrics.get("eval", {}).get(k, {}).get("seated_pct")
                                                   for k in ("ppo", "push_down")}}))


class _NotFinished(Exception):
    """Raised inside ``train insertion``'s output directory when a cap stopped the run (nothing is replaced)."""


_PERCEPTION_FILES = frozenset({"detector.pt", "detector_metrics.json", "semantic.pt", "semantic_pretrained.pt",
                               "semantic_metrics.json", "size_calibration.json", "training.json",
                               "pegboard_clip_tiny.json"})
"""What ``train perception`` writes; a directory holding anything else is not replaced."""


@train_app.command("perception")
def train_perception(
    out_dir: Annotated[
        Path | None, typer.Option("--out", "-o", help="Where to write (default: the shipped copy).")
    ] = None,
    data_dir: Annotated[Path | None, typer.Option("--data", help="Rendered data (default: user cache).")] = None,
    run_dir: Annotated[Path | None, typer.Option(help="Checkpoints to resume from (default: user cache).")] = None,
    seed: Annotated[int, typer.Option(help="Training seed.", **SeedOption)] = 0,
    threads: Annotated[int | None, typer.Option(help="Torch threads per training (default: 1 with --jobs 2, "
                                                     "else torch's choice).", min=1)] = None,
    jobs: Annotated[int, typer.Option(help="2: train the detector and the CLIP model side by side in two "
                                           "processes; 1: one after the other.", min=1, max=2)] = 2,
) -> None:
    """Render the perception train/val splits, fit the size calibration, train the Mask R-CNN detector and the
    CLIP semantic model (generic stage, then domain fine-tuning); reproduces the shipped weights.

    Renders and checkpoints are kept, so an interrupted run resumes. The output directory is replaced whole.
    """
    from pegboard.perception.learned.pipeline import MODELS_DIR
    from pegboard.perception.training.run import train_perception as run_training

    target = out_dir or MODELS_DIR
    _refuse_foreign_files(target, _PERCEPTION_FILES, "perception weights")
    data_root = _check_dir(data_dir or user_cache_dir() / "perception" / "data", "--data")
    runs = _check_dir(run_dir or user_cache_dir() / "perception" / f"run-seed{seed}", "--run-dir")
    try:
        with atomic_write_dir(target, replace=True) as tmp:
            summary = run_training(tmp, data_root=data_root, run_dir=runs, seed=seed, threads=threads,
                                   jobs=jobs)
    except OutputError as e:
        raise OutputError(f"--out {e}") from None
    out.print_json(json.dumps({"wall": summary["wall"], "out": str(target)}))


def _load_checkpoint(model_dir: Path) -> Any:
    """Load a JS-Trans checkpoint directory; anything missing or corrupt is one line naming it (exit 2)."""
    import pickle

    from pegboard.planning.augment.network import CONFIG_FILE, JSTransModel

    if not model_dir.is_dir():
        raise InputError(f"--model {model_dir}: not a directory (expected a JS-Trans checkpoint directory)")
    read_json(model_dir / CONFIG_FILE)  # bounded, strict parse first: a hostile config is refused cleanly
    try:
        return JSTransModel.load(model_dir)
    except (OSError, ValueError, KeyError, TypeError, AttributeError, RuntimeError, EOFError,
            pickle.UnpicklingError) as e:
        detail = str(e).splitlines()[0] if str(e) else ""
        raise InputError(f"--model {model_dir}: not a usable JS-Trans checkpoint "
                         f"({type(e).__name__}: {detail[:200]})") from None


@eval_app.command("jstrans")
def eval_jstrans(
    model_dir: Annotated[Path | None, typer.Option("--model", help="Checkpoint directory.")] = None,
    suite: Annotated[str, typer.Option(help="Suite whose goal pairs to evaluate on.")] = "bench100",
    seed: Annotated[int, typer.Option(help="Perception seed.", **SeedOption)] = 0,
) -> None:
    """Table V metrics of a JS-Trans checkpoint (labels from the oracle)."""
    from pegboard.planning.augment.commands import evaluate_jstrans

    _check_suite_name(suite, "--suite")
    if model_dir is not None:
        _load_checkpoint(model_dir)
    out.print_json(json.dumps(evaluate_jstrans(model_dir, suite, seed)))


@eval_app.command("topo")
def eval_topo(
    suite: Annotated[str, typer.Option(help="Suite to evaluate on.")] = "bench100",
    perception_seed: Annotated[
        int | None, typer.Option(help="Use the perceived initial state of this perception seed.", **SeedOption)
    ] = None,
) -> None:
    """Oracle local plans merged by TOPO and each A4 ablation, dry-run on the true scenes."""
    from pegboard.planning.topo.commands import evaluate_oracle_topo

    _check_suite_name(suite, "--suite")
    results = evaluate_oracle_topo(suite, perception_seed=perception_seed)
    table = Table("variant", "success %", "independent", "dependent", "avg unmet", box=None)
    for name, row in results.items():
        table.add_row(
            _esc(name),
            str(row.get("success_rate")),
            str(row.get("independent")),
            str(row.get("dependent")),
            str(row.get("avg_unmet")),
        )
    out.print(table)


def _split_debug(args: Sequence[str]) -> tuple[bool, list[str]]:
    """Whether ``--debug`` is given anywhere before a ``--`` separator, and the arguments without it."""
    rest: list[str] = []
    debug = False
    for i, arg in enumerate(args):
        if arg == "--":
            rest.extend(args[i:])
            break
        if arg == "--debug":
            debug = True
        else:
            rest.append(arg)
    return debug, rest


def _one_line(text: str) -> str:
    """A message on one line (a message with line breaks, e.g. a tool's stderr, is joined with ' | ')."""
    return " | ".join(line.strip() for line in text.splitlines() if line.strip()) or text


def _fail(message: str, code: int, debug: bool) -> None:
    if debug:
        traceback.print_exc()
    err.print(f"[bold red]error:[/] {_esc(_one_line(message))}", highlight=False, soft_wrap=True)
    sys.exit(code)


def _llm_failed_everywhere(plans: Sequence[LocalPlan]) -> bool:
    """Every pair fell back after attempts that all failed in the language model itself (no answer at all)."""
    attempts = [a for p in plans for a in p.attempts]
    return bool(attempts) and all(p.source is PlanSource.FALLBACK for p in plans) and all(
        a.llm_failed for a in attempts)


def main(argv: Sequence[str] | None = None) -> None:
    """Console-script entry point: bad input is one line on stderr and exit 2 (see the module docstring).

    ``--debug`` anywhere before ``--`` adds the traceback; the exit code stays the same.
    """
    debug, args = _split_debug(sys.argv[1:] if argv is None else argv)
    try:
        code = app(args=args, prog_name="pegboard", standalone_mode=False)
    except InputError as e:
        _fail(str(e), EXIT_BAD_INPUT, debug)
    except NoArgsIsHelpError as e:
        e.show()
        sys.exit(EXIT_BAD_INPUT)
    except UsageError as e:
        hint = f" (see '{e.ctx.command_path} --help')" if e.ctx is not None else ""
        _fail(e.format_message() + hint, EXIT_BAD_INPUT, debug)
    except typer.TyperException as e:  # click's other errors (a file it could not open, ...)
        _fail(e.format_message(), EXIT_BAD_INPUT, debug)
    except (KeyboardInterrupt, typer.Abort):
        err.print("interrupted", highlight=False)
        sys.exit(EXIT_INTERRUPTED)
    except Exception as e:  # a bug: say so in one line, never as exit 1 (which is a verdict)
        _fail(f"internal error: {type(e).__name__}: {e} (rerun with --debug for the traceback)",
              EXIT_INTERNAL_ERROR, debug)
    if code == EXIT_INTERRUPTED:  # typer turns Ctrl-C inside a command into Exit(130)
        err.print("interrupted", highlight=False)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
