"""The evaluation runner (`evaluation.runner`): skipped pairs with their reasons, empty pools as
failures."""

import numpy as np
import pytest
from evaluation_testing import (
    NUM,
    GroundTruthFSNet,
    save_indexed_pool,
)
from geometry_synthetic import make_scene

from fsnet_jax.atomic_io import write_image
from fsnet_jax.errors import InputError
from fsnet_jax.evaluation import analyses, tables
from fsnet_jax.evaluation.methods import (
    MethodConfig,
    PairContext,
)
from fsnet_jax.evaluation.runner import evaluate_pairs
from fsnet_jax.evaluation.sources import PoolRef, from_pools_dir
from fsnet_jax.hypotheses import generate_pool, save_pool, write_pool_index


def test_runner_reports_and_skips_missing_images_and_corrupt_pools(pools, tmp_path):
    folder = tmp_path / "fundamental"
    img = tmp_path / "img.png"
    write_image(img, np.full((32, 32, 3), 128, np.uint8))
    bad_img = tmp_path / "bad.png"
    bad_img.write_bytes(b"not a png")
    entries = [
        save_indexed_pool(folder, "good", pools[0], img, img),
        save_indexed_pool(folder, "no_image", pools[1], tmp_path / "missing.png", img),
        save_indexed_pool(folder, "bad_image", pools[2], img, bad_img),
        save_indexed_pool(folder, "corrupt", pools[3], img, img),
    ]
    (folder / "corrupt.npz").write_bytes(b"PK\x03\x04 truncated")
    write_pool_index(folder, entries)
    source = from_pools_dir(tmp_path, "fundamental")
    assert [p.name for p in source.pairs] == ["good", "no_image", "bad_image", "corrupt"]
    methods = ("ransac", "magsac", "fsnet")
    records, skipped = evaluate_pairs(source.pairs, methods, MethodConfig(refine=False),
                                      GroundTruthFSNet(read_images=True), progress=False)
    assert [r["name"] for r in records] == ["good"]
    assert skipped["no_image"]["reason"] == "missing image"
    assert "missing.png" in skipped["no_image"]["detail"]
    assert skipped["bad_image"]["reason"] == "unreadable image"
    assert skipped["corrupt"]["reason"] == "unreadable pool"
    assert set(records[0]["methods"]) == set(methods)
    with pytest.raises(InputError, match="pools.json"):
        from_pools_dir(tmp_path / "nowhere", "fundamental")


def test_empty_pools_count_as_failures(tmp_path):
    s = make_scene(0, n=5)
    pool = generate_pool(s.kpts0, s.kpts1, num=NUM, K0=s.K0, K1=s.K1, T_0to1=s.T)
    assert pool["empty_reason"] == "too_few_correspondences"
    save_pool(tmp_path / "e.npz", pool)
    records, skipped = evaluate_pairs([PoolRef("e", tmp_path / "e.npz")], ("magsac",),
                                      MethodConfig(), progress=False)
    assert not skipped and records[0]["methods"]["magsac"]["err_R"] == 180.0
    assert tables.summarise(records, ["magsac"])["magsac"]["all"]["mAA_max"] == 0.0
    # The analyses count the pair as failed too, so they cover the same pairs as the table.
    ctx = PairContext("e", pool, MethodConfig(), GroundTruthFSNet())
    config = analyses.AnalysisConfig()
    oracle = analyses.oracle_hook(config)(ctx, {}, PoolRef("e", None))
    assert set(oracle) == set(analyses.ORACLE_CRITERIA)
    assert all(v["err_R"] == 180.0 for v in oracle.values())
    sweep = analyses.candidate_sweep_hook(config)(ctx, {}, None)
    assert sweep["err_R"] == [180.0] and sweep["err_t"] == [180.0]
