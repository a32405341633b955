"""Flax Linen modules of FSNet: extractor, attention, epipolar attention, pose-error regressor."""
