"""Learned perception: the Mask R-CNN detector, the CLIP semantic-group model and geometry from depth."""
