"""Synthetic data generated on first use (`data_setup.ensure_synthetic_data`): a finished folder is
reused only with the settings it was generated with (READY.json records them per split); one
written before settings were recorded is reused with a warning; a split the folder lacks is
generated on its own."""

from __future__ import annotations

import importlib.util
import json
import logging
from pathlib import Path

import pytest

from fsnet_jax.data.build_pools import BuildConfig
from fsnet_jax.errors import InputError
from fsnet_jax.training import data_setup

REPO = Path(__file__).resolve().parents[2]


def _tiny_config(data_dir: Path, train_scenes: int = 1, val_scenes: int = 0):
    """The `smoke` variant of configs/synthetic_cpu.py, shrunk to a few tiny scenes."""
    spec = importlib.util.spec_from_file_location("synthetic_cpu",
                                                  REPO / "configs" / "synthetic_cpu.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    c = module.get_config("smoke")
    s = c.data.synthetic
    s.data_dir = str(data_dir)
    s.train_scenes, s.val_scenes, s.test_scenes = train_scenes, val_scenes, 0
    s.pairs_per_scene, s.image_size, s.num_hypotheses, s.workers = 1, (96, 96), 16, 1
    c.progress = False
    return c


def _no_generation(monkeypatch):
    """Makes any scene rendering or pool building fail the test."""
    def fail(*args, **kwargs):
        raise AssertionError("data were generated again")
    monkeypatch.setattr(data_setup, "write_synthetic", fail)
    monkeypatch.setattr(data_setup, "build_pools", fail)


def _fake_generation(monkeypatch) -> list[tuple[str, object]]:
    """Records the scenes and pools asked for instead of generating them (fast tests of which
    splits are generated and with what)."""
    calls: list[tuple[str, object]] = []

    def write_synthetic(out, layout, num_scenes, pairs_per_scene, config, seed, **kwargs):
        calls.append(("scenes", (Path(out).name, num_scenes, pairs_per_scene, config, seed)))
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "synth_config.json").write_text("{}")

    def build_pools(records, out, build, **kwargs):
        calls.append(("pools", (Path(out).name, build)))
        return {"total": 0, "done": 0, "kinds": list(build.kinds)}

    monkeypatch.setattr(data_setup, "write_synthetic", write_synthetic)
    monkeypatch.setattr(data_setup, "read_pairs_file", lambda *args: [])
    monkeypatch.setattr(data_setup, "build_pools", build_pools)
    return calls


@pytest.fixture(scope="module")
def generated(tmp_path_factory) -> Path:
    """A folder generated for real by `_tiny_config` (one training scene, one pair)."""
    data_dir = tmp_path_factory.mktemp("synthetic") / "data"
    data_setup.ensure_synthetic_data(_tiny_config(data_dir), data_dir.parent / "run")
    return data_dir


def test_generation_records_each_splits_settings_next_to_its_statistics(generated):
    ready = json.loads((generated / "READY.json").read_text())
    assert list(ready) == ["train"]
    train = ready["train"]
    assert train["total"] == 1 and train["kinds"] == ["essential"]  # the statistics stay
    assert train["settings"] == data_setup.synthetic_split_settings(
        _tiny_config(generated), "train")
    assert train["settings"]["train_scenes"] == 1 and train["settings"]["image_size"] == [96, 96]
    synth = json.loads((generated / "train_raw" / "synth_config.json").read_text())
    assert synth["num_scenes"] == 1 and synth["config"]["image_size"] == [96, 96]


def test_same_settings_reuse_the_folder_without_generating(generated, tmp_path, monkeypatch):
    _no_generation(monkeypatch)
    before = (generated / "READY.json").read_text()
    config = _tiny_config(generated)
    data_setup.ensure_synthetic_data(config, tmp_path)
    assert config.data.train_pools == (str(generated / "train_pools" / "essential"),)
    assert (generated / "READY.json").read_text() == before


