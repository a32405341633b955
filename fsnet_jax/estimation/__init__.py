"""Two-view estimation from correspondences: adaptive MAGSAC++ with local optimisation, PROSAC,
a robust final refinement and FSNet in the loop (`estimator`)."""

from fsnet_jax.estimation.estimator import (
    METHODS,
    TwoViewEstimate,
    estimate_fundamental,
    estimate_relative_pose,
)

__all__ = ["METHODS", "TwoViewEstimate", "estimate_fundamental", "estimate_relative_pose"]
