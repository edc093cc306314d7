"""config.yaml and its schema agree, and bad configs are refused with clear errors."""

from pathlib import Path

import pytest
import yaml

from forcelabel.config import ConfigError, default_config, load_config, validate_config

ROOT = Path(__file__).resolve().parents[1]


def test_config_yaml_equals_the_schema_defaults():
    """Every value of config.yaml is the schema's default: docs/method.md's numbers, once."""
    assert load_config(ROOT / "config.yaml") == default_config()
    raw = yaml.safe_load((ROOT / "config.yaml").read_text())
    assert raw == default_config()  # config.yaml spells out every key


def test_method_numbers(config):
    assert config["scene"]["timestep_s"] == 0.001
    assert config["scene"]["solimp"] == [0.7, 0.9, 0.006, 0.5, 2.0]
    assert config["scene"]["margin_m"] == 0.003
    assert config["scene"]["friction"] == [1.0, 0.5, 0.01]
    assert config["sweep"]["coarse"] == {"n": 25, "log_r_min": -3.0, "log_r_max": 3.0}
    assert config["sweep"]["fine"]["n"] == 20
    assert config["label"]["d_th_m"] == 0.05
    assert config["decompose"]["object"]["threshold"] == 0.05


@pytest.mark.parametrize(
    "bad, words",
    [
        ({"scene": {"timestep_s": -0.001}}, ["timestep_s", "-0.001"]),
        ({"scene": {"timestpe_s": 0.001}}, ["timestpe_s"]),
        ({"sweep": {"coarse": {"n": "many"}}}, ["many"]),
        # CoACD aborts below 5 ("prep resolution < 5, this is probably a bug")
        ({"decompose": {"object": {"preprocess_resolution": 4}}}, ["preprocess_resolution", "4 is less than the minimum of 5"]),
        ({"sanity": {"max_penetration_m": 0}}, ["max_penetration_m"]),
    ],
)
def test_bad_config_is_a_clear_error(bad, words):
    with pytest.raises(ConfigError) as err:
        validate_config(bad)
    for word in words:
        assert word in str(err.value)
