"""Two-view estimation from correspondences: adaptive MAGSAC++ with local optimisation, PROSAC,
a robust final refinement, a significance test and FSNet in the loop (`estimator`), with its
options as structs (`options`)."""

from fsnet_jax.estimation.estimator import (
    METHODS,
    estimate_fundamental,
    estimate_relative_pose,
)
from fsnet_jax.estimation.options import FSNetOptions, RansacOptions, RefineOptions
from fsnet_jax.estimation.result import TwoViewEstimate

__all__ = ["METHODS", "FSNetOptions", "RansacOptions", "RefineOptions", "TwoViewEstimate",
           "estimate_fundamental", "estimate_relative_pose"]
