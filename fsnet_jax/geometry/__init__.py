"""Two-view geometry: plain functions on arrays (NumPy, and JAX where jit matters).

Modules, one concept each:
- `two_view`: F <-> E, point normalisation, E -> (R, t) with cheirality, pose errors.
- `residuals`: Sampson, symmetric epipolar, epipolar and optimal-correction reprojection errors,
  batched over hypotheses x correspondences (JAX).
- `minimal_solvers`: the 7-point F and 5-point E solvers, batched (numba), with the real-root
  finder of their polynomials in `polynomial_roots`.
- `dense_correspondences`: ground-truth correspondences from depth, intrinsics and relative pose.
- `magsac`: MAGSAC++ (loss, quality table, scorers) and RANSAC inlier counts (numba).
- `refinement`: the two refiners: least squares + Levenberg-Marquardt on an inlier set, and
  MAGSAC++-weighted Levenberg-Marquardt over all correspondences; `rodrigues`.

Submodules are not imported here so that importing one (e.g. `dense_correspondences` in a data
loader) does not pull in JAX.
"""
