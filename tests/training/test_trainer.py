"""Training end to end on tiny pools: kill-and-resume, preemption, overfitting, NaN stop,
validation, bfloat16, and the input pipeline's determinism. Tiny model (64x64 input).

Most of this file's time is XLA compiling a training program (1-2 CPU minutes each, even this
small), so tests share programs where what they pin allows: the same model, optimizer settings
and loss (test_sweep's soft_l1 runs too) make the same program, compiled once per suite (the
persistent cache, tests/conftest.py) and traced once per process (`state_setup._JITTED_STEPS`);
a run moves to a subprocess only where it needs a process boundary (SIGKILL)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from fsnet_jax.hypotheses import pool_index_entry, save_pool, write_pool_index

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent  # test_trainer, for the subprocess
sys.path.insert(0, str(REPO / "tests"))
from fsnet_testing import (  # noqa: E402
    official_fixture,
    random_images,
    random_variables,
    tiny_config,
)


def _rotation(axis, angle_deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.deg2rad(angle_deg)
    return np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx


def make_pools(folder: Path, num_pairs: int = 4, hypotheses: int = 6, seed: int = 0,
               exact_first: bool = True) -> Path:
    """Pools of random image pairs whose hypotheses are the ground-truth pose perturbed by known
    angles, so err_R / err_t are exact; with `exact_first` hypothesis 0 is the ground truth.
    Images are 80x64 (so the crop geometry is exercised); each has a depth map (a plane 3 m
    away, `.npy`) recorded in its pool, for the line coverage and the matching loss term."""
    import cv2

    rng = np.random.default_rng(seed)
    K = np.array([[60.0, 0, 40], [0, 60.0, 32], [0, 0, 1]])
    Ki = np.linalg.inv(K)
    out = folder / "fundamental"
    entries = []
    for p in range(num_pairs):
        a, b = random_images(80, seed=seed * 100 + p, height=64)
        paths = []
        for name, img in (("a", a), ("b", b)):
            path = folder / "images" / f"{p}_{name}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(path), img[..., ::-1])
            paths.append(str(path))
            np.save(folder / "images" / f"{p}_{name}_depth.npy", np.full((64, 80), 3.0, np.float32))
        R = _rotation(rng.normal(size=3), rng.uniform(5, 20))
        t = rng.normal(size=3)
        t /= np.linalg.norm(t)
        fs, eR, et = [], [], []
        for h in range(hypotheses):
            exact = exact_first and h == 0
            dr = 0.0 if exact else rng.uniform(0, 60)
            dt = 0.0 if exact else rng.uniform(0, 90)
            Rh = _rotation(rng.normal(size=3), dr) @ R
            th = _rotation(np.cross(t, rng.normal(size=3)), dt) @ t
            tx = np.array([[0, -th[2], th[1]], [th[2], 0, -th[0]], [-th[1], th[0], 0]])
            F = Ki.T @ tx @ Rh @ Ki
            fs.append(F / np.linalg.norm(F))
            eR.append(dr)
            et.append(min(dt, 180 - dt))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        pool = {
            "kind": "fundamental", "keypoints0": rng.uniform(0, 64, (10, 2)),
            "keypoints1": rng.uniform(0, 64, (10, 2)), "fundamentals": np.stack(fs),
            "sample_indices": np.full((hypotheses, 7), -1, np.int32),
            "err_R": np.array(eR), "err_t": np.array(et), "re1": np.array(eR) / 2 + 0.1,
            "K0": K, "K1": K, "T_0to1": T, "image0": paths[0], "image1": paths[1],
            "image_shape0": np.array([64, 80]), "image_shape1": np.array([64, 80]),
            "depth0": str(folder / "images" / f"{p}_a_depth.npy"),
            "depth1": str(folder / "images" / f"{p}_b_depth.npy"),
        }
        save_pool(out / f"pair{p}.npz", pool)
        entries.append(pool_index_entry(pool, f"pair{p}.npz"))
    write_pool_index(out, entries)
    return out


def train_config(pools: Path, **overrides):
    from fsnet_jax.training.defaults import base_config

    c = base_config()
    c.model = tiny_config()
    c.total_steps = 6
    c.batch_size = 4
    c.learning_rate = 1e-3
    c.adam_eps = 1e-3  # smooth in the gradient, so reduction-order noise stays tiny
    c.log_every = 1
    c.checkpoint_every = 3
    c.eval_every = 1000
    c.tensorboard = False
    c.progress = False
    # A few steps each: compiling the tiny step without LLVM's optimisations saves more than
    # its slower steps cost (the suite compiles about ten distinct training programs).
    c.cpu_fast_compile = True
    c.data.train_pools = (str(pools),)
    c.data.val_pools = ()
    c.data.workers = 0
    c.data.val_loss_batches = 0
    c.evals.validation.final_methods = ()
    for key, value in overrides.items():
        target = c
        *parents, leaf = key.split(".")
        for name in parents:
            target = target[name]
        target[leaf] = value
    return c


def final_params(workdir: Path, export: str = "model_last"):
    from fsnet_jax.checkpoint.io import load_checkpoint

    _, variables = load_checkpoint(workdir / export)
    import jax

    return jax.tree.leaves(jax.tree.map(np.asarray, variables))


_SUBPROCESS = textwrap.dedent("""
    import json, logging, os, signal, sys
    logging.basicConfig(level=logging.WARNING)
    sys.path.insert(0, {tests!r})
    from fsnet_jax.training.distributed import maybe_initialize_distributed
    from fsnet_jax.training.trainer import train
    maybe_initialize_distributed()  # before anything starts the XLA backend
    from test_trainer import train_config
    import jax
    assert len(jax.devices()) == {devices} * jax.process_count(), jax.devices()
    signal_at = json.loads({signal_at!r})  # [step, signal name]: process 0 signals itself

    def after_step(step):
        if signal_at and step == signal_at[0] and jax.process_index() == 0:
            os.kill(os.getpid(), getattr(signal, signal_at[1]))

    summary = train(train_config({pools!r}, **json.loads({overrides!r})), {workdir!r},
                    after_step=after_step)
    print(json.dumps(summary["preempted"]))
