"""Baseline planners of the paper's evaluation (C1 HTN, C2 PDDL, ...): each maps the same Observation and instruction
as C0 to one GlobalPlan in perception's ids, scored by the same dry run and metrics."""
