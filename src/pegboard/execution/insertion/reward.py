"""The paper's shaped insertion reward (section V-B) and its weights, in one dataclass.

::

    r = w1 dz_insert + w2 K_xy - w3 (beta1 |f_mean|^2 + beta2 |tau_mean|^2 + eta |w_peak|_inf)
        + w4 1(|p_z - p_z^hole| < eps)

``dz_insert`` (mm, positive deeper) and ``K_xy = exp(-alpha |p_xy - p_xy^hole|^2)`` (mm) come from the
simulator's truth: privileged state, used only here, for training, never in the observation. The force terms
use the same fused F/T window the observation is made of, in N and N m. The indicator is the seated verdict
(the male's bottom within ``eps`` of the seat, over the opening).

Two terms are not in the paper:

* ``overload_penalty``, paid once when the cell's F/T hard limit ends the episode. Without it, ending an
  episode on the safety stop would cut the remaining force penalties short and could look cheaper to the
  policy than a slow insertion. Set it to 0 for the paper's reward exactly.
* the grasp terms, ``grasp_slip_per_mm`` and ``grasp_pivot_per_deg``, paid every step for how far the
  fingers have slid down the male and how far the male has turned in the grasp since the hand-off (both from
  the simulator's truth, privileged like the depth and the alignment). A policy that presses a jammed male
  until it moves in the fingers leaves a grasp from which no later skill recovers, and no wrist reading tells
  the robot that it happened (``benchmarks/diag_grasp_slip.py``); only the reward can. Both are 0 by default
  (the shipped policy was trained without them).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class RewardWeights:
    """Weights of :func:`shaped_reward` (units in the names; defaults sized for ~10-100 step episodes)."""

    depth_per_mm: float = 1.0
    """w1: per mm of insertion gained (a full 25 mm insertion earns 25)."""
    align: float = 0.05
    """w2: per step at perfect concentric alignment (K_xy = 1)."""
    align_alpha_per_mm2: float = 0.5
    """alpha of K_xy: 0.61 at 1 mm off-axis, 0.01 at 3 mm."""
    force: float = 1.0
    """w3: scale of the whole force penalty."""
    force_sq_per_n2: float = 1e-3
    """beta1: 0.1 per step at a 10 N mean force."""
    torque_sq_per_nm2: float = 0.1
    """beta2: 0.1 per step at a 1 N m mean torque."""
    peak_per_unit: float = 5e-3
    """eta: per N (or N m) of the largest absolute peak of the window (the paper's infinity norm, which mixes
    N and N m; forces dominate it)."""
    seated: float = 10.0
    """w4: paid on the step the male is seated."""
    seat_tolerance_mm: float = 1.0
    """eps of the seated indicator: the male's bottom within this of the seat."""
    overload_penalty: float = 5.0
    """Not in the paper (module docstring): paid when the F/T hard limit ends the episode."""
    grasp_slip_per_mm: float = 0.0
    """Not in the paper (module docstring): per step and mm the fingers have slid down the male."""
    grasp_pivot_per_deg: float = 0.0
    """Not in the paper (module docstring): per step and degree the male has turned in the grasp."""


@dataclass(frozen=True)
class RewardTerms:
    """One step's reward, term by term (already weighted), for logging and tests."""

    depth: float
    align: float
    force: float
    seated: float
    overload: float
    grasp: float = 0.0

    @property
    def total(self) -> float:
        """Sum of the terms (penalties are negative)."""
        return self.depth + self.align + self.force + self.seated + self.overload + self.grasp

    def as_dict(self) -> dict[str, float]:
        """Terms and total as a plain dict."""
        return {**asdict(self), "total": self.total}


def shaped_reward(weights: RewardWeights, *, depth_gain_mm: float, xy_error_mm: float, mean_wrench: np.ndarray,
                  peak_wrench: np.ndarray, seated: bool, overload: bool, grasp_slip_mm: float = 0.0,
                  grasp_pivot_deg: float = 0.0) -> RewardTerms:
    """The shaped reward of one decision step.

    ``mean_wrench``/``peak_wrench`` are 6-D, in N and N m (the F/T window's mean and per-axis absolute peak);
    ``depth_gain_mm`` is ``z_{t-1} - z_t`` of the male's bottom, ``xy_error_mm`` its distance from the
    female's axis, ``grasp_slip_mm`` and ``grasp_pivot_deg`` how far the male has slid and turned in the grasp
    since the hand-off (all privileged; the grasp terms count only when positive).
    """
    mean = np.asarray(mean_wrench, dtype=float)
    peak = np.asarray(peak_wrench, dtype=float)
    if mean.shape != (6,) or peak.shape != (6,):
        raise ValueError(f"wrenches must be 6-D, got {mean.shape} and {peak.shape}")
    k_xy = math.exp(-weights.align_alpha_per_mm2 * xy_error_mm ** 2)
    penalty = (weights.force_sq_per_n2 * float(mean[:3] @ mean[:3])
               + weights.torque_sq_per_nm2 * float(mean[3:] @ mean[3:])
               + weights.peak_per_unit * float(np.abs(peak).max()))
    return RewardTerms(
        depth=weights.depth_per_mm * depth_gain_mm,
        align=weights.align * k_xy,
        force=-weights.force * penalty,
        seated=weights.seated if seated else 0.0,
        overload=-weights.overload_penalty if overload else 0.0,
        grasp=-(weights.grasp_slip_per_mm * max(0.0, grasp_slip_mm)
                + weights.grasp_pivot_per_deg * max(0.0, grasp_pivot_deg)),
    )