""")


def _env(devices: int) -> dict[str, str]:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    if devices > 1:
        # Beside the suite's flags (conftest), not instead of them.
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} " \
                           f"--xla_force_host_platform_device_count={devices}".strip()
    return env


def _code(pools: Path, workdir: Path, devices: int, overrides: dict,
          signal_at: tuple[int, str] | None = None) -> str:
    return _SUBPROCESS.format(tests=str(HERE), devices=devices, pools=str(pools),
                              overrides=json.dumps(overrides), workdir=str(workdir),
                              signal_at=json.dumps(signal_at))


def run_subprocess(pools: Path, workdir: Path, devices: int = 1,
                   signal_at: tuple[int, str] | None = None, **overrides):
    """Trains in a fresh process; `signal_at` (step, 'SIGKILL' | 'SIGTERM' | ...) makes the
    process send itself that signal right after that step."""
    return subprocess.run(
        [sys.executable, "-c", _code(pools, workdir, devices, overrides, signal_at)],
        env=_env(devices), cwd=REPO, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def pools(tmp_path_factory):
    return make_pools(tmp_path_factory.mktemp("pools"))


@pytest.fixture(scope="module")
def straight_run(pools, tmp_path_factory):
    """An uninterrupted 6-step run (the reference of the kill and preemption tests)."""
    from fsnet_jax.training.trainer import train

    workdir = tmp_path_factory.mktemp("straight")
    train(train_config(pools), workdir)
    return workdir


def test_kill_then_sigterm_then_resume_equal_the_uninterrupted_run(pools, straight_run, tmp_path,
                                                                  caplog):
    """One run interrupted twice: SIGKILL after step 4 (in a process of its own, with an input
    worker) leaves only the checkpoint of step 3 and no export; resumed, SIGTERM after step 5
    (between the checkpoints at 3 and 6) lets the step finish, saves a checkpoint of step 5 and
    returns `preempted` with the rerun hint, exporting nothing; rerun again, it ends with the
    parameters and the loss curve of the uninterrupted run. The data order depends neither on
    the input workers (1 in the first two legs, none in the last) nor on the restarts."""
    import signal
    import threading

    from fsnet_jax.training.metrics_log import read_metrics
    from fsnet_jax.training.trainer import train

    workdir = tmp_path / "interrupted"

    def checkpoints():
        return sorted(int(p.name) for p in (workdir / "checkpoints").iterdir() if p.name.isdigit())

    proc = run_subprocess(pools, workdir, signal_at=(4, "SIGKILL"), **{"data.workers": 1})
    assert proc.returncode == -9, (proc.returncode, proc.stderr[-3000:])
    assert checkpoints() == [3]
    assert not (workdir / "model_last").exists()

    def sigterm_after_5(step):
        if step == 5:
            os.kill(os.getpid(), signal.SIGTERM)

    # In this process (a second training process would trace the model again): train()
    # handles SIGTERM in the main thread only, where pytest and its xdist workers run tests.
    assert threading.current_thread() is threading.main_thread()
    before = signal.getsignal(signal.SIGTERM)
    with caplog.at_level("WARNING", logger="fsnet_jax"):
        summary = train(train_config(pools, **{"data.workers": 1}), workdir,
                        after_step=sigterm_after_5)
    assert signal.getsignal(signal.SIGTERM) is before
    assert summary["preempted"] and summary["step"] == 5
    assert "preempted at step 5; rerun the same command to resume" in caplog.text
    assert checkpoints() == [3, 5]
    assert not (workdir / "model_last").exists()

    summary = train(train_config(pools), workdir)
    assert summary["step"] == 6 and not summary["preempted"]
    for a, b in zip(final_params(straight_run), final_params(workdir), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    loss_a = [r["loss"] for r in read_metrics(straight_run) if "loss" in r]
    loss_b = [r["loss"] for r in read_metrics(workdir) if "loss" in r]
    assert [r["step"] for r in read_metrics(workdir) if "loss" in r] == list(range(1, 7))
    np.testing.assert_allclose(loss_a, loss_b, rtol=1e-6)


def test_overfits_a_handful_of_pairs(pools, tmp_path):
    from fsnet_jax.training.metrics_log import read_metrics
    from fsnet_jax.training.trainer import train

    # Four pairs, one (perturbed) hypothesis each: the model has to memorise four error pairs.
    few = make_pools(tmp_path / "few", num_pairs=4, hypotheses=1, seed=3, exact_first=False)
    train(train_config(few, total_steps=60, checkpoint_every=60, log_every=1,
                       **{"data.min_hypotheses": 1}), tmp_path / "run")
    losses = [r["loss"] for r in read_metrics(tmp_path / "run") if "loss" in r]
    assert len(losses) == 60
    assert np.mean(losses[-10:]) < 0.3 * np.mean(losses[:5]), losses


def test_non_finite_loss_stops_with_last_good_checkpoint(pools, tmp_path):
    import jax

    from fsnet_jax.training.trainer import TrainingDiverged, train

    with pytest.raises(TrainingDiverged, match="non-finite loss or gradient at step"):
        train(train_config(pools, loss="l1", learning_rate=1e38, total_steps=8,
                           checkpoint_every=1), tmp_path / "nan")
    steps = sorted(int(p.name) for p in (tmp_path / "nan" / "checkpoints").iterdir()
                   if p.name.isdigit())
    assert steps, "the first steps were finite and must have been checkpointed"
    restored = restore_state(tmp_path / "nan", steps[-1])
    assert all(np.isfinite(x).all() for x in jax.tree.leaves(restored["params"]))


class _MarkingBuild:
    """A batch builder that also leaves a file per batch built, in whichever process builds it
    (picklable, for grain's worker processes)."""

    def __init__(self, build, folder):
        self.build, self.folder = build, str(folder)

    def __call__(self, index):
        Path(self.folder, f"{os.getpid()}_{index}").touch()
        return self.build(index)


def test_pipeline_is_deterministic_across_workers_and_restores(pools, tmp_path):
    """Also: worker processes build only a few batches ahead of the consumer. (With grain's
    default read-ahead, 500 batches per worker on 16 threads, they had built over 100 within 2 s of
    the third batch: tens of GB at the paper's batch size.)"""
    import grain

    from fsnet_jax.training.input_pipeline import BatchIterator, list_pools

    entries, _ = list_pools([str(pools)], min_hypotheses=2)
    kw = dict(global_batch_size=4, seed=1, image_size=64, loss="soft_l1",
              bin_edges=(0, 5, 20, 180))
    inline = BatchIterator(entries, workers=0, **kw)
    batches = [next(inline) for _ in range(3)]
    workers = BatchIterator(entries, workers=2, prefetch=2, **kw)
    marks = tmp_path / "built"
    marks.mkdir()
    workers.dataset = grain.MapDataset.range(2**62).map(_MarkingBuild(workers.build, marks))
    try:
        for expected in batches:
            got = next(workers)
            for k in expected:
                np.testing.assert_array_equal(got[k], expected[k])
        state = workers.state()
        assert state == {"next_batch": 3}
        time.sleep(2.0)  # what an unbounded read-ahead would build meanwhile
        # At most 2 s + 3 batches ahead per worker, s its share of `prefetch` (see `_start`).
        share = math.ceil(workers.prefetch / workers.workers)
        n_built = len(list(marks.iterdir()))
        assert n_built <= 3 + workers.workers * (2 * share + 3), n_built
    finally:
        workers.close()
    again = BatchIterator(entries, workers=0, **kw)
    again.restore({"next_batch": 2})
    np.testing.assert_array_equal(next(again)["fundamental"], batches[2]["fundamental"])
    # Two processes of a multi-host run each build half of every global batch.
    halves = [BatchIterator(entries, workers=0, shard=grain.sharding.ShardOptions(i, 2), **kw)
              for i in range(2)]
    joined = np.concatenate([next(h)["err_t"] for h in halves])
    np.testing.assert_array_equal(joined, batches[0]["err_t"])
    assert batches[0]["image_a"].shape == (4, 64, 64, 3)


def test_validation_and_logs(pools, tmp_path, capsys):
    from fsnet_jax.training.metrics_log import read_metrics
    from fsnet_jax.training.trainer import train

    summary = train(train_config(pools, total_steps=2, eval_every=2, checkpoint_every=2,
                                 tensorboard=True,
                                 **{"data.val_pools": (str(pools),), "data.val_loss_batches": 1,
                                    "data.test_pools": (str(pools),),
                                    "loss_terms": {"dual_softmax_matching": 0.5},
                                    "evals.validation.final_methods": ("ransac",),
                                    "data.val_chunk_size": 4}), tmp_path / "val")
    # The line coverage is measured at start-up (the pools record depth maps) and the held-out
    # report written at the end, on the test pools.
    assert 0.0 <= summary["line_coverage"]["coverage"] <= 1.0
    assert summary["line_coverage"]["pairs"] == 4
    report = json.loads((tmp_path / "val" / "report.json").read_text())
    assert report["test_pairs"] == 4 and report["val_pairs"] == 4
    assert report["splits"]["all"]["oracle"]["mAA_max"] == pytest.approx(1.0)
    assert set(report["paired"]["all"]["fsnet_minus_magsac"]) >= {"mean", "low", "high"}
    # The same report offline, from the exported model, with the README's command.
    from fsnet_jax.training import validation

    out = tmp_path / "offline_report.json"
    assert validation.main(["--workdir", str(tmp_path / "val"), "--weights",
                            str(tmp_path / "val" / "model_last"), "--out", str(out)]) == 0
    offline = json.loads(out.read_text())
    # (As JSON text: the empty splits' metrics are NaN, which is unequal to itself.)
    assert json.dumps(offline["splits"], sort_keys=True) == json.dumps(report["splits"],
                                                                       sort_keys=True)
    assert offline["line_coverage"] is not None
    # Both refine the picks, the paper's protocol (`evals.report.refine`); --no-refine reports
    # the picks' own pool errors.
    assert report["refined"] is True and offline["refined"] is True
    plain = tmp_path / "offline_unrefined.json"
    assert validation.main(["--workdir", str(tmp_path / "val"), "--weights",
                            str(tmp_path / "val" / "model_last"), "--out", str(plain),
                            "--no-refine"]) == 0
    assert json.loads(plain.read_text())["refined"] is False
    # Arguments the report cannot use are refused before any work (exit 2), not ignored.
    run_args = ["--workdir", str(tmp_path / "val"),
                "--weights", str(tmp_path / "val" / "model_last")]
    for extra, named in ((["--out", str(out), "--baselines", "magsac"], "--baselines"),
                         (["--out", str(out), "--pools", str(pools)], "--pools"),
                         (["--test-pools", str(pools)], "--test-pools")):
        assert validation.main(run_args + extra) == 2
        assert named in capsys.readouterr().err
    val = summary["final_validation"]
    assert val["val_pairs"] == 4 and val["val_skipped"] == 0
    # Hypothesis 0 of every pool is exact, so the oracle picks errors of 0.
    assert val["val_maa_oracle"] == pytest.approx(1.0)
    assert 0.0 <= val["val_maa"] <= 1.0 and 0.0 < val["val_maa_random"] < 1.0
    assert "ransac" in val["splits"]
    records = read_metrics(tmp_path / "val")
    assert any("val_maa" in r and r["step"] == 2 for r in records)
    assert any("loss" in r for r in records)
    # The matching term is logged beside the pose loss; the objective is their weighted sum.
    logged = [r for r in records if "term_dual_softmax_matching" in r]
    assert logged and all(r["term_dual_softmax_matching"] > 0 for r in logged)
    assert logged[-1]["loss"] == pytest.approx(
        logged[-1]["pose_loss"] + 0.5 * logged[-1]["term_dual_softmax_matching"], rel=1e-4)
    assert (tmp_path / "val" / "curves.png").stat().st_size > 1000
    assert list((tmp_path / "val" / "tensorboard").iterdir())
    assert (tmp_path / "val" / "model_best" / "config.json").is_file()
    assert (tmp_path / "val" / "best").is_dir()
    # Fine-tuning from that workdir starts from its best weights (0 steps: nothing changes them).
    train(train_config(pools, total_steps=0, init_from=str(tmp_path / "val")), tmp_path / "ft")
    best = final_params(tmp_path / "val", "model_best")
    for a, b in zip(best, final_params(tmp_path / "ft"), strict=True):
        np.testing.assert_array_equal(a, b)


def test_init_from_an_official_pth():
    """`config.init_from` an official checkpoint: the official weights, in the training state's
    layout (tree and shapes of the model's variables), without PyTorch."""
    import jax

    from fsnet_jax.checkpoint.io import load_checkpoint, variable_shapes
    from fsnet_jax.config import official_model_config
    from fsnet_jax.training.state_setup import load_init_variables

    pth = official_fixture() / "fsnet_random_weights.pth"
    config = official_model_config()
    variables = load_init_variables(str(pth), config)
    want = jax.tree.map(lambda x: x.shape, variable_shapes(config))
    assert jax.tree.map(np.shape, variables) == want
    _, reference = load_checkpoint(pth, config)
    for a, b in zip(jax.tree.leaves(variables), jax.tree.leaves(reference), strict=True):
        np.testing.assert_array_equal(a, b)
    from fsnet_jax.errors import InputError

    with pytest.raises(InputError, match="config.init_from"):
        load_init_variables(str(pth.with_name("missing.pth")), config)


def test_several_hypotheses_per_pair_equal_repeated_pairs(pools, tmp_path):
    """k hypotheses per pair are k one-hypothesis examples that share the pair's encoding: the
    step on a [B, k] batch equals the step on the B * k examples with the images repeated
    (BatchNorm statistics of repeated samples are those of the originals)."""
    import jax

    from fsnet_jax.training.input_pipeline import BatchIterator, list_pools
    from fsnet_jax.training.losses import resolve_loss
    from fsnet_jax.training.state_setup import setup_state
    from fsnet_jax.training.steps import flatten_hypotheses

    entries, _ = list_pools([str(pools)], min_hypotheses=2)
    batch = next(BatchIterator(entries, global_batch_size=2, seed=1, image_size=64,
                               loss="soft_l1", bin_edges=(0, 5, 20, 180), workers=0,
                               hypotheses_per_pair=2))
    assert batch["fundamental"].shape == (2, 2, 3, 3) and batch["err_t"].shape == (2, 2)
    assert batch["image_a"].shape == (2, 64, 64, 3)
    flat = {k: np.asarray(v) for k, v in flatten_hypotheses(batch).items()}
    assert flat["fundamental"].shape == (4, 3, 3) and flat["disp_a"].shape == (4, 2)
    repeated = dict(flat, image_a=np.repeat(batch["image_a"], 2, axis=0),
                    image_b=np.repeat(batch["image_b"], 2, axis=0))
    # The trainer's own steps and fresh state: B * k = 4 flat examples make the step program
    # of every default run of this file (compiled once per suite, in the shared XLA cache).
    config = train_config(pools)
    results = []
    for name, b in (("shared", batch), ("plain", repeated)):
        run = setup_state(config, tmp_path / name, resolve_loss(config))
        results.append(run.train_step(run.state, run.to_global(b), run.learning_rate))
        run.ckpt.close()
    (shared, m_shared), (plain, m_plain) = results
    np.testing.assert_allclose(float(m_shared["loss"]), float(m_plain["loss"]), rtol=1e-5)
    np.testing.assert_allclose(float(m_shared["grad_norm"]), float(m_plain["grad_norm"]),
                               rtol=1e-4)
    for a, b in zip(jax.tree.leaves(shared.params), jax.tree.leaves(plain.params), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-6)


def test_bfloat16_compute_keeps_float32_parameters(pools, tmp_path):
    import jax

    from fsnet_jax.checkpoint.io import save_checkpoint
    from fsnet_jax.training.metrics_log import read_metrics
    from fsnet_jax.training.trainer import train

    # Fine-tuned from float32 weights written directly (no training run, no initialisation
    # program to compile); the training step is bfloat16 either way.
    config = train_config(pools, total_steps=2, checkpoint_every=2)
    config.model.dtype = "bfloat16"
    config.init_from = str(save_checkpoint(tmp_path / "float32_init", config.model,
                                           random_variables(config.model, output_scale=1.0)))
    train(config, tmp_path / "bf16")
    losses = [r["loss"] for r in read_metrics(tmp_path / "bf16") if "loss" in r]
    assert len(losses) == 2 and np.isfinite(losses).all()
    # The checkpointed state (not the export, which always casts) holds float32 parameters.
    restored = restore_state(tmp_path / "bf16", 2)
    assert all(np.asarray(x).dtype == np.float32 for x in jax.tree.leaves(restored["params"]))


def test_moving_average_is_exported_resumed_and_fine_tuned_from(pools, straight_run, tmp_path):
    """config.ema_decay: the state carries the moving average (`train_state.ema_update`), the
    export is the average, not the parameters (which follow those of the same run without
    it: the average does not feed back into training); SIGTERM after step 4 and a rerun end
    with the straight run's average; a fine-tune from the workdir starts from the average; a
    resume that changes whether the run keeps an average (or the optimizer state's structure)
    is refused, naming the option; a decay outside [0, 1) is refused before any data is
    read."""
    import signal

    import jax

    from fsnet_jax.errors import InputError
    from fsnet_jax.training.state_setup import load_init_variables
    from fsnet_jax.training.trainer import train

    averaged = dict(ema_decay=0.5)
    straight = tmp_path / "straight"
    train(train_config(pools, **averaged), straight)
    restored = restore_state(straight, 6)
    for a, b in zip(jax.tree.leaves(restored["params"]),
                    jax.tree.leaves(restore_state(straight_run, 6)["params"]), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    exported = final_params(straight)
    want = jax.tree.leaves({"batch_stats": restored["batch_stats"],
                            "params": restored["ema_params"]})
    for a, b in zip(exported, want, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    moved = [np.abs(a - b).max() for a, b in zip(jax.tree.leaves(restored["ema_params"]),
                                                  jax.tree.leaves(restored["params"]),
                                                  strict=True)]
    assert max(moved) > 1e-4, "the average must differ from the last parameters"

    def sigterm_after_4(step):
        if step == 4:
            os.kill(os.getpid(), signal.SIGTERM)

    resumed = tmp_path / "resumed"
    assert train(train_config(pools, **averaged), resumed, after_step=sigterm_after_4)[
        "preempted"]
    train(train_config(pools, **averaged), resumed)
    for a, b in zip(final_params(resumed), exported, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)

    init = load_init_variables(str(straight), train_config(pools).model)
    for a, b in zip(jax.tree.leaves(init["params"]), jax.tree.leaves(restored["ema_params"]),
                    strict=True):
        np.testing.assert_array_equal(a, b)

    with pytest.raises(InputError, match="config.ema_decay"):
        train(train_config(pools, total_steps=8), straight)
    with pytest.raises(InputError, match="another structure.*config.weight_decay"):
        train(train_config(pools, total_steps=8, weight_decay=0.1, **averaged), straight)
    with pytest.raises(InputError, match="config.ema_decay"):
        train(train_config(pools, ema_decay=1.0), tmp_path / "bad")
    assert not (tmp_path / "bad" / "checkpoints").exists()


def restore_state(workdir: Path, step: int):
    import orbax.checkpoint as ocp

    mngr = ocp.CheckpointManager((workdir / "checkpoints").absolute(),
                                 item_names=("state", "data"))
    return mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore()))["state"]


def test_runs_share_jitted_steps_exactly_when_their_programs_are_the_same(pools):
    """train() calls in one process reuse the jitted steps (no second trace) only when nothing
    the step's program depends on differs: the step count of a constant schedule and the
    learning rate (an argument of the step) do not; the loss, a loss parameter, Adam's epsilon,
    the cosine schedule's length and the CPU compile options do."""
    import jax
    from jax.sharding import Mesh

    from fsnet_jax.models.fsnet import FSNet
    from fsnet_jax.runtime.xla_options import CPU_FAST_COMPILE_OPTIONS
    from fsnet_jax.training.losses import resolve_loss
    from fsnet_jax.training.state_setup import _step_compiler_options, _steps_key

    mesh = Mesh(np.array(jax.devices()), ("data",))

    def key(**overrides):
        config = train_config(pools, **overrides)
        return _steps_key(config, resolve_loss(config),
                          FSNet.from_config(config.model, score_maps=False), mesh)

    assert key() == key(total_steps=60, checkpoint_every=60) == key(learning_rate=1e-2)
    cosine = dict(lr_schedule="cosine")
    assert key(**cosine) == key(**cosine, learning_rate=1e-2)
    for changed in (dict(loss="l1"), dict(soft_l1_scale=2.0), dict(adam_eps=1e-8),
                    dict(weight_decay=0.1), dict(ema_decay=0.9), dict(cpu_fast_compile=False)):
        assert key(**changed) != key(), changed
    assert key(**cosine) != key(**cosine, total_steps=60)
    assert _step_compiler_options(train_config(pools)) == CPU_FAST_COMPILE_OPTIONS
    assert _step_compiler_options(train_config(pools, cpu_fast_compile=False)) is None
    config = train_config(pools)
    config.model.dtype = "bfloat16"
    assert _steps_key(config, resolve_loss(config), FSNet.from_config(config.model,
                      score_maps=False), mesh) != key()
