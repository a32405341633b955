"""The sweep runner end to end on a tiny config: a 2-cell sweep finishes, resumes an interrupted
run, skips finished ones, and its report's paired differences match a hand computation on the
runs' per-pair held-out errors. The statistics over seeds on made-up errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from fsnet_jax import metrics
from fsnet_jax.errors import InputError
from fsnet_jax.training.sweep import cli as sweep_cli
from fsnet_jax.training.sweep import plan as sweep_plan
from fsnet_jax.training.sweep import report as sweep_report
from fsnet_jax.training.sweep import run as sweep_run

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
from test_trainer import make_pools  # noqa: E402

# Runs train.py (argv[1:]) with `trainer.train` wrapped so that the process SIGKILLs itself right
# after step 3: an interrupted run at a known step, without a test switch in the config.
_KILL_AFTER_STEP_3 = """
import os, runpy, signal, sys
from fsnet_jax.training import trainer
_train = trainer.train
def _kill_at_3(step):
    if step == 3:
        os.kill(os.getpid(), signal.SIGKILL)
trainer.train = lambda config, workdir: _train(config, workdir, after_step=_kill_at_3)
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def _maa_by_hand(max_err):
    return np.mean([np.mean([e < t for e in max_err]) for t in range(1, 11)])


def _auc10_by_hand(max_err):
    # LoFTR: recall curve through (0, 0) and (e_(i), i / P), trapezoids, flat to 10 degrees.
    e = sorted(float(x) for x in max_err)
    xs, ys = [0.0], [0.0]
    for i, x in enumerate(e, 1):
        if x >= 10.0:
            break
        xs.append(x)
        ys.append(i / len(e))
    xs.append(10.0)
    ys.append(ys[-1])
    area = sum((xs[j + 1] - xs[j]) * (ys[j + 1] + ys[j]) / 2 for j in range(len(xs) - 1))
    return area / 10.0


def test_parse_sweep_and_seeds():
    assert sweep_plan.parse_sweep(["loss=soft_l1,l1", "config.data.bin_edges=(0,5),(0,10,20)"]) == [
        ("loss", ["soft_l1", "l1"]), ("data.bin_edges", ["(0,5)", "(0,10,20)"])]
    assert sweep_plan.parse_seeds("0, 1,2") == [0, 1, 2]
    for bad in (["loss"], ["loss=a,a"], ["loss=a", "loss=b"], ["seed=1,2"]):
        with pytest.raises(InputError, match="--sweep"):
            sweep_plan.parse_sweep(bad)
    with pytest.raises(InputError, match="--seeds"):
        sweep_plan.parse_seeds("0,x")


def test_paired_difference_on_known_errors():
    rng = np.random.default_rng(3)
    base = rng.uniform(0, 20, (3, 50))
    cell = base - 2.0  # every pair 2 degrees better: a sure gain
    for metric, by_hand in (("maa@10", _maa_by_hand), ("auc@10", _auc10_by_hand)):
        d = metrics.paired_difference(cell, base, metric, resamples=300)
        expected = np.mean([by_hand(cell[s]) - by_hand(base[s]) for s in range(3)])
        assert d["diff"] == pytest.approx(expected, abs=1e-12)
        assert 0 < d["lo"] <= d["diff"] <= d["hi"] and d["p_le_0"] == 0.0
    same = metrics.paired_difference(base, base, "maa@10", resamples=100)
    assert same["diff"] == same["lo"] == same["hi"] == 0.0


