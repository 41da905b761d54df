"""Evaluation: the stage cache (cache-replay protocol), the pipeline runner, metrics and reports."""
