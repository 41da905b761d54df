"""pegboard: neuro-symbolic multi-pair robotic assembly, end to end."""

__version__ = "0.1.0"