def test_first_run_starts_alone_until_it_has_trained_a_step(tmp_path):
    # The run's metrics.jsonl appears, empty, before its first step: that must not release the
    # other runs (they would compile the same programs side by side instead of reading the XLA
    # cache). The first run holds its empty file for up to 3 s, watching for the second.
    first = sweep_plan.Run("a", (), 0, tmp_path / "runs" / "a__seed0", "")
    second = sweep_plan.Run("b", (), 0, tmp_path / "runs" / "b__seed0", "")
    marker = second.workdir / "started"
    script = textwrap.dedent(f"""
        import json, pathlib, time
        work, marker = pathlib.Path({str(first.workdir)!r}), pathlib.Path({str(marker)!r})
        (work / "metrics.jsonl").write_text("")
        deadline = time.time() + 3
        while time.time() < deadline and not marker.exists():
            time.sleep(0.05)
        (work / "second_started_early.txt").write_text(str(marker.exists()))
        (work / "metrics.jsonl").write_text(json.dumps({{"step": 1, "loss": 0.5}}) + "\\n")
    """)
    commands = {first.name: [sys.executable, "-c", script],
                second.name: [sys.executable, "-c",
                              f"import pathlib; pathlib.Path({str(marker)!r}).write_text('1')"]}
    assert sweep_run.run_all([first, second], commands, parallel=2, gpus=[]) == {
        first.name: 0, second.name: 0}
    assert (first.workdir / "second_started_early.txt").read_text() == "False"
    assert marker.is_file() and sweep_run.last_trained_step(first.workdir) == 1


def test_bad_loss_in_a_sweep_fails_before_any_run(tmp_path):
    config = tmp_path / "cfg.py"
    config.write_text("from fsnet_jax.training.defaults import base_config\n"
                      "def get_config():\n    c = base_config()\n"
                      "    c.data.synthetic.enabled = True\n    return c\n")
    code = sweep_cli.main(["--config", str(config), "--workdir", str(tmp_path / "sw"),
                       "--sweep", "loss=soft_l1,nowhere_xyz:fn"])
    assert code == 2
    assert not (tmp_path / "sw" / "data").exists() and not (tmp_path / "sw" / "runs").exists()


def test_overrides_the_runs_would_drop_are_refused(tmp_path):
    # Every run's command sets the cell's values and its seeds after the shared overrides, which
    # used to be dropped silently.
    config = tmp_path / "cfg.py"
    config.write_text("from fsnet_jax.training.defaults import base_config\n"
                      "def get_config():\n    return base_config()\n")
    for override, expected in (("--config.seed=3", "--config.seed: set per run by --seeds"),
                               ("--config.data.seed=3",
                                "--config.data.seed: set per run by --seeds"),
                               ("--config.loss=ce", "--config.loss: set per cell by --sweep")):
        with pytest.raises(InputError, match=f"^{expected}"):
            sweep_plan.plan_sweep(str(config), tmp_path / "sweep", ["loss=soft_l1,l1"], [0],
                                  ["--config.learning_rate=0.001", override])


@pytest.mark.parametrize("flags,expected", [
    (["--parallel", "2"], "--parallel: not used with --report"),
    (["--shard", "0/2"], "--shard: not used with --report"),
    (["--seeds", "0,1"], "--seeds: not used with --report alone"),
    (["--config.learning_rate=0.001"], "--config.learning_rate: not used with --report alone"),
])
def test_report_refuses_the_flags_it_ignores(flags, expected, tmp_path, capsys):
    assert sweep_cli.main(["--workdir", str(tmp_path / "sw"), "--report", *flags]) == 2
    assert expected in capsys.readouterr().err


def _seed_bootstrap_by_hand(a, b, metric_by_hand, resamples):
    # paired_difference's resampling: seeds and pairs drawn together for both sides.
    rng = np.random.default_rng(0)
    s, p = a.shape
    boot = []
    for _ in range(resamples):
        si, pi = rng.integers(0, s, s), rng.integers(0, p, p)
        boot.append(np.mean([metric_by_hand(a[i][pi]) - metric_by_hand(b[i][pi]) for i in si]))
    return np.percentile(boot, 2.5), np.percentile(boot, 97.5)


