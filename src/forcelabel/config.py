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


@functools.lru_cache(maxsize=1)
def _schema() -> dict[str, Any]:
    return yaml.safe_load(CONFIG_SCHEMA.read_text())


def unknown_keys(config: dict[str, Any], schema: dict[str, Any] | None = None, prefix: str = "") -> list[str]:
    """Every key of ``config`` (dotted, as ``scene.timestpe_s``) that the schema does
    not know, each with the nearest valid key of its section (difflib), as one line."""
    import difflib

    schema = _schema() if schema is None else schema
    known = schema.get("properties", {})
    out = []
    for key, value in config.items():
        if key not in known:
            if schema.get("additionalProperties", True) is False:
                near = difflib.get_close_matches(str(key), list(known), n=1, cutoff=0.6)
                hint = f" (did you mean {prefix}{near[0]}?)" if near else f" (valid keys here: {', '.join(known)})"
                out.append(f"unknown key {prefix}{key}{hint}")
        elif isinstance(value, dict) and known[key].get("type") == "object":
            out += unknown_keys(value, known[key], f"{prefix}{key}.")
    return out


def config_problem(config: dict[str, Any]) -> str | None:
    """The first problem of ``config`` as one short line naming the key (an unknown key
    with the nearest valid one, or a value the schema refuses), or None."""
    import jsonschema

    unknown = unknown_keys(config)
    if unknown:
        return "; ".join(unknown)
    error = jsonschema.exceptions.best_match(jsonschema.Draft202012Validator(_schema()).iter_errors(config))
    if error is None:
        return None
    where = ".".join(str(p) for p in error.absolute_path) or "the config"
    return f"{where}: {error.message}"


def validate_config(config: dict[str, Any]) -> dict[str, Any]:
    """Validate ``config`` against the schema, fill in defaults, return it (a copy).
    A bad config raises :class:`ConfigError` with one line naming the key."""
    from snakemake.exceptions import WorkflowError
    from snakemake.utils import validate

    config = copy.deepcopy(config) if config else {}
    problem = config_problem(config)
    if problem is not None:
        raise ConfigError(problem)
    try:
        validate(config, str(CONFIG_SCHEMA), set_default=True)
    except WorkflowError as err:  # not expected after config_problem: say it in full
        raise ConfigError(str(err)) from None
    return config


def load_config(path: str | Path | None = None) -> dict[str, Any]:
    """Read a YAML config file (or nothing: all defaults) and validate it."""
    raw: dict[str, Any] = {}
    if path is not None:
        try:
            with open(path) as fh:
                raw = yaml.safe_load(fh) or {}
        except OSError as err:
            raise ConfigError(f"{path}: cannot read the config ({err.strerror})") from None
        except yaml.YAMLError as err:
            raise ConfigError(f"{path}: not YAML ({str(err).splitlines()[0]})") from None
        if not isinstance(raw, dict):
            raise ConfigError(f"{path}: the config must be a mapping of keys to values")
        try:
            return validate_config(raw)
        except ConfigError as err:
            raise ConfigError(f"{path}: {err}") from None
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
