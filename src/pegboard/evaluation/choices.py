"""Named stage-P choices shared by the command line, the pipeline's stage registry and ``pegboard bench``
(a module of constants only, so the command line can name them without importing the pipeline)."""

from __future__ import annotations

PERCEPTION_CHOICES = ("noisy-truth", "learned", "learned-masks", "learned-pretrained")
"""Named stage-P choices: the calibrated stand-in; learned perception from pixels (Mask R-CNN + fine-tuned CLIP);
the same with the renderer's masks as detector (upper bound); and with the generic CLIP stage (ablation A1)."""
LEARNED_PERCEPTION = {"learned": ("maskrcnn", "finetuned"), "learned-masks": ("masks", "finetuned"),
                      "learned-pretrained": ("maskrcnn", "pretrained")}
"""The learned choices of :data:`PERCEPTION_CHOICES` -> (detector, semantic stage) of ``perceive_learned``."""
DEFAULT_PERCEPTION = "noisy-truth"
"""Stage P of ``plan``, ``demo`` and ``bench`` unless ``--perception`` says otherwise."""