def test_report_over_seeds_pairs_each_seed_with_the_baselines(tmp_path):
    # Two cells x two seeds of made-up held-out errors (the end-to-end test below trains one
    # seed per cell: four tiny runs cost minutes of the suite): mean / sd over seeds and the
    # paired difference against a hand computation, with the cell's runs listed seeds-reversed
    # so that pairing by list position would be wrong.
    rng = np.random.default_rng(5)
    pairs = np.asarray([str(tmp_path / f"pair{i}.npz") for i in range(8)])
    ncorr = np.asarray([50, 150, 80, 300, 20, 120, 90, 400])
    runs, errors = [], {}
    for cell, shift in (("loss=soft_l1", 0.0), ("loss=l1", -1.5)):
        for seed in ((0, 1) if shift == 0.0 else (1, 0)):
            run = sweep_plan.Run(cell, (("loss", cell[5:]),), seed,
                            tmp_path / "runs" / f"{cell}__seed{seed}", "")
            runs.append(run)
            e = rng.uniform(0, 15, (2, 8)) + shift
            errors[run.name] = {"pair": pairs, "err_R": np.abs(e[0]), "err_t": np.abs(e[1]),
                                "num_correspondences": ncorr,
                                "rank_corr": rng.uniform(-1, 1, 8)}
    report = sweep_report.build_report(runs, errors, resamples=150)
    assert report["baseline"] == "loss=soft_l1" and list(report["paired"]) == ["loss=l1"]
    assert report["paired"]["loss=l1"]["seeds"] == [1, 0]

    def max_err(cell, seed):
        e = errors[f"{cell}__seed{seed}"]
        return np.maximum(e["err_R"], e["err_t"])

    masks = {"0-25": ncorr <= 25, "0-100": ncorr < 100, "100-inf": ncorr >= 100,
             "all": np.ones(8, bool)}
    for split, m in masks.items():
        for metric, by_hand in (("maa@10", _maa_by_hand), ("auc@10", _auc10_by_hand)):
            for cell, seeds in (("loss=soft_l1", (0, 1)), ("loss=l1", (1, 0))):
                per_seed = [by_hand(max_err(cell, s)[m]) for s in seeds]
                got = report["cells"][cell]["metrics"][split][metric]
                assert got["per_seed"] == pytest.approx(per_seed, abs=1e-12)
                assert got["mean"] == pytest.approx(np.mean(per_seed), abs=1e-12)
                assert got["std"] == pytest.approx(np.std(per_seed, ddof=1), abs=1e-12)
            a = np.stack([max_err("loss=l1", s)[m] for s in (1, 0)])
            b = np.stack([max_err("loss=soft_l1", s)[m] for s in (1, 0)])
            d = report["paired"]["loss=l1"][split][metric]
            assert d["diff"] == pytest.approx(
                np.mean([by_hand(a[i]) - by_hand(b[i]) for i in range(2)]), abs=1e-12)
            assert (d["num_pairs"], d["num_seeds"]) == (int(m.sum()), 2)
            if metric == "maa@10" and split == "all":
                lo, hi = _seed_bootstrap_by_hand(a, b, by_hand, 150)
                assert (d["lo"], d["hi"]) == (pytest.approx(lo, abs=1e-12),
                                              pytest.approx(hi, abs=1e-12))
    rank = report["cells"]["loss=l1"]["rank_corr"]
    assert rank["per_seed"] == pytest.approx(
        [np.mean(errors[f"loss=l1__seed{s}"]["rank_corr"]) for s in (1, 0)], abs=1e-12)
    text = sweep_report.report_markdown(report)
    assert "| `loss=l1` | 2 |" in text and " ± " in text
    # Runs on different pairs are refused: their paired differences would mean nothing.
    errors[runs[-1].name] = {**errors[runs[-1].name], "pair": pairs[::-1]}
    with pytest.raises(InputError, match="held-out pairs differ"):
        sweep_report.build_report(runs, errors, resamples=10)