def test_another_scene_count_is_refused_naming_the_key_and_the_folder(generated, tmp_path,
                                                                     monkeypatch):
    _no_generation(monkeypatch)
    config = _tiny_config(generated, train_scenes=3)
    with pytest.raises(InputError) as err:
        data_setup.ensure_synthetic_data(config, tmp_path)
    message = str(err.value)
    assert str(generated) in message
    assert "config.data.synthetic.train_scenes: folder 1, config 3" in message
    assert "--config.data.synthetic.data_dir=" in message  # a new folder
    assert "--config.data.synthetic.train_scenes=1" in message  # or the folder's settings


def test_another_synthesis_setting_is_refused_naming_the_key_and_the_folder(generated, tmp_path,
                                                                           monkeypatch):
    _no_generation(monkeypatch)
    config = _tiny_config(generated)
    config.data.synthetic.overlap_range = (0.3, 0.6)
    config.data.synthetic.noise = 0.0
    with pytest.raises(InputError) as err:
        data_setup.ensure_synthetic_data(config, tmp_path)
    message = str(err.value)
    assert str(generated) in message
    assert "config.data.synthetic.overlap_range: folder (0.1, 0.6), config (0.3, 0.6)" in message
    assert "config.data.synthetic.noise: folder 2.0, config 0.0" in message
    assert "--config.data.synthetic.overlap_range='(0.1, 0.6)'" in message
    assert "train_scenes" not in message  # only what differs


def test_a_pool_setting_that_differs_is_refused(generated, tmp_path, monkeypatch):
    _no_generation(monkeypatch)
    config = _tiny_config(generated)
    config.data.synthetic.num_hypotheses = 32
    with pytest.raises(InputError, match=r"num_hypotheses: folder 16, config 32"):
        data_setup.ensure_synthetic_data(config, tmp_path)


def test_a_folder_without_recorded_settings_is_reused_with_one_warning(generated, tmp_path,
                                                                       monkeypatch, caplog):
    _no_generation(monkeypatch)
    old = tmp_path / "old_data"
    old.mkdir()
    ready = json.loads((generated / "READY.json").read_text())
    ready["train"].pop("settings")
    ready["val"] = dict(ready["train"])
    (old / "READY.json").write_text(json.dumps(ready))
    # Even with other settings: an old folder cannot be checked, only warned about.
    config = _tiny_config(old, train_scenes=5, val_scenes=2)
    with caplog.at_level(logging.WARNING, logger="fsnet_jax"):
        data_setup.ensure_synthetic_data(config, tmp_path)
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1
    assert str(old) in warnings[0].getMessage()
    assert "cannot be checked" in warnings[0].getMessage()
    assert config.data.val_pools == (str(old / "val_pools" / "essential"),)


def test_a_missing_split_is_generated_on_its_own_after_the_check(tmp_path, monkeypatch):
    calls = _fake_generation(monkeypatch)
    data_dir = tmp_path / "data"
    data_setup.ensure_synthetic_data(_tiny_config(data_dir), tmp_path)
    assert [kind for kind, _ in calls] == ["scenes", "pools"]
    calls.clear()
    data_setup.ensure_synthetic_data(_tiny_config(data_dir, val_scenes=2), tmp_path)
    (_, (raw, scenes, pairs, synth, seed)), (_, (pools, build)) = calls
    assert (raw, scenes, pairs, seed, pools) == ("val_raw", 2, 1, 10_000, "val_pools")
    assert synth.image_size == (96, 96) and not build.add_ground_truth
    assert build.inlier_fraction == 0.0 and build.num == 16
    ready = json.loads((data_dir / "READY.json").read_text())
    assert ready["val"]["settings"]["val_scenes"] == 2
    # A missing split does not get past a finished one with other settings.
    calls.clear()
    config = _tiny_config(data_dir, val_scenes=2)
    config.data.synthetic.test_scenes = 1
    config.data.synthetic.seed = 7
    with pytest.raises(InputError, match=r"seed: folder 0, config 7"):
        data_setup.ensure_synthetic_data(config, tmp_path)
    assert calls == []


