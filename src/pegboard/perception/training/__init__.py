"""Training of learned perception: rendered data, the detector and the semantic-group model."""
