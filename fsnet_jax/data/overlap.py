"""Visual overlap of an image pair from depth, for mining pairs in an overlap range.

The overlap of view 0 with view 1 is the fraction of view-0 pixels with depth whose surface point
view 1 sees: warped with the relative pose it lands in front of camera 1, inside view 1, and
(when view 1's depth is given) where view 1's depth agrees with it (the LoFTR occlusion check).
It is directional: overlap(0 -> 1) and overlap(1 -> 0) differ when the views see different
amounts of surface. The warp is `fsnet_jax.geometry.dense_correspondences`, so the overlap score
and the ground-truth correspondences of a pair can never disagree.
"""

from __future__ import annotations

import numpy as np

from fsnet_jax.data.pair import PairRecord, load_depth
from fsnet_jax.geometry.dense_correspondences import dense_correspondences


def overlap_from_depth(
    depth0: np.ndarray,
    depth1: np.ndarray | None,
    K0: np.ndarray,
    K1: np.ndarray,
    T_0to1: np.ndarray,
    step: int = 1,
    rel_depth_tol: float = 0.2,
    image_shape1: tuple[int, int] | None = None,
) -> float:
    """Fraction of view-0 grid pixels with depth that view 1 sees.

    Args:
      depth0: [H0, W0] depth of view 0, metres (0 / NaN = none).
      depth1: [H1, W1] depth of view 1 for the occlusion check, or None to count every pixel that
        lands inside view 1 (then `image_shape1` gives view 1's size, default view 0's).
      K0, K1: [3, 3] intrinsics, pixels. T_0to1: [4, 4] camera-0 to camera-1 pose, metres.
      step: grid spacing in pixels (1 = every pixel; the grid starts at step // 2).
      rel_depth_tol: relative depth tolerance of the occlusion check.

    Returns:
      The overlap in [0, 1]; 0 when view 0 has no depth on the grid.
    """
    depth0 = np.asarray(depth0)
    s = int(step)
    grid = depth0[s // 2 :: s, s // 2 :: s]
    with np.errstate(invalid="ignore"):
        n_valid = int(np.count_nonzero(grid > 0))
    if n_valid == 0:
        return 0.0
    kpts0, _ = dense_correspondences(
        depth0, K0, K1, T_0to1, depth1=depth1, step=s, rel_depth_tol=rel_depth_tol,
        image_shape1=image_shape1,
    )
    return len(kpts0) / n_valid


def pair_overlap(record: PairRecord, step: int = 4, rel_depth_tol: float = 0.2) -> float:
    """Overlap of a record's view 0 with its view 1 from its depth files.

    Raises InputError (naming the file) when a depth file is missing or unreadable, ValueError when
    the record has no depth.
    """
    if not record.has_depth:
        raise ValueError(f"pair {record.name}: no depth files, overlap cannot be computed")
    depth0 = load_depth(record.depth0_path)
    depth1 = load_depth(record.depth1_path)
    return overlap_from_depth(depth0, depth1, record.K0, record.K1, record.T_0to1, step=step,
                              rel_depth_tol=rel_depth_tol)
