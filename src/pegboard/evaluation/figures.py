"""The evaluation figures (paper Figs. 8-13) and the morphology numbers, from replays of pipeline configurations.

The per-scene bench files (:mod:`pegboard.evaluation.bench`) hold Table II and Table III rows but not a global
plan's step order nor where its dry run failed, so the figures come from replays:
``Pipeline(config, default_registry(), StageCache(dir)).run(scene)`` replays every stage from the stage cache
(and stage D's language model from its response cache) and gives the global plan, its dry-run report on the
true scene and stage D's local plans. One :class:`SceneRecord` per (configuration, scene) holds what the
figures need; the figures are drawn from records alone, so they are tested on hand-built records.

Figures (PNG, matplotlib's Agg renderer, no display):

- ``unmet_ecdf.png``: ECDF of unmet tokens per scene, per configuration (all, independent, dependent scenes);
- ``morphology_boxplots.png``: switch rate, chunk length and unmet tokens per configuration, independent and
  dependent scenes apart;
- ``failure_heatmap.png``: unmet tokens and structural errors by error type (action and missing token key)
  and step index, one panel per configuration;
- ``retry_dynamics.png``: stage D's sanity loop per pair: at which attempt it was accepted (or fell back), and
  the cumulative success rate over the attempt budget (configurations with LLM attempts only);
- ``success_by_shape_size.png``: the share of goal pairs assembled cleanly in the global dry run, and of
  stage-D pairs its language model planned itself, by pair type and the male part's size class.

Definitions of the numbers are in :mod:`pegboard.evaluation.morphology`; a scene's success is the bench's
(:func:`pegboard.evaluation.metrics.scene_metrics`), and a scene the bench scores as a failure without a plan is
scored the same way here.
"""

from __future__ import annotations

import io
import statistics
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pegboard.evaluation.association import associate, translate_global_plan, translate_local_plan
from pegboard.evaluation.cache import StageCache
from pegboard.evaluation.metrics import planned_assemblies, scene_metrics, scene_pair_of
from pegboard.evaluation.morphology import failure_cells, plan_morphology, unmet_tokens
from pegboard.evaluation.pipeline import Pipeline, PipelineConfig, PipelineError, SceneResult
from pegboard.evaluation.stages import c0_config, default_registry
from pegboard.io import atomic_write_bytes
from pegboard.model import CheckReport, Dependency, GlobalPlan, PlanSource, Scene
from pegboard.world.tokens import Token

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

FIGURE_DPI = 130
"""Resolution of every PNG (dots per inch)."""
MAX_HEATMAP_TYPES = 14
"""Error types shown in the failure heatmap (the most frequent over all configurations; the rest are summed
into one "other" row) so that the rows stay readable."""
SPLITS = ("all", Dependency.INDEPENDENT.value, Dependency.DEPENDENT.value)
"""Scene subsets of the morphology numbers."""
FIGURE_NAMES = ("unmet_ecdf.png", "morphology_boxplots.png", "failure_heatmap.png", "retry_dynamics.png",
                "success_by_shape_size.png")
"""The files :func:`write_figures` writes."""
_LINE_STYLES = ("-", "--", "-.", ":")
_PAIR_TYPE_LABELS = {"circle_peg_in_hole": "circle", "hexagon_peg_in_hole": "hexagon",
                     "square_peg_in_hole": "square", "gear_on_shaft": "gear/shaft", "gear_on_gear": "gear/gear"}


@dataclass(frozen=True)
class PairRecord:
    """One stage-D pair that is a pair of the scene (a spuriously selected pair is left out, as in Table III)."""

    pair_type: str
    size: str
    """Size class of the pair's male part (the part the planner chose)."""
    attempts: int
    """LLM attempts (0 for an oracle or fallback-only stage D)."""
    accepted_at: int | None
    """The 1-based attempt the sanity loop accepted; None when none was (the pair fell back) or none was made."""


@dataclass(frozen=True)
class GoalRecord:
    """One goal pair of a scene after the global plan's dry run."""

    pair_type: str
    size: str
    assembled: bool
    """Met at the end of the dry run, and no step of the planner pair that assembled it had an unmet
    precondition or a structural error (a goal met at scene start counts when it is still met)."""


