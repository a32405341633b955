"""Evaluation: the paper's tables and analyses for any set of hypothesis pools.

Modules, one concept each (behind the top-level `evaluate.py`):
- `sources`: where the pools come from (the embedded synthetic benchmark, a pairs file, ScanNet,
  MegaDepth, or pools built earlier) and the pair list an evaluation walks.
- `methods`: the scoring methods (RANSAC, MAGSAC++, FSNet and its two MAGSAC++ combinations), all
  selecting through `fsnet_jax.selection.select` on the same pool with the same refinement.
- `estimator_rows`: the two-view estimator as rows beside them (`estimator_magsac`, ...), on the
  same pairs' correspondences.
- `runner`: the loop over pairs: progress bar, per-method timing, skip-and-report of bad pairs.
- `tables`: metrics per split and the results as a terminal table, Markdown, LaTeX and JSON.
- `analyses`: the paper's analyses (failure causes, oracle error criteria, mAA against the number
  of correspondences, candidate-filter sweep, top-5 unimodal / multimodal), each with a PNG plot.
- `cli`: the command line of `evaluate.py`.
"""
