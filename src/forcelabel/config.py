"""The configuration: ``config.yaml`` validated against the package's JSON schema.

The schema (``forcelabel/schemas/config.schema.yaml``, also reachable as
``workflow/schemas/``) holds every default, so :func:`load_config` of an empty or
partial file gives the complete configuration, exactly as the Snakefile sees it.
"""

from __future__ import annotations

import copy
import functools
from importlib.resources import files
from pathlib import Path
from typing import Any

import yaml

SCHEMA_DIR = Path(str(files("forcelabel") / "schemas"))
CONFIG_SCHEMA = SCHEMA_DIR / "config.schema.yaml"
MANIFEST_SCHEMA = SCHEMA_DIR / "manifest.schema.yaml"


class ConfigError(ValueError):
    """A configuration that does not satisfy the schema."""


def validate_config(config: dict[str, Any]) -> dict[str, Any]:
    """Validate ``config`` against the schema, fill in defaults, return it (a copy)."""
    from snakemake.exceptions import WorkflowError
    from snakemake.utils import validate

    config = copy.deepcopy(config) if config else {}
    try:
        validate(config, str(CONFIG_SCHEMA), set_default=True)
    except WorkflowError as err:
        raise ConfigError(str(err)) from None
    return config


def load_config(path: str | Path | None = None) -> dict[str, Any]:
    """Read a YAML config file (or nothing: all defaults) and validate it."""
    raw: dict[str, Any] = {}
    if path is not None:
        with open(path) as fh:
            raw = yaml.safe_load(fh) or {}
        if not isinstance(raw, dict):
            raise ConfigError(f"{path}: the config must be a mapping of keys to values")
    return validate_config(raw)


def default_config() -> dict[str, Any]:
    """The complete default configuration: the method's values (docs/method.md)."""
    return validate_config({})


@functools.lru_cache(maxsize=1)
def _defaults() -> dict[str, Any]:
    return default_config()


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in (over or {}).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def section_settings(config: dict | None, section: str) -> dict[str, Any]:
    """``config[section]`` over the schema's defaults for that section (a copy), for a
    config that may be partial (a test's, a rule's ``--config-json`` of a few sections)."""
    return _merge(_defaults().get(section, {}), (config or {}).get(section, {}) or {})
