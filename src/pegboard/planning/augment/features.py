"""JS-Trans difference features (paper IV-C-1): x_j = pad/trunc(concat(Delta_JS, Delta_prob)).

Roles. A pair is seen through three instances, each compared with the instance of the same role in the
baseline scene S0_ref (a circle peg, its hole, the gripper):

- ``male`` — the insert step's target (a peg or a gear); object type *peg*.
- ``female`` — the insert step's ``into`` part (a hole, a shaft, or a hub gear); object type *hole*.
- ``tool`` — the gripper instance; object type *tool*.

Delta_JS is the mean JS divergence per object type over: peg = male {visibility, graspable}; hole = female
{rotation, visibility}; tool = gripper {occupancy}, each over the groups the instance actually has (a shaft
has no rotation group; an object type with none contributes 0). The paper lists visibility under pegs only;
this data model also gives holes a visibility group (parts stacked on a fixture occlude it), so the hole
average includes it — otherwise a blocker on the hole would be visible only through Delta_prob.

Delta_prob concatenates ``q_g - p_g^0`` for every group of :data:`~pegboard.model.SEMANTIC_GROUPS`, in
registry order, for each role in the order male, female, tool; a group the role's instance lacks contributes
zeros, and a group the reference instance lacks is compared with the uniform distribution over its labels.
The vector is zero-padded (or truncated) to :data:`INPUT_DIM`.

Ablation features: ``logits`` (A3.2) replaces everything with raw logit differences ``z - z^0`` in the same
layout (no normalisation, no JS); ``embedding`` (A3.1) would use image-embedding differences, which needs
perception that reports ``Instance.embedding`` (the noisy-truth stand-in does not).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

from pegboard.model import SEMANTIC_GROUPS, ActionName, Category, Instance, LocalPlan, Observation

EPSILON = 1e-8
"""The epsilon of the L1 normalisation (paper Eq. for p_g^0 and q_g)."""
INPUT_DIM = 64
"""Fixed input dimension of x_j (3 + 3 roles x 19 labels = 60 used, zero-padded)."""
ROLES: tuple[str, ...] = ("male", "female", "tool")
TYPE_GROUPS: dict[str, tuple[str, tuple[str, ...]]] = {
    "peg": ("male", ("visibility", "graspable")),
    "hole": ("female", ("rotation", "visibility")),
    "tool": ("tool", ("occupancy",)),
}
"""Object type -> (role whose instance it reads, groups averaged)."""
LABELS_PER_ROLE = sum(len(g.labels) for g in SEMANTIC_GROUPS.values())


class FeatureKind(str, Enum):
    """Which feature construction drives the mapper (S0 / ablations A3.1, A3.2)."""

    JS = "js"
    """Delta_JS + Delta_prob (the paper's S0)."""
    LOGITS = "logits"
    """Raw logit differences (A3.2, S2)."""
    EMBEDDING = "embedding"
    """Raw image-embedding differences (A3.1, S1); needs perception with embeddings."""


class FeatureError(ValueError):
    """Features cannot be built (missing instance, missing logits or embeddings)."""


def l1_normalise(dist: Sequence[float], eps: float = EPSILON) -> np.ndarray:
    """``p / (sum(p) + eps)`` (the paper's normalisation, applied to baseline and current alike)."""
    arr = np.asarray(dist, dtype=np.float64)
    return arr / (arr.sum() + eps)


def kl_bits(a: np.ndarray, b: np.ndarray) -> float:
    """KL(a || b) in bits, with 0 log 0 = 0."""
    mask = a > 0
    return float(np.sum(a[mask] * np.log2(a[mask] / b[mask])))


def js_divergence(p: Sequence[float], q: Sequence[float], eps: float = EPSILON) -> float:
    """Jensen-Shannon divergence (base 2, so in [0, 1]) of two L1-normalised distributions."""
    pn, qn = l1_normalise(p, eps), l1_normalise(q, eps)
    m = 0.5 * (pn + qn)
    return max(0.0, 0.5 * kl_bits(pn, m) + 0.5 * kl_bits(qn, m))


@dataclass(frozen=True)
class Reference:
    """Baseline distributions p_g^0 (and logits z^0) per role, taken from an observation of S0_ref."""

    groups: dict[str, dict[str, dict[str, float]]]
    logits: dict[str, dict[str, dict[str, float]]]
    embeddings: dict[str, list[float] | None]

    @classmethod
    def from_observation(cls, observation: Observation) -> Reference:
        """Read the baseline scene: its peg is the male, its hole the female, its gripper the tool."""
        by_cat: dict[Category, Instance] = {}
        for inst in observation.instances:
            by_cat.setdefault(inst.category, inst)
        missing = [c.value for c in (Category.PEG, Category.HOLE, Category.GRIPPER) if c not in by_cat]
        if missing:
            raise FeatureError(f"baseline observation {observation.scene_id} lacks a {', '.join(missing)} instance")
        roles = {"male": by_cat[Category.PEG], "female": by_cat[Category.HOLE], "tool": by_cat[Category.GRIPPER]}
        return cls(
            groups={r: dict(i.groups) for r, i in roles.items()},
            logits={r: dict(i.logits or {}) for r, i in roles.items()},
            embeddings={r: i.embedding for r, i in roles.items()},
        )

    def to_json(self) -> dict[str, object]:
        """JSON-friendly form (stored in the checkpoint metadata)."""
        return {"groups": self.groups, "logits": self.logits, "embeddings": self.embeddings}

    @classmethod
    def from_json(cls, data: Mapping[str, object]) -> Reference:
        """Inverse of :meth:`to_json`."""
        return cls(
            groups=data["groups"],  # type: ignore[arg-type]
            logits=data["logits"],  # type: ignore[arg-type]
            embeddings=data.get("embeddings") or {r: None for r in ROLES},  # type: ignore[arg-type]
        )


@dataclass(frozen=True)
class PairView:
    """The instances JS-Trans reads for one pair."""

    male: Instance
    female: Instance
    tool: Instance

    def role(self, name: str) -> Instance:
        """The instance playing a role."""
        return {"male": self.male, "female": self.female, "tool": self.tool}[name]


def anchors(plan: LocalPlan) -> tuple[str, str] | None:
    """(male, female) part ids of the plan's goal insert, or None when it has no usable insert.

    The plan's declared ``male``/``female`` pick the insert when given; otherwise the last insert counts."""
    inserts = [n for n in plan.nodes if n.action is ActionName.INSERT and isinstance(n.params.get("into"), str)]
    if plan.male is not None:
        inserts = [n for n in inserts if n.target == plan.male]
    if plan.female is not None:
        inserts = [n for n in inserts if n.params.get("into") == plan.female]
    if not inserts:
        return None
    last = inserts[-1]
    return last.target, str(last.params["into"])


def pair_view(observation: Observation, male: str, female: str) -> PairView:
    """Look up the pair's instances; raises :class:`FeatureError` naming what is missing."""
    try:
        m, f = observation.instance(male), observation.instance(female)
    except KeyError as err:
        raise FeatureError(str(err)) from err
    tools = [i for i in observation.instances if i.category is Category.GRIPPER]
    if not tools:
        raise FeatureError(f"observation of {observation.scene_id} has no gripper instance")
    return PairView(male=m, female=f, tool=tools[0])


def _reference_dist(ref: Reference, role: str, group: str) -> list[float]:
    labels = SEMANTIC_GROUPS[group].labels
    dist = ref.groups.get(role, {}).get(group)
    if dist is None:
        return [1.0 / len(labels)] * len(labels)
    return [dist[lab] for lab in labels]


def delta_js(view: PairView, ref: Reference, eps: float = EPSILON) -> np.ndarray:
    """The 3-D [JS_peg, JS_hole, JS_tool] summary."""
    out = []
    for _type, (role, groups) in TYPE_GROUPS.items():
        inst = view.role(role)
        values = [
            js_divergence(_reference_dist(ref, role, g), [inst.groups[g][x] for x in SEMANTIC_GROUPS[g].labels], eps)
            for g in groups
            if g in inst.groups
        ]
        out.append(float(np.mean(values)) if values else 0.0)
    return np.asarray(out)


def delta_prob(view: PairView, ref: Reference, eps: float = EPSILON) -> np.ndarray:
    """``concat_g(q_g - p_g^0)`` over roles and groups in fixed order (zeros where a role lacks a group)."""
    parts: list[np.ndarray] = []
    for role in ROLES:
        inst = view.role(role)
        for name, group in SEMANTIC_GROUPS.items():
            if name not in inst.groups:
                parts.append(np.zeros(len(group.labels)))
                continue
            q = l1_normalise([inst.groups[name][lab] for lab in group.labels], eps)
            p = l1_normalise(_reference_dist(ref, role, name), eps)
            parts.append(q - p)
    return np.concatenate(parts)


def logit_diffs(view: PairView, ref: Reference) -> np.ndarray:
    """Raw ``z - z^0`` per role/group/label in the same layout as :func:`delta_prob` (ablation A3.2)."""
    parts: list[np.ndarray] = []
    for role in ROLES:
        inst = view.role(role)
        if inst.logits is None:
            raise FeatureError(f"instance {inst.id} has no logits; A3.2 features need them")
        for name, group in SEMANTIC_GROUPS.items():
            z = inst.logits.get(name)
            if z is None:
                parts.append(np.zeros(len(group.labels)))
                continue
            z0 = ref.logits.get(role, {}).get(name, dict.fromkeys(group.labels, 0.0))
            parts.append(np.asarray([z[lab] - z0[lab] for lab in group.labels]))
    return np.concatenate(parts)


def pad_truncate(x: np.ndarray, dim: int = INPUT_DIM) -> np.ndarray:
    """Zero-pad or truncate to ``dim`` entries."""
    out = np.zeros(dim, dtype=np.float32)
    n = min(dim, x.shape[0])
    out[:n] = x[:n]
    return out


def features(view: PairView, ref: Reference, kind: FeatureKind = FeatureKind.JS, dim: int | None = None
             ) -> np.ndarray:
    """x_j for one pair, padded or truncated to ``dim`` (default: :data:`INPUT_DIM` for the JS and logit
    features; the embedding features of A3.1 keep all of their ``3 x embedding`` entries, since truncating them
    to 64 would drop the female's and the gripper's embeddings whole)."""
    if kind is FeatureKind.JS:
        raw = np.concatenate([delta_js(view, ref), delta_prob(view, ref)])
    elif kind is FeatureKind.LOGITS:
        raw = logit_diffs(view, ref)
    else:
        deltas: list[np.ndarray] = []
        for role in ROLES:
            e, e0 = view.role(role).embedding, ref.embeddings.get(role)
            if e is None or e0 is None or len(e) != len(e0):
                raise FeatureError(
                    "A3.1 embedding features need Instance.embedding on the pair and on the baseline; this "
                    "perception backend reports none (the noisy-truth stand-in has no image encoder)"
                )
            deltas.append(np.asarray(e, dtype=np.float64) - np.asarray(e0, dtype=np.float64))
        raw = np.concatenate(deltas)
    if not np.all(np.isfinite(raw)):
        raise FeatureError("non-finite feature value")
    if dim is None:
        dim = raw.shape[0] if kind is FeatureKind.EMBEDDING else INPUT_DIM
    return pad_truncate(raw, dim)