def test_interrupted_scenes_of_other_settings_are_refused(tmp_path, monkeypatch):
    _fake_generation(monkeypatch)
    data_dir = tmp_path / "data"
    raw = data_dir / "train_raw"
    raw.mkdir(parents=True)
    (raw / "synth_config.json").write_text(json.dumps(
        {"seed": 0, "num_scenes": 4, "pairs_per_scene": 1, "config": {}}))
    with pytest.raises(InputError, match=r"train_raw: scenes of an interrupted generation"
                                         r" with other settings \(num_scenes, image_size"):
        data_setup.ensure_synthetic_data(_tiny_config(data_dir), tmp_path)
    assert not (data_dir / "READY.json").exists()


def test_depth_matches_below_reaches_the_training_pools_only(tmp_path, monkeypatch):
    calls = _fake_generation(monkeypatch)
    data_dir = tmp_path / "data"
    config = _tiny_config(data_dir, val_scenes=1)
    config.data.synthetic.test_scenes = 1
    config.data.synthetic.depth_matches_below = 10
    config.data.synthetic.depth_matches_num = 40
    config.data.synthetic.depth_matches_noise_px = 0.5
    config.data.synthetic.depth_matches_outlier_share = 0.2
    data_setup.ensure_synthetic_data(config, tmp_path)
    builds = dict(args for kind, args in calls if kind == "pools")
    train = builds["train_pools"]
    assert (train.depth_matches_below, train.depth_matches_num, train.depth_matches_noise_px,
            train.depth_matches_outlier_share) == (10, 40, 0.5, 0.2)
    assert builds["val_pools"].depth_matches_below == 0
    assert builds["test_pools"].depth_matches_below == 0
    assert builds["test_pools"].depth_matches_num == BuildConfig().depth_matches_num
    settings = json.loads((data_dir / "READY.json").read_text())
    assert settings["train"]["settings"]["depth_matches_below"] == 10
    assert settings["train"]["settings"]["depth_matches_num"] == 40
    assert settings["train"]["settings"]["depth_matches_outlier_share"] == 0.2
    assert settings["val"]["settings"]["depth_matches_below"] == 0
    # Another outlier share is other data: the folder is refused, its value named.
    config.data.synthetic.depth_matches_outlier_share = 0.4
    with pytest.raises(InputError, match="depth_matches_outlier_share: folder 0.2, config 0.4"):
        data_setup.ensure_synthetic_data(config, tmp_path)


def test_a_folder_recorded_before_depth_matches_below_is_reused_only_for_0(generated, tmp_path,
                                                                          monkeypatch):
    """Folders recorded without the key were built without the fallback."""
    _no_generation(monkeypatch)
    old = tmp_path / "old_data"
    old.mkdir()
    ready = json.loads((generated / "READY.json").read_text())
    for key in ("depth_matches_below", "depth_matches_num", "depth_matches_noise_px",
                "depth_matches_outlier_share"):
        ready["train"]["settings"].pop(key)
    (old / "READY.json").write_text(json.dumps(ready))
    config = _tiny_config(old)
    config.data.synthetic.depth_matches_below = 0
    data_setup.ensure_synthetic_data(config, tmp_path)
    assert config.data.train_pools == (str(old / "train_pools" / "essential"),)
    config.data.synthetic.depth_matches_below = 5
    with pytest.raises(InputError) as err:
        data_setup.ensure_synthetic_data(config, tmp_path)
    assert "config.data.synthetic.depth_matches_below: folder 0, config 5" in str(err.value)
    assert "--config.data.synthetic.depth_matches_below=0" in str(err.value)


def test_a_bad_depth_matches_setting_fails_before_any_rendering(tmp_path, monkeypatch):
    calls = _fake_generation(monkeypatch)
    config = _tiny_config(tmp_path / "data")
    config.data.synthetic.depth_matches_outlier_share = 1.0
    with pytest.raises(InputError, match=r"depth_matches_outlier_share: expected a share in "
                                         r"\[0, 1\), got 1.0"):
        data_setup.ensure_synthetic_data(config, tmp_path)
    assert calls == []