def test_plan_gives_every_run_its_seed(tmp_path):
    runs, configs = sweep_plan.plan_sweep(str(TESTS.parents[1] / "configs" / "synthetic_cpu.py"),
                                     tmp_path, ["loss=soft_l1,l1"], [0, 1])
    assert [(r.cell, r.seed) for r in runs] == [("loss=soft_l1", 0), ("loss=soft_l1", 1),
                                                 ("loss=l1", 0), ("loss=l1", 1)]
    for run in runs:
        assert (configs[run.name].seed, configs[run.name].data.seed) == (run.seed, run.seed)
        cmd = sweep_plan.train_command("configs/synthetic_cpu.py", run, [])
        assert cmd[-2:] == [f"--config.seed={run.seed}", f"--config.data.seed={run.seed}"]


def test_sweep_uses_the_data_dir_it_is_given(tmp_path, monkeypatch):
    # The sweep used to generate its own copy under DIR/data/<key> and ignore the folder given.
    from fsnet_jax.training import data_setup

    roots = []
    monkeypatch.setattr(data_setup, "ensure_synthetic_data", lambda config, workdir: roots.append(
        data_setup.synthetic_data_root(config, workdir)))
    config = str(TESTS.parents[1] / "configs" / "synthetic_cpu.py")
    data_dir = tmp_path / "shared_data"
    flag = f"--config.data.synthetic.data_dir={data_dir}"
    runs, configs = sweep_plan.plan_sweep(config, tmp_path / "sweep", ["loss=soft_l1,l1"], [0, 1],
                                          [flag])
    sweep_run.prepare_data(tmp_path / "sweep", runs, configs)
    assert roots == [data_dir]
    for run in runs:
        assert (run.workdir / "data").resolve() == data_dir.resolve()

    roots.clear()
    runs, configs = sweep_plan.plan_sweep(config, tmp_path / "sweep2",
                                          ["data.synthetic.noise=1.0,2.0"], [0], [flag])
    with pytest.raises(InputError, match="data_dir=.*2 different synthetic data sets"):
        sweep_run.prepare_data(tmp_path / "sweep2", runs, configs)
    assert roots == []


