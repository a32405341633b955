"""The configs: one paper config whose argument picks the variant, and the CPU config."""

import importlib.util
from pathlib import Path

import pytest

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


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


def test_synthetic_cpu_config_loads():
    c = _module("synthetic_cpu").get_config()
    assert c.data.synthetic.enabled and c.batch_size == 16
