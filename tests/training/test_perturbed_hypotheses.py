"""Perturbed ground-truth training hypotheses: known angles in, the pools' own errors out."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from fsnet_jax.errors import InputError
from fsnet_jax.geometry.two_view import fundamental_from_essential
from fsnet_jax.training.perturbed_hypotheses import (
    perturbed_fundamentals,
    replace_with_perturbed,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _scene(seed: int = 0):
    """A pose and 60 exact correspondences of points in front of both cameras."""
    rng = np.random.default_rng(seed)
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    angle = np.radians(20.0)
    R = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    t = np.array([-1.0, 0.1, 0.2])
    X = np.c_[rng.uniform(-1, 1, 60), rng.uniform(-1, 1, 60), rng.uniform(3, 6, 60)]
    x0 = X @ K.T
    x1 = (X @ R.T + t) @ K.T
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return {"K0": K, "K1": K, "T_0to1": T, "keypoints0": x0[:, :2] / x0[:, 2:],
            "keypoints1": x1[:, :2] / x1[:, 2:]}


def test_zero_perturbation_is_the_ground_truth():
    s = _scene()
    F = perturbed_fundamentals(s["T_0to1"], s["K0"], s["K1"], np.random.default_rng(0), 3, 0, 0)
    R, t = s["T_0to1"][:3, :3], s["T_0to1"][:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    gt = fundamental_from_essential(tx @ R, s["K0"], s["K1"])
    gt /= np.linalg.norm(gt)
    for f in F:
        assert min(np.abs(f - gt).max(), np.abs(f + gt).max()) < 1e-12
    # Exact correspondences satisfy the epipolar constraint of the unperturbed hypothesis.
    h0 = np.c_[s["keypoints0"], np.ones(60)]
    h1 = np.c_[s["keypoints1"], np.ones(60)]
    assert np.abs(np.einsum("ni,ij,nj->n", h1, F[0], h0)).max() < 1e-9


def test_errors_are_the_perturbation_angles():
    s = _scene()
    rng = np.random.default_rng(1)
    # Rotation only: e_t stays 0 and e_R spreads over [0, 12].
    only_R = replace_with_perturbed(s, rng, 200, 1.0, 12.0, 0.0)
    assert only_R["mask"].all()
    assert np.abs(only_R["err_t"]).max() < 1e-6
    assert only_R["err_R"].max() <= 12.0 + 1e-6 and only_R["err_R"].max() > 10.0
    assert np.median(only_R["err_R"]) == pytest.approx(6.0, abs=1.5)  # U(0, 12)
    # Translation direction only: e_R stays 0 and e_t spreads over [0, 25].
    only_t = replace_with_perturbed(s, rng, 200, 1.0, 0.0, 25.0)
    assert np.abs(only_t["err_R"]).max() < 1e-6
    assert only_t["err_t"].max() <= 25.0 + 1e-6 and only_t["err_t"].max() > 20.0


def test_fraction_and_missing_ground_truth():
    s = _scene()
    assert replace_with_perturbed(s, np.random.default_rng(0), 4, 0.0, 10, 10) is None
    half = [replace_with_perturbed(s, np.random.default_rng(k), 4, 0.5, 10, 10) for k in range(400)]
    replaced = sum(int(h["mask"].sum()) for h in half if h is not None)
    assert replaced / 1600 == pytest.approx(0.5, abs=0.05)
    no_pose = dict(s, T_0to1=None)
    assert replace_with_perturbed(no_pose, np.random.default_rng(0), 4, 1.0, 10, 10) is None


def test_training_batches_with_perturbed_hypotheses(tmp_path):
    from test_trainer import make_pools

    from fsnet_jax.training.input_pipeline import BatchIterator, list_pools

    entries, _ = list_pools([str(make_pools(tmp_path, num_pairs=2))], min_hypotheses=2)
    kw = dict(global_batch_size=2, seed=1, image_size=64, loss="soft_l1",
              bin_edges=(0, 5, 20, 180), workers=0, hypotheses_per_pair=3)
    plain = next(BatchIterator(entries, **kw))
    again = next(BatchIterator(entries, perturbation=(0.0, 10.0, 10.0), **kw))
    for key in plain:
        np.testing.assert_array_equal(plain[key], again[key])
    mixed = [next(BatchIterator(entries, perturbation=(1.0, 0.5, 0.5), **kw)) for _ in range(2)]
    for key in mixed[0]:
        np.testing.assert_array_equal(mixed[0][key], mixed[1][key])  # deterministic
    # Every hypothesis replaced: tiny perturbations give tiny errors, unlike the pools' own.
    assert not np.array_equal(mixed[0]["fundamental"], plain["fundamental"])
    assert mixed[0]["err_R"].max() <= 0.5 + 1e-4 and mixed[0]["re1"].max() == 0.0
    with pytest.raises(InputError, match="perturbed_fraction"):
        BatchIterator(entries, perturbation=(0.5, 10.0, 10.0), **dict(kw, loss="re1"))
    with pytest.raises(InputError, match="perturbed_fraction"):
        BatchIterator(entries, perturbation=(1.5, 10.0, 10.0), **kw)


def test_in_process_batches_read_ahead_only_prefetch(tmp_path):
    """workers=0: at most `prefetch` batches are built ahead of the consumer (grain's default,
    500 on 16 threads, built batches for seconds and held the GIL against the trainer's
    tracing: its first step traced 6x slower)."""
    import threading
    import time

    import grain
    from test_trainer import make_pools

    from fsnet_jax.training.input_pipeline import BatchIterator, list_pools

    entries, _ = list_pools([str(make_pools(tmp_path, num_pairs=2))], min_hypotheses=2)
    batches = BatchIterator(entries, global_batch_size=2, seed=1, image_size=64, loss="soft_l1",
                            bin_edges=(0, 5, 20, 180), workers=0, prefetch=2)
    built, threads = [], set()

    def build(index):
        built.append(index)
        threads.add(threading.get_ident())
        return batches.build(index)

    batches.dataset = grain.MapDataset.range(2**62).map(build)
    first = next(batches)
    assert first["image_a"].shape == (2, 64, 64, 3)
    time.sleep(1.0)  # what a read-ahead would build meanwhile
    n_built, n_threads = len(built), len(threads)  # (an unbounded read-ahead is still going)
    batches.close()
    assert n_built <= 1 + 2, n_built
    assert n_threads == 1
