"""Whether a model's epipolar samples reach the true matches: line coverage, and the depth-derived
matches on the feature maps that the matching loss is supervised with.

FSNet attends, for each query point of one feature map, to D points sampled along the query's
epipolar line in the other map. Under the ground-truth hypothesis the true match lies on that
line, but the samples only cover `num_samples * spacing` network pixels of it from where the line
enters the map: a config whose samples stop halfway across the map never shows the network the
match of most queries, whatever it learns. The line coverage of a config on a set of pairs is the
share of co-visible ground-truth matches (query points with a depth-consistent match inside the
other map) that have a sample within `COVERAGE_RADIUS` feature-map pixels, over both directions.

Coordinates are feature-map pixels of the 1/4-resolution maps (`models.epipolar_sampling`).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import jax
import ml_collections
import numpy as np

from fsnet_jax.config import DOWN_FACTOR
from fsnet_jax.geometry.dense_correspondences import warp_pixels
from fsnet_jax.geometry.two_view import essential_from_pose, fundamental_from_essential
from fsnet_jax.models.epipolar_sampling import query_grid
from fsnet_jax.models.fsnet import FSNet, Geometry, hypothesis_positions
from fsnet_jax.preprocessing import crop_geometry

COVERAGE_RADIUS = 1.0  # feature-map pixels
# Below this share a config is reported as not covering its lines (training warns).
MIN_COVERAGE = 0.95


def feature_map_matches(points: np.ndarray, depth_a: np.ndarray, K_a: np.ndarray,
                        K_b: np.ndarray, T_ab: np.ndarray, disp_a: np.ndarray,
                        scale_a: np.ndarray, disp_b: np.ndarray, scale_b: np.ndarray,
                        map_size: int, depth_b: np.ndarray | None = None,
                        image_shape_b: tuple[int, int] | None = None,
                        rel_depth_tol: float = 0.2) -> np.ndarray:
    """The depth-derived matches in B's feature map of feature-map points of A.

    Args:
      points: [Q, 2] (x, y) feature-map pixels of A.
      depth_a: [H_a, W_a] depth of image A (0 = none), units of T's translation.
      K_a, K_b: [3, 3] intrinsics, original pixels.
      T_ab: [4, 4] relative pose, camera-A to camera-B coordinates.
      disp_*, scale_*: [2] crop offsets (original pixels) and resize factors (network pixels per
        original pixel) of both images (`preprocessing.crop_geometry`).
      map_size: side of the feature maps.
      depth_b: optional depth of B for the occlusion check (`dense_correspondences.warp_pixels`).
      image_shape_b: (H_b, W_b); defaults to depth_b's shape, else depth_a's.
    Returns:
      [Q, 2] float64 (x, y) feature-map pixels of B; NaN rows where the point has no
      correspondence or its match falls off B's map (outside the crop).
    """
    s_a = np.asarray(scale_a, np.float64) / DOWN_FACTOR
    s_b = np.asarray(scale_b, np.float64) / DOWN_FACTOR
    pix_a = np.asarray(points, np.float64) / s_a + np.asarray(disp_a, np.float64)
    pix_b = warp_pixels(pix_a, depth_a, K_a, K_b, T_ab, depth_b, rel_depth_tol, image_shape_b)
    on_b = (pix_b - np.asarray(disp_b, np.float64)) * s_b
    with np.errstate(invalid="ignore"):
        inside = np.all((on_b >= 0) & (on_b <= map_size - 1), axis=1)
    on_b[~inside] = np.nan
    return on_b


def flat_match_indices(matches: np.ndarray, map_size: int) -> np.ndarray:
    """[Q] int32 flat index y * W + x of the map cell nearest each match, -1 for NaN rows."""
    ok = np.isfinite(matches).all(axis=1)
    cells = np.clip(np.rint(np.where(ok[:, None], matches, 0.0)), 0, map_size - 1).astype(np.int64)
    return np.where(ok, cells[:, 1] * map_size + cells[:, 0], -1).astype(np.int32)


_positions = jax.jit(hypothesis_positions,
                     static_argnames=("map_size", "query_step", "num_samples", "spacing_net"))


def pair_line_coverage(model: FSNet, K0: np.ndarray, K1: np.ndarray, T_0to1: np.ndarray,
                       depth0: np.ndarray, depth1: np.ndarray,
                       image_shape0: tuple[int, int] | None = None,
                       image_shape1: tuple[int, int] | None = None,
                       rel_depth_tol: float = 0.2) -> tuple[int, int]:
    """(covered, co-visible) query matches of one pair under its ground-truth hypothesis.

    Args:
      model: the FSNet module (only its sampling settings are read; no parameters).
      K0, K1: [3, 3] intrinsics; T_0to1: [4, 4] pose; depth0, depth1: depth maps of the images.
      image_shape0, image_shape1: (H, W) of the images, default: their depth maps' shapes.
    Returns:
      Counts over both directions: queries of A with a co-visible match in B whose nearest line
      sample is within `COVERAGE_RADIUS` map pixels, and all queries with a co-visible match.
    """
    T = np.asarray(T_0to1, np.float64)
    T = np.vstack([T[:3], [0.0, 0.0, 0.0, 1.0]])
    shape0 = tuple(image_shape0 or np.shape(depth0))
    shape1 = tuple(image_shape1 or np.shape(depth1))
    size, side = model.image_size, model.map_size
    d0, s0 = crop_geometry(shape0[0], shape0[1], size)
    d1, s1 = crop_geometry(shape1[0], shape1[1], size)
    F = fundamental_from_essential(essential_from_pose(T[:3, :3], T[:3, 3]), K0, K1)
    geometry = Geometry(d0, s0, d1, s1)
    in_b, in_a = (np.asarray(x, np.float64) for x in _positions(
        np.asarray(F, np.float32), geometry, **model.sampling_kwargs()))
    queries = query_grid(side, model.query_step).astype(np.float64)
    m_b = feature_map_matches(queries, depth0, K0, K1, T, d0, s0, d1, s1, side, depth1, shape1,
                              rel_depth_tol)
    m_a = feature_map_matches(queries, depth1, K1, K0, np.linalg.inv(T), d1, s1, d0, s0, side,
                              depth0, shape0, rel_depth_tol)
    covered = total = 0
    for samples, matches in ((in_b, m_b), (in_a, m_a)):
        ok = np.isfinite(matches).all(axis=1)
        dist = np.linalg.norm(samples[ok] - matches[ok][:, None, :], axis=-1).min(axis=1)
        covered += int(np.sum(dist <= COVERAGE_RADIUS))
        total += int(ok.sum())
    return covered, total


def line_coverage(model_config: ml_collections.ConfigDict,
                  pairs: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """The line coverage of a model config on pairs with ground-truth depth.

    Args:
      model_config: a model config (`config.official_model_config` fields).
      pairs: dicts with K0, K1 [3, 3], T_0to1 [4, 4], depth0, depth1 [H, W] and optionally
        image_shape0 / image_shape1 (H, W).
    Returns:
      {"coverage": covered / co-visible matches over all pairs (NaN without any), "covered",
       "matches": counts, "pairs": pairs measured, "per_pair": [P] coverage of each pair
       (NaN where it has no co-visible match)}.
    """
    model = FSNet.from_config(model_config)
    covered = total = 0
    per_pair = []
    for p in pairs:
        shapes = [None if p.get(k) is None else tuple(int(x) for x in p[k])
                  for k in ("image_shape0", "image_shape1")]
        c, t = pair_line_coverage(model, p["K0"], p["K1"], p["T_0to1"], p["depth0"], p["depth1"],
                                  *shapes)
        covered, total = covered + c, total + t
        per_pair.append(c / t if t else float("nan"))
    return {"coverage": covered / total if total else float("nan"), "covered": covered,
            "matches": total, "pairs": len(per_pair), "per_pair": per_pair}


def warn_if_low(result: Mapping[str, Any], where: str) -> bool:
    """Warns (UserWarning naming `where`) when a measured coverage is under `MIN_COVERAGE`;
    returns whether it did."""
    value = float(result.get("coverage", float("nan")))
    if np.isfinite(value) and value < MIN_COVERAGE:
        warnings.warn(f"{where}: the epipolar samples reach only {value:.1%} of the co-visible "
                      f"ground-truth matches (under {MIN_COVERAGE:.0%}): raise "
                      "model.num_samples or model.sample_spacing so that num_samples x "
                      "spacing spans the feature map", UserWarning, stacklevel=2)
        return True
    return False


def entries_line_coverage(model_config: ml_collections.ConfigDict, entries: Sequence[Any],
                          max_pairs: int = 50) -> dict[str, Any] | None:
    """`line_coverage` on the first `max_pairs` pool entries (`input_pipeline.PoolEntry`) that
    record depth maps and a ground-truth pose; None when none does (the pools hold no depth
    paths: pairs without depth, or pools built before they were recorded). Unreadable pairs are
    skipped and counted (`skipped`)."""
    from fsnet_jax.data.pair import load_depth
    from fsnet_jax.hypotheses import read_pool_arrays

    pairs, skipped = [], 0
    for entry in entries:
        if len(pairs) >= max_pairs:
            break
        if not entry.depth0 or not entry.depth1:
            continue
        try:
            pool = read_pool_arrays(entry.pool_file, ("K0", "K1", "T_0to1", "image_shape0",
                                                      "image_shape1"))
            if any(pool[k] is None for k in ("K0", "K1", "T_0to1")):
                continue
            pairs.append({**pool, "depth0": load_depth(entry.depth0),
                          "depth1": load_depth(entry.depth1)})
        except Exception:  # noqa: BLE001 - a diagnostic never stops a run; counted
            skipped += 1
    if not pairs:
        return None
    return {**line_coverage(model_config, pairs), "skipped": skipped}
