"""Planning stages: D (LLM local task graphs), S (JS-Trans supportive actions), T (TOPO global sequencing).

The stages share only :mod:`pegboard.model` and :mod:`pegboard.world`; they never import each other.
"""
