"""Datasets: one pair record for every source, readers, a synthetic generator and pool building.

Modules, one concept each:
- `pair`: `PairRecord` and the depth loader.
- `readers`: pairs-with-ground-truth files, ScanNet and MegaDepth (LoFTR layouts) -> records.
- `overlap`: visual overlap of a pair from depth, and filtering records by overlap.
- `synthetic`: procedural indoor scenes rendered by exact ray casting.
- `synthetic_matches`: correspondences of random point scenes with outliers, no images (the
  estimator's tests and benchmarks).
- `layouts`: writers of the ScanNet, MegaDepth and pairs layouts for synthetic scenes.
- `build_pools`: records -> hypothesis pools, parallel and resumable.
- `arguments`: the dataset flags of `build-pools` and `evaluate.py` and their reader.

Submodules are not imported here so that importing one does not pull in the others' dependencies.
"""
