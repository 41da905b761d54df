"""Stage T — TOPO: token precondition/effect projection and global topological coordination (paper IV-D).

``topo(local_plans, observation, scene_id, config) -> GlobalPlan`` is the stage; :func:`merge` is the same
from an explicit initial state and also returns what each algorithm did. Algorithms 4-6 live in
:mod:`.dependencies` and :mod:`.sort`; the global graph and Pre/Eff extraction in :mod:`.graph`.

Where the paper is silent, the choices are documented where they are made: signed-literal effects (effective
in the pair's own state) and atom keys (:mod:`.graph`, :mod:`.dependencies`), Delta(F_i) as the pair's net
change, mutual providers resolved by what each side provides (scarcest token first, never by input position),
transitive internal predecessors in the pruning, node removal after pruning, gripper blocks that the staged
sort keeps atomic and a demand-driven DFS for the coarse topological sort (:mod:`.sort`), and two extensions
beyond the paper that are on by default and switchable: causal-link protection (``TopoConfig.protect_initial``),
ordering another pair's step that may destroy a token before that token's supporter or after its consumer,
and spent-step pruning (``TopoConfig.drop_spent``, :mod:`.spent`), dropping the steps that other pairs' steps
have made useless and impossible in the merged sequence (a remove of a blocker another pair already moved,
the second copy of a shared remove or release), which effect-subset pruning cannot see because the guarded
``clear`` depends on every pair's moves at once. The DAG routines are :mod:`pegboard.graphs` (networkx).
"""

from pegboard.planning.topo.dependencies import projection, provides
from pegboard.planning.topo.graph import (
    GID_SEPARATOR,
    GlobalGraph,
    TopoCycleError,
    TopoError,
    TopoInputError,
    build_global_graph,
    gid,
)
from pegboard.planning.topo.pipeline import ABLATIONS, PLANNER_NAME, TopoConfig, TopoResult, merge, topo

__all__ = [
    "ABLATIONS", "GID_SEPARATOR", "PLANNER_NAME", "GlobalGraph", "TopoConfig", "TopoCycleError", "TopoError",
    "TopoInputError", "TopoResult", "build_global_graph", "gid", "merge", "projection", "provides", "topo",
]
