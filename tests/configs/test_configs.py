"""The configs: one paper config whose argument picks the variant, and the CPU config."""

import importlib.util
from pathlib import Path

import pytest

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _module(name):
    spec = importlib.util.spec_from_file_location(name, CONFIGS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("arg, train_pools", [
    ("indoor,fundamental", ("data/indoor/train/fundamental",)),
    ("outdoor,essential", ("data/outdoor/train/essential",)),
    ("indoor,fundamental_essential", ("data/indoor/train/fundamental",
                                      "data/indoor/train/essential")),
])
def test_paper_config_variants(arg, train_pools):
    c = _module("fsnet_paper").get_config(arg)
    assert tuple(c.data.train_pools) == train_pools
    assert tuple(c.data.val_pools) == tuple(p.replace("/train/", "/val/") for p in train_pools)
    # The paper's settings, whatever the variant.
    assert (c.batch_size, c.learning_rate, c.loss, c.total_steps) == (56, 1e-4, "soft_l1", 300_000)
    assert tuple(c.evals.validation.methods) == ("fsnet", "random", "oracle")


def test_paper_config_rejects_an_unknown_variant():
    with pytest.raises(ValueError, match="TASK,KIND"):
        _module("fsnet_paper").get_config("indoor,both")
    with pytest.raises(ValueError, match="TASK,KIND"):
        _module("fsnet_paper").get_config("kitchen,fundamental")


def test_synthetic_cpu_variants_are_valid_models_that_cover_their_lines():
    from fsnet_jax.config import official_model_config, validate_model_config

    module = _module("synthetic_cpu")
    for variant in (None, "ablation", "gpu", "smoke"):
        c = module.get_config(variant)
        validate_model_config(c.model)
        assert c.data.synthetic.enabled and c.model.resize == "area"
        # The ablation's cells differ by the pose loss alone: no term that ranks the outputs.
        assert dict(c.loss_terms) == {"dual_softmax_matching": 0.25,
                                      "pair_ranking": 0.0 if variant == "ablation" else 1.0,
                                      "epipolar_attention_matching": 1.0}
        # Samples at most 2 map pixels apart, so every point they span is within 1 map pixel
        # of one, spanning at least the official 1.375 map sides (88 of 64 map pixels): the
        # line coverage measured on rendered pairs is 100 % (BENCHMARKS.md).
        step = c.model.sample_spacing * c.model.image_size / 256 / 4
        side = c.model.image_size / 4
        assert step <= 2.0 and (c.model.num_samples - 1) * step >= 1.375 * side
    gpu, official = module.get_config("gpu").model, official_model_config()
    assert all(gpu[k] == official[k] for k in ("image_size", "block_dims", "d_model",
                                                "num_samples", "sample_spacing", "query_step"))
    assert module.get_config().data.synthetic.test_scenes > 0
    # The ablation reuses a recipe run's data folder: the same data settings, test split included.
    assert (module.get_config("ablation").data.synthetic.to_dict()
            == module.get_config().data.synthetic.to_dict())
    # ... and the learning rate and batch its cells were measured at, not the recipe's.
    ablation, recipe = module.get_config("ablation"), module.get_config()
    assert (ablation.learning_rate, ablation.batch_size) == (5e-4, 12)
    assert (recipe.learning_rate, recipe.batch_size) == (1e-3, 16)
    with pytest.raises(ValueError, match="unknown variant"):
        module.get_config("tpu")