@dataclass(frozen=True)
class SceneRecord:
    """What the figures need of one configuration's run on one scene."""

    config: str
    scene_id: str
    dependency: str
    success: bool
    planned: bool
    """The configuration produced a global plan (False: pair selection or TOPO failed)."""
    steps: int
    switch_rate: float | None
    chunk_length: float | None
    unmet: int
    """Unmet tokens plus structural errors (Table II's unmet; a TOPO failure counts 1, as in the bench)."""
    failures: tuple[tuple[str, int], ...] = ()
    """(error type, step index) of every unmet token and structural error."""
    pairs: tuple[PairRecord, ...] = ()
    goals: tuple[GoalRecord, ...] = ()


@dataclass
class Replay:
    """Records per configuration, and the scenes each configuration skipped (LLM response cache misses)."""

    records: dict[str, list[SceneRecord]] = field(default_factory=dict)
    skipped: dict[str, list[str]] = field(default_factory=dict)
    stage_d: dict[str, list[str]] = field(default_factory=dict)
    """Configuration -> the later configurations that share its stages P and D (and so its local plans); a
    configuration that shares an earlier one's is not a key. The stage-D figures show the keys only."""


def default_configs() -> dict[str, Callable[[], PipelineConfig]]:
    """The configurations of the A4 figures: C0 (T0), the three TOPO ablations of the bench, and T0 on S3's
    pass-through plans (``A4-poor``)."""
    from pegboard.evaluation.bench import CONFIGS

    configs: dict[str, Callable[[], PipelineConfig]] = {"C0": c0_config}
    for name in ("A4-cross", "A4-prune", "A4-stage", "A4-poor"):
        pipeline = CONFIGS[name].pipeline
        if pipeline is None:
            raise ValueError(f"bench configuration {name} is not a pipeline configuration")
        configs[name] = pipeline
    return configs


def _size_of(scene: Scene, part_id: str | None, fallback: str) -> str:
    ids = {p.id for p in scene.parts}
    return scene.part(part_id if part_id in ids else fallback).size.value


def _pair_records(result: SceneResult, ids: Mapping[str, str]) -> list[PairRecord]:
    scene = result.scene
    records = []
    for plan in result.local_plans.plans:
        try:
            pair = scene_pair_of(scene, translate_local_plan(plan, dict(ids)))
        except KeyError:  # an instance no scene part is associated with: a selection error
            pair = None
        if pair is None:
            continue
        accepted = next((a.index for a in plan.attempts if a.accepted), None) if plan.source is PlanSource.LLM else None
        male = ids.get(plan.male) if plan.male is not None else None
        records.append(PairRecord(pair.type.value, _size_of(scene, male, pair.male), len(plan.attempts), accepted))
    return records


def _goal_records(scene: Scene, plan: GlobalPlan | None, report: CheckReport) -> list[GoalRecord]:
    """Goal pairs after the dry run of ``plan`` (in scene ids), see :attr:`GoalRecord.assembled`."""
    bad = {index for _, index in failure_cells(report, plan)}
    steps = plan.steps if plan is not None else []
    records = []
    for status in report.goals:
        pair = scene.pair(status.pair_id)
        assembled = status.met
        if status.met:
            made = tuple(Token.parse(status.token).args)
            # The last step that asserts this very assembly, and every step of its planner pair.
            makers = [i for i, s in enumerate(steps) if made in planned_assemblies([s.step])]
            if makers:
                owner = steps[makers[-1]].pair_id
                assembled = not any(s.pair_id == owner and i in bad for i, s in enumerate(steps))
        records.append(GoalRecord(pair.type.value, _size_of(scene, None, pair.male), assembled))
    return records


def scene_record(config: str, result: SceneResult) -> SceneRecord:
    """The record of one pipeline run (scored as :func:`pegboard.evaluation.bench.run_scene` scores it)."""
    scene = result.scene
    plan = result.global_plan
    report = result.report or CheckReport(scene_id=scene.id, step_count=0, unmet=[], goals=[],
                                          errors=[result.error or "no plan"], executable=False)
    ids = associate(result.observation, scene)
    scored = plan or GlobalPlan(scene_id=scene.id, planner="failed", steps=[])
    success = scene_metrics(scene, scored, report, ids, selected=result.local_plans.plans).success
    shape = plan_morphology(scored)
    truth_plan = translate_global_plan(plan, ids) if plan is not None else None
    return SceneRecord(
        config=config, scene_id=scene.id, dependency=scene.dependency.value, success=success,
        planned=plan is not None, steps=shape.steps, switch_rate=shape.switch_rate,
        chunk_length=shape.chunk_length, unmet=unmet_tokens(report),
        failures=tuple(failure_cells(report, plan)), pairs=tuple(_pair_records(result, ids)),
        goals=tuple(_goal_records(scene, truth_plan, report)),
    )


