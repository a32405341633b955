"""Shared by the evaluation tests: synthetic pools and a ground-truth stand-in for FSNet."""

import numpy as np
from geometry_synthetic import make_scene

from fsnet_jax.evaluation.methods import (
    FSNetPoolPredictor,
    MethodConfig,
    PairContext,
)
from fsnet_jax.evaluation.sources import PoolRef
from fsnet_jax.hypotheses import generate_pool, pool_index_entry, save_pool

NUM = 40


class GroundTruthFSNet(FSNetPoolPredictor):
    """Predicts each hypothesis' true (e_t, e_R) plus `offset`; counts what it is asked."""

    def __init__(self, offset: float = 0.0, read_images: bool = False):
        super().__init__(scorer=None)
        self.offset = offset
        self.read_images = read_images
        self.scored = 0
        self.calls = 0

    def encode(self, pool):
        if self.read_images:
            from fsnet_jax.preprocessing import read_image

            for path in self.image_paths(pool):
                read_image(path)
        return None, None

    def predict(self, pool, indices=None):
        idx = np.arange(len(pool["fundamentals"])) if indices is None else np.asarray(indices)
        self.calls += 1
        self.scored += len(idx)
        return np.stack([pool["err_t"][idx], pool["err_R"][idx]], axis=1) + self.offset


def synthetic_pool(seed, n=60, outliers=0.2, planar=False, num=NUM):
    s = make_scene(seed, n=n, noise_px=0.1, outlier_ratio=outliers, planar=planar)
    return generate_pool(s.kpts0, s.kpts1, num=num, seed=seed, K0=s.K0, K1=s.K1, T_0to1=s.T)


def pool_error(pool):
    return np.maximum(pool["err_R"], pool["err_t"])


def save_indexed_pool(folder, name, pool, image0=None, image1=None):
    """Saves `pool` as FOLDER/NAME.npz (with image paths when given); returns its index entry."""
    if image0 is not None:
        pool = dict(pool, image0=str(image0), image1=str(image1))
    save_pool(folder / f"{name}.npz", pool)
    return pool_index_entry(pool, f"{name}.npz")


NO_REFINE = MethodConfig(refine=False)


def pool_records(pools, methods, hooks=None, fsnet=None, config=NO_REFINE):
    """Per-pair records as the runner makes them, from in-memory pools."""
    out = []
    for i, pool in enumerate(pools):
        ctx = PairContext(f"p{i}", pool, config, fsnet)
        selections = {m: ctx.run(m) for m in methods}
        out.append({
            "name": ctx.name, "num_correspondences": ctx.num_correspondences,
            "num_hypotheses": ctx.num_hypotheses,
            "methods": {m: {"err_R": s.err_R, "err_t": s.err_t, "index": s.index}
                        for m, s in selections.items()},
            "analyses": {k: h(ctx, selections, PoolRef(ctx.name, None))
                         for k, h in (hooks or {}).items()},
        })
    return out
