"""Two-view geometry: plain functions on arrays (NumPy, and JAX where jit matters).

Modules, one concept each:
- `two_view`: F <-> E, point normalisation, E -> (R, t) with cheirality, pose errors.
- `residuals`: Sampson, symmetric epipolar, epipolar and optimal-correction reprojection errors,
  batched over hypotheses x correspondences (JAX).
- `minimal_solvers`: the 7-point F and 5-point E solvers.
- `dense_correspondences`: ground-truth correspondences from depth, intrinsics and relative pose.
- `robust_scoring`: RANSAC and MAGSAC++ scores per hypothesis (JAX, jit).
- `refinement`: least squares + Levenberg-Marquardt on the Sampson error.

Submodules are not imported here so that importing one (e.g. `dense_correspondences` in a data
loader) does not pull in JAX.
"""