def failed_record(config: str, scene: Scene) -> SceneRecord:
    """A scene whose pipeline raised before any plan (pair selection): a failure with nothing to count, as the
    bench scores it."""
    return SceneRecord(config=config, scene_id=scene.id, dependency=scene.dependency.value, success=False,
                       planned=False, steps=0, switch_rate=None, chunk_length=None, unmet=0)


def replay(configs: Mapping[str, Callable[[], PipelineConfig]], scenes: Sequence[Scene], cache: StageCache, *,
           progress: bool = False) -> Replay:
    """Run (replay, when cached) every configuration on every scene; a scene whose stage D misses the LLM
    response cache in replay mode is skipped for that configuration and listed in :attr:`Replay.skipped`."""
    from rich.progress import Progress

    from pegboard.llm import CacheMissError

    out = Replay()
    registry = default_registry()
    made = {name: make() for name, make in configs.items()}
    for name, config in made.items():
        owner = next((o for o in out.stage_d if (made[o].perception, made[o].decompose)
                      == (config.perception, config.decompose)), None)
        if owner is None:
            out.stage_d[name] = []
        else:
            out.stage_d[owner].append(name)
    with Progress(disable=not progress) as bar:
        task = bar.add_task("figure replays", total=len(configs) * len(scenes))
        for name, config in made.items():
            pipeline = Pipeline(config, registry, cache)
            records = out.records.setdefault(name, [])
            skipped = out.skipped.setdefault(name, [])
            for scene in scenes:
                try:
                    records.append(scene_record(name, pipeline.run(scene)))
                except CacheMissError:
                    skipped.append(scene.id)
                except PipelineError:
                    records.append(failed_record(name, scene))
                bar.advance(task)
    return out


# ------------------------------------------------------------------------------------------------ numbers


def _mean(values: Sequence[float]) -> float | None:
    return round(statistics.fmean(values), 4) if values else None


def _median(values: Sequence[float]) -> float | None:
    return round(statistics.median(values), 4) if values else None


def _split(records: Sequence[SceneRecord], split: str) -> list[SceneRecord]:
    return list(records) if split == "all" else [r for r in records if r.dependency == split]


