"""config.yaml and its schema agree, and bad configs are refused with clear errors."""

from pathlib import Path

import pytest
import yaml

from forcelabel.config import ConfigError, FrozenMap, Settings, default_settings, load_settings

ROOT = Path(__file__).resolve().parents[1]


def test_config_yaml_equals_the_schema_defaults():
    """Every value of config.yaml is the schema's default: docs/method.md's numbers, once."""
    assert load_settings(ROOT / "config.yaml") == default_settings()
    raw = yaml.safe_load((ROOT / "config.yaml").read_text())
    assert raw == default_settings().as_dict()  # config.yaml spells out every key


def test_method_numbers(config):
    assert config.scene.timestep_s == 0.001
    assert config.scene.solimp == (0.7, 0.9, 0.006, 0.5, 2.0)
    assert config.scene.margin_m == 0.003
    assert config.scene.friction == (1.0, 0.5, 0.01)
    assert config.sweep.coarse.as_dict() == {"n": 25, "log_r_min": -3.0, "log_r_max": 3.0}
    assert config.sweep.fine.n == 20
    assert config.label.d_th_m == 0.05
    assert config.decompose.object.threshold == 0.05


@pytest.mark.parametrize(
    "bad, words",
    [
        ({"scene": {"timestep_s": -0.001}}, ["timestep_s", "-0.001"]),
        ({"scene": {"timestpe_s": 0.001}}, ["timestpe_s"]),
        ({"sweep": {"coarse": {"n": "many"}}}, ["many"]),
        # CoACD aborts below 5 ("prep resolution < 5, this is probably a bug")
        ({"decompose": {"object": {"preprocess_resolution": 4}}},
         ["preprocess_resolution", "4 is less than the minimum of 5"]),
        ({"sanity": {"max_penetration_m": 0}}, ["max_penetration_m"]),
    ],
)
def test_bad_config_is_a_clear_error(bad, words):
    with pytest.raises(ConfigError) as err:
        load_settings(bad)
    for word in words:
        assert word in str(err.value)


def test_settings_are_read_only_and_a_change_is_a_validated_copy(config):
    with pytest.raises(AttributeError):
        config.scene.timestep_s = 0.002
    with pytest.raises(AttributeError):
        config.scene = None
    with pytest.raises(TypeError):
        config.metrics.published_sd_cm["ours"] = (0.0, 0.0)
    assert isinstance(config.metrics.published_sd_cm, FrozenMap)
    shorter = config.updated({"scene": {"duration_s": 0.3}})
    assert shorter.scene.duration_s == 0.3 and config.scene.duration_s == 1.0
    assert shorter.scene.timestep_s == config.scene.timestep_s  # the rest kept
    with pytest.raises(ConfigError, match="duration_s"):
        config.updated({"scene": {"duration_s": -1.0}})


def test_a_partial_config_is_completed_by_the_schemas_defaults():
    partial = load_settings({"sweep": {"coarse": {"n": 5}}})
    assert partial.sweep.coarse.n == 5 and partial.sweep.coarse.log_r_max == 3.0
    assert partial.sweep.fine.as_dict() == default_settings().sweep.fine.as_dict()
    assert partial.import_.grab.frame_stride == 10  # a keyword section: a trailing underscore


def test_settings_as_plain_data_are_the_config_files_values(config):
    """as_dict / as_json give the config's own values (numbers as written, lists):
    what rules pass on and shards record, so their bytes do not depend on the type."""
    raw = yaml.safe_load((ROOT / "config.yaml").read_text())
    assert config.as_dict("scene", "sweep") == {"scene": raw["scene"], "sweep": raw["sweep"]}
    assert load_settings(config.as_dict()) == config
    assert config.as_json("label") == '{"label": {"d_th_m": 0.05, "weight_scale_m": 0.05}}'


def test_settings_pickle_for_worker_processes(config):
    import pickle

    again = pickle.loads(pickle.dumps(config.updated({"scene": {"duration_s": 0.3}})))
    assert isinstance(again, Settings) and again.scene.duration_s == 0.3
    assert pickle.loads(pickle.dumps(config.metrics)) == config.metrics


def test_a_config_file_is_read_once_with_one_line_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("scene: {timestpe_s: 0.001}\n")
    with pytest.raises(ConfigError,
                       match=r"bad.yaml: unknown key scene.timestpe_s \(did you mean scene.timestep_s\?\)"):
        load_settings(bad)
    with pytest.raises(ConfigError, match="cannot read the config"):
        load_settings(tmp_path / "missing.yaml")
