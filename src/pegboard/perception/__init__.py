"""Stage P: perception backends that turn a scene (and, for real backends, its rendering) into an Observation."""

from pegboard.perception.oracle import oracle_observation
from pegboard.perception.standin import PROFILES, GroupNoise, NoisyTruthPerception

__all__ = ["PROFILES", "GroupNoise", "NoisyTruthPerception", "oracle_observation"]