def morphology_summary(records: Mapping[str, Sequence[SceneRecord]]) -> dict[str, dict[str, dict[str, Any]]]:
    """Per configuration and split (all, independent, dependent): scenes, success %, switch rate (mean and median
    over plans of at least two steps), chunk length (over non-empty plans), unmet tokens (mean, share of scenes
    with none, max) and scenes without a plan."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for config, rows in records.items():
        out[config] = {}
        for split in SPLITS:
            part = _split(rows, split)
            switch = [r.switch_rate for r in part if r.switch_rate is not None]
            chunk = [r.chunk_length for r in part if r.chunk_length is not None]
            unmet = [r.unmet for r in part]
            out[config][split] = {
                "scenes": len(part),
                "success_rate": round(100.0 * sum(r.success for r in part) / len(part), 2) if part else None,
                "switch_rate_mean": _mean(switch), "switch_rate_median": _median(switch),
                "chunk_length_mean": _mean(chunk), "chunk_length_median": _median(chunk),
                "unmet_mean": _mean(unmet),
                "unmet_zero_share": round(sum(u == 0 for u in unmet) / len(unmet), 4) if unmet else None,
                "unmet_max": max(unmet) if unmet else None,
                "no_plan": sum(not r.planned for r in part),
            }
    return out


def ecdf(values: Sequence[float]) -> tuple[list[float], list[float]]:
    """The empirical CDF as step points: sorted distinct values and the share of values at most each."""
    if not values:
        return [], []
    counts = Counter(values)
    xs = sorted(counts)
    ys: list[float] = []
    seen = 0
    for x in xs:
        seen += counts[x]
        ys.append(seen / len(values))
    return xs, ys


# ------------------------------------------------------------------------------------------------ drawing


def _figure(rows: int, cols: int, width_in: float, height_in: float) -> tuple[Figure, list[list[Axes]]]:
    # The object API with its own Agg canvas: no pyplot, so no process-wide backend or figure registry.
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=FIGURE_DPI, layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    return fig, [list(row) for row in axes]


def _save(fig: Figure, path: Path) -> Path:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    atomic_write_bytes(path, buffer.getvalue())
    return path


def _colors(names: Sequence[str]) -> dict[str, Any]:
    from matplotlib import colormaps

    palette = colormaps["tab10"]
    return {name: palette(i % 10) for i, name in enumerate(names)}


def _empty(ax: Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])


def plot_unmet_ecdf(records: Mapping[str, Sequence[SceneRecord]], path: Path) -> Path:
    """ECDF of unmet tokens per scene, one curve per configuration; panels: all, independent, dependent."""
    fig, axes = _figure(1, len(SPLITS), 4.0 * len(SPLITS), 3.4)
    colors = _colors(list(records))
    top = max((r.unmet for rows in records.values() for r in rows), default=0)
    for ax, split in zip(axes[0], SPLITS, strict=True):
        if not any(_split(rows, split) for rows in records.values()):
            _empty(ax, f"no {split} scenes")
            continue
        for slot, (config, rows) in enumerate(records.items()):
            xs, ys = ecdf([float(r.unmet) for r in _split(rows, split)])
            if not xs:
                continue
            # Start the step at 0 so every curve's intercept (the share of zero-defect scenes) is visible; the
            # line styles and widths keep coinciding curves (two zero-defect rows) apart.
            ax.step([-0.5, *xs, top + 0.5], [0.0, *ys, 1.0], where="post", color=colors[config],
                    linestyle=_LINE_STYLES[slot % len(_LINE_STYLES)], linewidth=2.6 - 0.4 * (slot % 4),
                    label=f"{config} (n={len(_split(rows, split))})")
        ax.set_title(f"{split} scenes", fontsize=10)
        ax.set_xlabel("unmet tokens per scene")
        ax.legend(fontsize=7, loc="lower right")
        ax.set_ylim(0.0, 1.02)
        ax.set_xlim(-0.5, top + 0.5)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("share of scenes")
    fig.suptitle("ECDF of unmet precondition tokens (dry run on the true scene)", fontsize=11)
    return _save(fig, path)


def plot_morphology(records: Mapping[str, Sequence[SceneRecord]], path: Path) -> Path:
    """Boxplots of switch rate, chunk length and unmet tokens per configuration; independent and dependent
    scenes in separate columns."""
    metrics: tuple[tuple[str, Callable[[SceneRecord], float | None]], ...] = (
        ("switch rate", lambda r: r.switch_rate),
        ("chunk length (steps)", lambda r: r.chunk_length),
        ("unmet tokens", lambda r: float(r.unmet)),
    )
    splits = SPLITS[1:]
    fig, axes = _figure(len(metrics), len(splits), 4.6 * len(splits), 2.6 * len(metrics))
    names = list(records)
    colors = _colors(names)
    for row, (label, value) in enumerate(metrics):
        for col, split in enumerate(splits):
            ax = axes[row][col]
            data = [[v for r in _split(records[n], split) if (v := value(r)) is not None] for n in names]
            if not any(data):
                _empty(ax, f"no {split} scenes")
                continue
            shown = [(n, d) for n, d in zip(names, data, strict=True) if d]
            boxes = ax.boxplot([d for _, d in shown], patch_artist=True, widths=0.6)
            ax.set_xticks(range(1, len(shown) + 1), [f"{n}\n(n={len(d)})" for n, d in shown], fontsize=7)
            for patch, (n, _) in zip(boxes["boxes"], shown, strict=True):
                patch.set_facecolor(colors[n])
                patch.set_alpha(0.6)
            ax.set_ylabel(label, fontsize=8)
            ax.grid(axis="y", alpha=0.3)
            if row == 0:
                ax.set_title(f"{split} scenes", fontsize=10)
    fig.suptitle("Execution morphology of the global plans", fontsize=11)
    return _save(fig, path)


def plot_failure_heatmap(records: Mapping[str, Sequence[SceneRecord]], path: Path) -> Path:
    """Unmet tokens and structural errors by error type (rows) and step index (columns), one panel per
    configuration, the same rows and columns in every panel."""
    totals: Counter[str] = Counter(kind for rows in records.values() for r in rows for kind, _ in r.failures)
    kinds = [k for k, _ in totals.most_common(MAX_HEATMAP_TYPES)]
    if len(totals) > len(kinds):
        kinds.append("other")
    last = max((i for rows in records.values() for r in rows for _, i in r.failures), default=0)
    # A step index of -1 (an error line without one) gets its own first column.
    first = min((i for rows in records.values() for r in rows for _, i in r.failures), default=0)
    columns = list(range(min(first, 0), last + 1))
    fig, axes = _figure(len(records), 1, max(6.0, 0.22 * len(columns) + 3.0),
                        max(2.0, 0.25 * len(kinds) + 1.0) * len(records))
    grids: dict[str, list[list[int]]] = {}
    for config, rows in records.items():
        grid = grids[config] = [[0] * len(columns) for _ in kinds]
        for r in rows:
            for kind, index in r.failures:
                grid[kinds.index(kind if kind in kinds else "other")][index - columns[0]] += 1
    # One colour scale for every panel, so that panels compare; at least 1 so an all-zero panel stays white.
    peak = max([1] + [v for grid in grids.values() for line in grid for v in line])
    for ax, (config, rows) in zip((row[0] for row in axes), records.items(), strict=True):
        grid = grids[config]
        failed = sum(1 for r in rows if r.failures)
        no_plan = sum(1 for r in rows if not r.planned)
        title = f"{config}: {failed} of {len(rows)} scenes with unmet tokens"
        if no_plan:
            title += f", {no_plan} without a plan"
        ax.set_title(title, fontsize=9)
        if not kinds:
            _empty(ax, "no unmet preconditions")
            continue
        image = ax.imshow(grid, aspect="auto", cmap="Reds", interpolation="nearest", vmin=0, vmax=peak)
        ax.set_yticks(range(len(kinds)), kinds, fontsize=7)
        step = max(1, len(columns) // 20)
        ax.set_xticks(range(0, len(columns), step), [str(c) for c in columns[::step]], fontsize=7)
        ax.set_xlabel("step index in the global plan", fontsize=8)
        fig.colorbar(image, ax=ax, label="count", shrink=0.9)
    fig.suptitle("Feasibility failures by error type (action: missing token) and step", fontsize=11)
    return _save(fig, path)


def stage_d_rows(records: Mapping[str, Sequence[SceneRecord]],
                  stage_d: Mapping[str, Sequence[str]] | None) -> dict[str, list[PairRecord]]:
    """Stage-D pairs with LLM attempts per configuration, one configuration per distinct stage D (``stage_d``:
    :attr:`Replay.stage_d`; None: every configuration), under a label naming the configurations sharing it."""
    out: dict[str, list[PairRecord]] = {}
    for config, rows in records.items():
        if stage_d is not None and config not in stage_d:
            continue
        pairs = [p for r in rows for p in r.pairs if p.attempts]
        if pairs:
            shared = list(stage_d.get(config, ())) if stage_d is not None else []
            out[f"{config} (D also in {', '.join(shared)})" if shared else config] = pairs
    return out


def plot_retry_dynamics(records: Mapping[str, Sequence[SceneRecord]], path: Path, *,
                        stage_d: Mapping[str, Sequence[str]] | None = None) -> Path:
    """Stage D's sanity loop per pair, for configurations whose stage D made LLM attempts (one per distinct
    stage D, see :func:`stage_d_rows`): (a) pairs accepted at each attempt and pairs that fell back,
    (b) cumulative share of pairs accepted within each attempt budget."""
    pairs = stage_d_rows(records, stage_d)
    fig, axes = _figure(1, 2, 10.0, 3.6)
    left, right = axes[0]
    if not pairs:
        _empty(left, "no configuration with LLM attempts")
        _empty(right, "no configuration with LLM attempts")
        return _save(fig, path)
    budget = max(p.attempts for ps in pairs.values() for p in ps)
    colors = _colors(list(pairs))
    width = 0.8 / len(pairs)
    labels = [str(k) for k in range(1, budget + 1)] + ["fallback"]
    for slot, (config, ps) in enumerate(pairs.items()):
        accepted = Counter(p.accepted_at for p in ps)
        counts = [accepted.get(k, 0) for k in range(1, budget + 1)] + [accepted.get(None, 0)]
        xs = [i + (slot - (len(pairs) - 1) / 2) * width for i in range(len(labels))]
        bars = left.bar(xs, counts, width=width, color=colors[config], label=f"{config} ({len(ps)} pairs)")
        left.bar_label(bars, fontsize=7)
        share = [sum(1 for p in ps if p.accepted_at is not None and p.accepted_at <= k) / len(ps)
                 for k in range(1, budget + 1)]
        right.plot(range(1, budget + 1), share, marker="o", color=colors[config], label=config)
    left.set_xticks(range(len(labels)), labels)
    left.set_xlabel("attempt accepted by the sanity loop")
    left.set_ylabel("pairs")
    left.set_title("(a) attempts to acceptance", fontsize=10)
    left.legend(fontsize=8)
    right.set_xticks(range(1, budget + 1))
    right.set_ylim(0.0, 1.02)
    right.set_xlabel("attempt budget")
    right.set_ylabel("share of pairs accepted")
    right.set_title("(b) cumulative success", fontsize=10)
    right.grid(alpha=0.3)
    fig.suptitle("Retry dynamics of stage D (LLM local plans)", fontsize=11)
    return _save(fig, path)


def _group(pair_type: str, size: str) -> str:
    return f"{_PAIR_TYPE_LABELS.get(pair_type, pair_type)} {size}"


def _rate_bars(ax: Axes, groups: Mapping[str, Mapping[str, list[bool]]], colors: Mapping[str, Any],
               title: str) -> None:
    """Grouped bars: one group per shape/size, one bar per configuration, the share of True with its n."""
    keys = sorted({g for per in groups.values() for g in per})
    if not keys:
        _empty(ax, "no pairs")
        return
    width = 0.8 / len(groups)
    for slot, (config, per) in enumerate(groups.items()):
        xs = [i + (slot - (len(groups) - 1) / 2) * width for i in range(len(keys))]
        rates = [sum(per[k]) / len(per[k]) if per.get(k) else 0.0 for k in keys]
        ax.bar(xs, rates, width=width, color=colors[config], label=config)
    sizes = [max(len(per.get(k, [])) for per in groups.values()) for k in keys]
    ax.set_xticks(range(len(keys)), [f"{k} (n={n})" for k, n in zip(keys, sizes, strict=True)], rotation=45,
                  ha="right", fontsize=7)
    # Head room above 1.0 for the legend, so that it hides no bar.
    ax.set_ylim(0.0, 1.3)
    ax.set_yticks([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
    ax.set_ylabel("success share")
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, ncols=3, loc="upper center")


def plot_success_by_shape_size(records: Mapping[str, Sequence[SceneRecord]], path: Path, *,
                               stage_d: Mapping[str, Sequence[str]] | None = None) -> Path:
    """(a) Share of goal pairs assembled cleanly in the global dry run, by pair type and size class, per
    configuration; (b) share of stage-D pairs its language model planned itself (Table III's "succeeded"),
    for configurations with LLM attempts (one per distinct stage D, see :func:`stage_d_rows`)."""
    goals: dict[str, dict[str, list[bool]]] = {}
    for config, rows in records.items():
        for r in rows:
            for g in r.goals:
                goals.setdefault(config, {}).setdefault(_group(g.pair_type, g.size), []).append(g.assembled)
    planned: dict[str, dict[str, list[bool]]] = {}
    for label, pairs in stage_d_rows(records, stage_d).items():
        for p in pairs:
            planned.setdefault(label, {}).setdefault(_group(p.pair_type, p.size), []).append(p.accepted_at is not None)
    fig, axes = _figure(1, 2, 12.0, 4.4)
    _rate_bars(axes[0][0], goals, _colors(list(goals)), "(a) goal pairs assembled cleanly (global dry run)")
    if planned:
        _rate_bars(axes[0][1], planned, _colors(list(planned)), "(b) stage-D pairs planned by the LLM")
    else:
        _empty(axes[0][1], "no configuration with LLM attempts")
    fig.suptitle("Success by pair type and size class", fontsize=11)
    return _save(fig, path)


def write_figures(records: Mapping[str, Sequence[SceneRecord]], out_dir: Path, *,
                  stage_d: Mapping[str, Sequence[str]] | None = None) -> list[Path]:
    """Every figure of the module docstring into ``out_dir``; retry dynamics and stage-D success show only the
    configurations with LLM attempts, one per distinct stage D (``stage_d``, see :attr:`Replay.stage_d`).
    Returns the paths, in :data:`FIGURE_NAMES` order."""
    if not records or not any(records.values()):
        raise ValueError("no scene records to draw (every scene skipped?)")
    return [
        plot_unmet_ecdf(records, out_dir / FIGURE_NAMES[0]),
        plot_morphology(records, out_dir / FIGURE_NAMES[1]),
        plot_failure_heatmap(records, out_dir / FIGURE_NAMES[2]),
        plot_retry_dynamics(records, out_dir / FIGURE_NAMES[3], stage_d=stage_d),
        plot_success_by_shape_size(records, out_dir / FIGURE_NAMES[4], stage_d=stage_d),
    ]


def build_evaluation_figures(scenes: Sequence[Scene], cache: StageCache, out_dir: Path, *,
                             configs: Mapping[str, Callable[[], PipelineConfig]] | None = None,
                             progress: bool = False) -> tuple[Replay, list[Path], dict[str, Any]]:
    """Replay ``configs`` (default :func:`default_configs`) on ``scenes`` and write every figure into
    ``out_dir``; returns the replay, the figure paths and :func:`morphology_summary` of the records."""
    run = replay(configs if configs is not None else default_configs(), scenes, cache, progress=progress)
    paths = write_figures(run.records, out_dir, stage_d=run.stage_d)
    return run, paths, morphology_summary(run.records)


def compare_with_bench(records: Mapping[str, Sequence[SceneRecord]], work_dir: Path, suite: str) -> dict[str, Any]:
    """Scenes whose replayed success or unmet count differs from a bench run's per-scene file
    (``work_dir/<config>/<suite>/<scene>.json``, :func:`pegboard.evaluation.bench.run_bench`), per configuration
    with such files: a difference means the stage caches or the code changed since that bench run."""
    import json

    out: dict[str, Any] = {}
    for config, rows in records.items():
        folder = work_dir / config / suite
        if not folder.is_dir():
            continue
        compared, differ = 0, []
        for r in rows:
            path = folder / f"{r.scene_id}.json"
            if not path.exists():
                continue
            metrics = json.loads(path.read_text(encoding="utf-8")).get("metrics", {})
            compared += 1
            if (metrics.get("success"), metrics.get("unmet")) != (r.success, r.unmet):
                differ.append({"scene": r.scene_id, "bench": [metrics.get("success"), metrics.get("unmet")],
                               "replay": [r.success, r.unmet]})
        out[config] = {"compared": compared, "differ": differ}
    return out


def regenerate_figures(suite: str, *, cache: StageCache, figure_dir: Path, json_path: Path,
                       limit: int | None = None, bench_work_dir: Path | None = None,
                       progress: bool = True) -> dict[str, Any]:
    """Replay the default configurations (:func:`default_configs`) on ``suite`` (its first ``limit`` scenes),
    write every figure into ``figure_dir`` and the morphology numbers, with a provenance manifest, to
    ``json_path``; returns what was written to ``json_path``. ``bench_work_dir``: also compare with a bench run's
    per-scene files (:func:`compare_with_bench`).

    The caller chooses the language model's cache mode (``PEGBOARD_LLM_CACHE_MODE=replay`` to use only
    recorded responses: scenes that miss are skipped and counted per configuration).
    """
    import json
    import time

    from pegboard.io import atomic_write_text
    from pegboard.provenance import manifest
    from pegboard.scenes.suites import load_suite

    scenes = load_suite(suite).scenes
    scenes = scenes[:limit] if limit else scenes
    started = time.perf_counter()
    run, paths, summary = build_evaluation_figures(scenes, cache, figure_dir, progress=progress)
    result: dict[str, Any] = {
        "suite": suite,
        "scenes": len(scenes),
        "skipped": {c: {"count": len(ids), "scenes": ids} for c, ids in run.skipped.items()},
        "stage_d_shared": run.stage_d,
        "morphology": summary,
        "figures": [p.name for p in paths],
        "wall_s": round(time.perf_counter() - started, 1),
    }
    if bench_work_dir is not None:
        result["bench_check"] = compare_with_bench(run.records, bench_work_dir, suite)
    result["manifest"] = manifest({"suite": suite, "limit": limit, "configs": list(run.records),
                                   "figure_dir": str(figure_dir)}, {})
    atomic_write_text(json_path, json.dumps(result, indent=1) + "\n")
    return result