@pytest.mark.starts_first
def test_sweep_resumes_skips_and_reports_paired_differences(tmp_path, capsys):
    train_pools = make_pools(tmp_path / "train", num_pairs=4, hypotheses=6, seed=0)
    val_pools = make_pools(tmp_path / "val", num_pairs=6, hypotheses=6, seed=1,
                           exact_first=False)
    # The report scores the test split, not the val pools that chose the best checkpoints.
    test_pools = make_pools(tmp_path / "test", num_pairs=5, hypotheses=6, seed=2,
                            exact_first=False)
    config = tmp_path / "tiny.py"
    config.write_text(textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(TESTS)!r})
        from test_trainer import train_config

        def get_config():
            return train_config({str(train_pools)!r}, total_steps=4, checkpoint_every=2,
                                eval_every=4, learning_rate=0.003,
                                **{{"data.val_pools": ({str(val_pools)!r},),
                                    "data.test_pools": ({str(test_pools)!r},)}})
    """))
    root = tmp_path / "sweep"
    # The override gives the soft_l1 run test_trainer's default training program (learning rate
    # 1e-3), which the suite's XLA cache then holds once for both files. One seed per cell:
    # the statistics over seeds are pinned above on made-up errors.
    argv = ["--config", str(config), "--workdir", str(root), "--sweep", "loss=soft_l1,l1",
            "--seeds", "3", "--resamples", "200", "--config.learning_rate=0.001"]
    runs, _ = sweep_plan.plan_sweep(str(config), root, ["loss=soft_l1,l1"], [3],
                               ["--config.learning_rate=0.001"])
    assert [(r.cell, r.seed) for r in runs] == [("loss=soft_l1", 3), ("loss=l1", 3)]
    # An interrupted run: the sweep's own train.py command, killed right after step 3 (its
    # newest checkpoint is step 2).
    killed = runs[1]
    cmd = sweep_plan.train_command(str(config), killed, ["--config.learning_rate=0.001"])
    # The XLA cache the sweep's runs will use (`run_all`: the caller's, here the suite's; else
    # the sweep's own), so that they reuse what this one compiles.
    env = dict(os.environ)
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(root / "xla_cache"))
    env.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
    # train.py run unchanged, with the trainer's after_step callback SIGKILLing it after step 3.
    python, script, *args = cmd
    proc = subprocess.run([python, "-c", _KILL_AFTER_STEP_3, script, *args], capture_output=True,
                          text=True, timeout=900, env=env)
    assert proc.returncode == -9, proc.stderr[-3000:]
    assert not (killed.workdir / "train_summary.json").exists()

    assert sweep_cli.main(argv) == 0
    for run in runs:
        summary = json.loads((run.workdir / "train_summary.json").read_text())
        assert summary["step"] == 4
        assert (run.workdir / "command.txt").is_file()
        run_config = json.loads((run.workdir / "config.json").read_text())
        assert (run_config["learning_rate"], run_config["loss"]) == (0.001, run.cell[5:])
        assert (run_config["seed"], run_config["data"]["seed"]) == (3, 3)
    log_text = {r.name: (r.workdir / "train.log").read_text() for r in runs}
    assert "from step 2" in log_text[killed.name]
    assert "from step 0" in log_text[runs[0].name]
    report = json.loads((root / "report.json").read_text())
    for name in ("report.md", "report.png"):
        assert (root / name).stat().st_size > 0

    # Rerun: every run is finished and skipped; the report is written again.
    sizes = {r.name: (r.workdir / "train.log").stat().st_size for r in runs}
    (root / "report.json").unlink()
    assert sweep_cli.main(argv) == 0
    assert sizes == {r.name: (r.workdir / "train.log").stat().st_size for r in runs}
    assert json.loads((root / "report.json").read_text()) == report
    assert sweep_cli.main(["--workdir", str(root), "--report", "--resamples", "200"]) == 0

    # The report against a hand computation on the cached per-pair errors.
    assert report["baseline"] == "loss=soft_l1" and list(report["paired"]) == ["loss=l1"]
    errs = {}
    for run in runs:
        with np.load(run.workdir / sweep_report.HELDOUT_NAME) as z:
            assert len(z["err_R"]) == 5
            assert all(Path(p).parent == test_pools.resolve() for p in z["pair"])
            errs[run.cell] = np.maximum(z["err_R"], z["err_t"])
    for split in ("0-25", "0-100", "all"):  # the tiny pools have 10 correspondences each
        for metric, by_hand in (("maa@10", _maa_by_hand), ("auc@10", _auc10_by_hand)):
            value = {c: by_hand(errs[c]) for c in ("loss=soft_l1", "loss=l1")}
            cell = report["cells"]["loss=l1"]["metrics"][split][metric]
            assert cell["per_seed"] == pytest.approx([value["loss=l1"]], abs=1e-12)
            assert cell["std"] is None  # one seed: no spread to report
            d = report["paired"]["loss=l1"][split][metric]
            assert d["diff"] == pytest.approx(value["loss=l1"] - value["loss=soft_l1"],
                                              abs=1e-12)
            assert d["lo"] <= d["hi"] and d["num_pairs"] == 5 and d["num_seeds"] == 1
    lo, hi = _seed_bootstrap_by_hand(errs["loss=l1"][None], errs["loss=soft_l1"][None],
                                     _maa_by_hand, 200)
    d = report["paired"]["loss=l1"]["all"]["maa@10"]
    assert (d["lo"], d["hi"]) == (pytest.approx(lo, abs=1e-12), pytest.approx(hi, abs=1e-12))
    assert report["paired"]["loss=l1"]["100-inf"]["maa@10"]["num_pairs"] == 0
    assert "loss=l1" in capsys.readouterr().out
