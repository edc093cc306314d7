"""The configuration: ``config.yaml`` validated once, at the edge, into read-only settings.

The schema (``forcelabel/schemas/config.schema.yaml``, also reachable as
``workflow/schemas/``) is the one list of keys, with their types, ranges, defaults
and meanings. :func:`load_settings` checks a config against it (a bad key or value is
one line naming it, :class:`ConfigError`), fills in every default, and returns
:class:`Settings`: a frozen dataclass with one field per section, each section a
frozen dataclass made from the schema, so that stages read ``settings.scene.timestep_s``
and nothing can change it under them. Lists are tuples; the one free-keyed mapping
(``metrics.published_sd_cm``) is read-only. A section whose name is a Python keyword is
reached with a trailing underscore: ``settings.import_.grab``.

A process validates once: the Snakefile when the workflow is parsed, each
``forcelabel`` command when it starts (a rule passes its sections as JSON,
:meth:`Settings.as_json`). Everything after that passes the settings on.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import keyword
from importlib.resources import files
from pathlib import Path
from typing import Any, Mapping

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


@functools.lru_cache(maxsize=1)
def _filling_validator():
    """A validator of the schema that also fills in every default it passes (the
    jsonschema FAQ's recipe, as Snakemake's ``validate(set_default=True)`` does), each
    default a copy of the schema's."""
    import jsonschema

    base = jsonschema.Draft202012Validator
    check_properties = base.VALIDATORS["properties"]

    def properties(validator, props, instance, schema):
        if isinstance(instance, dict):
            for key, sub in props.items():
                if "default" in sub:
                    instance.setdefault(key, copy.deepcopy(sub["default"]))
        yield from check_properties(validator, props, instance, schema)

    return jsonschema.validators.extend(base, {"properties": properties})(_schema())


def _validated(config: Mapping[str, Any]) -> dict[str, Any]:
    """``config`` (a copy) checked against the schema, every default filled in. A bad
    config raises :class:`ConfigError` with one line naming the key."""
    config = copy.deepcopy(dict(config)) if config else {}
    problem = config_problem(config)
    if problem is not None:
        raise ConfigError(problem)
    error = next(_filling_validator().iter_errors(config), None)
    if error is not None:  # not expected after config_problem: say it in full
        raise ConfigError(str(error))
    return config


# ------------------------------------------------------------------ the settings classes


def _resolve(node: dict[str, Any]) -> dict[str, Any]:
    """A schema node with its ``$ref`` (to ``#/definitions/...``) merged in."""
    while "$ref" in node:
        ref = _schema()["definitions"][node["$ref"].rsplit("/", 1)[-1]]
        node = {**ref, **{k: v for k, v in node.items() if k != "$ref"}}
    return node


def attribute(key: str) -> str:
    """The attribute name of config key ``key``: itself, or with a trailing underscore
    where it is a Python keyword (``import`` -> ``import_``)."""
    return key + "_" if keyword.iskeyword(key) else key


class FrozenMap(dict):
    """A read-only mapping (a free-keyed setting such as ``metrics.published_sd_cm``)."""

    def _refuse(self, *args, **kwargs):
        raise TypeError("settings are read-only: use settings.updated({...})")

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = __ior__ = _refuse

    def __reduce__(self):
        return (FrozenMap, (dict(self),))

    def __hash__(self) -> int:
        return hash(tuple(sorted(self.items())))


def _freeze(value: Any, node: dict[str, Any]) -> Any:
    """A validated value as the settings hold it: sections as their classes, lists as
    tuples, free-keyed mappings read-only."""
    node = _resolve(node)
    if "properties" in node:
        return _section_class(json.dumps(node, sort_keys=True))._from_dict(value)
    if isinstance(value, dict):
        items = node.get("additionalProperties", {})
        items = items if isinstance(items, dict) else {}
        return FrozenMap({k: _freeze(v, items) for k, v in value.items()})
    if isinstance(value, list):
        items = node.get("items", {})
        return tuple(_freeze(v, items if isinstance(items, dict) else {}) for v in value)
    return value


def _thaw(value: Any) -> Any:
    """The plain (JSON) form of a settings value: dicts and lists."""
    if dataclasses.is_dataclass(value):
        return value.as_dict()
    if isinstance(value, Mapping):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [_thaw(v) for v in value]
    return value


class _Section:
    """What every settings class has: its keys' plain values, and a read by key."""

    _keys: tuple[tuple[str, str, dict[str, Any]], ...] = ()  # (key, attribute, schema node)

    @classmethod
    def _from_dict(cls, values: Mapping[str, Any]):
        return cls(**{attr: _freeze(values[key], node) for key, attr, node in cls._keys})

    def as_dict(self) -> dict[str, Any]:
        """The section as plain data (dicts, lists), keyed as in the config file."""
        return {key: _thaw(getattr(self, attr)) for key, attr, _ in self._keys}


def _class_name(node: dict[str, Any]) -> str:
    title = node.get("title") or "Root"
    return "".join(part[:1].upper() + part[1:] for part in str(title).replace("-", "_").split("_")) + "Settings"


@functools.lru_cache(maxsize=None)
def _section_class(node_json: str) -> type:
    """The frozen dataclass of a schema object node (its JSON: a cache key)."""
    node = json.loads(node_json)
    keys, fields = [], []
    for key, sub in node["properties"].items():
        attr = attribute(key)
        keys.append((key, attr, sub))
        fields.append((attr, Any, dataclasses.field(metadata={"key": key, "description": _resolve(sub).get("description", "")})))
    doc = (node.get("description") or "").strip()
    lines = [doc, "", "Fields (config keys):"] if doc else ["Fields (config keys):"]
    for key, attr, sub in keys:
        text = " ".join(str(_resolve(sub).get("description", "")).split())
        lines.append(f"    {attr}: {text}" if text else f"    {attr}")
    cls = dataclasses.make_dataclass(
        _class_name(node), fields, bases=(_Section,), frozen=True, namespace={"_keys": tuple(keys)}
    )
    cls.__doc__ = "\n".join(lines)
    cls.__module__ = __name__
    return cls


def _titled(node: dict[str, Any], name: str) -> dict[str, Any]:
    """The schema with a class name (``title``) on every object node: its path."""
    node = _resolve(node)
    if "properties" not in node:
        return node
    return {**node, "title": node.get("title", name),
            "properties": {k: _titled(v, f"{name}_{k}" if name else k) for k, v in node["properties"].items()}}


@functools.lru_cache(maxsize=1)
def _root_node() -> dict[str, Any]:
    root = _titled(_schema(), "")
    root["title"] = ""
    return root


def _root_class() -> type:
    return _section_class(json.dumps(_root_node(), sort_keys=True))


# ------------------------------------------------------------------ the settings


class Settings:
    """The validated configuration, read-only: ``settings.<section>.<key>``.

    Made by :func:`load_settings`; :meth:`updated` gives a changed copy (validated
    again), :meth:`as_dict` and :meth:`as_json` the plain form a rule passes on.
    """

    __slots__ = ("_root",)

    def __init__(self, validated: Mapping[str, Any]):
        object.__setattr__(self, "_root", _root_class()._from_dict(validated))

    def __getattr__(self, name: str) -> Any:
        return getattr(object.__getattribute__(self, "_root"), name)

    def __setattr__(self, name: str, value: Any) -> None:
        raise dataclasses.FrozenInstanceError(f"settings are read-only: use settings.updated({{...}}) for {name}")

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Settings) and self._root == other._root

    def __repr__(self) -> str:
        return f"Settings({self.as_dict()!r})"

    def __reduce__(self):  # pickled as its plain data (a worker process gets a copy)
        return (Settings, (self.as_dict(),))

    def as_dict(self, *sections: str) -> dict[str, Any]:
        """The settings (or only ``sections``) as plain data, keyed as in the config file."""
        full = self._root.as_dict()
        return {s: full[s] for s in sections} if sections else full

    def as_json(self, *sections: str) -> str:
        """:meth:`as_dict` as sorted JSON: what a rule passes a stage command
        (``--config-json``), and what a change of reruns."""
        return json.dumps(self.as_dict(*sections), sort_keys=True)

    def updated(self, changes: Mapping[str, Any]) -> "Settings":
        """A copy with ``changes`` (a nested mapping of keys to new values, as in a
        config file) applied and validated."""
        return load_settings(_merge(self.as_dict(), changes))


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(dict(base))
    for key, value in (over or {}).items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(_thaw(value))
    return out


def read_config_file(path: str | Path) -> dict[str, Any]:
    """A YAML config file's mapping, as written (not validated); one-line errors."""
    try:
        with open(path) as fh:
            raw = yaml.safe_load(fh) or {}
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the config ({err.strerror})") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not YAML ({str(err).splitlines()[0]})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: the config must be a mapping of keys to values")
    return raw


def load_settings(source: "str | Path | Mapping[str, Any] | Settings | None" = None) -> Settings:
    """The settings of ``source``: a YAML config file, a (partial) mapping of sections,
    :class:`Settings` (returned as it is) or None (the method's values, docs/method.md).
    What a partial config leaves out is the schema's default. A bad file, key or value
    raises :class:`ConfigError` with one line naming it."""
    if isinstance(source, Settings):
        return source
    if source is None:
        return default_settings()
    if isinstance(source, (str, Path)):
        try:
            return Settings(_validated(read_config_file(source)))
        except ConfigError as err:
            if str(err).startswith(f"{source}:"):
                raise
            raise ConfigError(f"{source}: {err}") from None
    return Settings(_validated(_thaw(source)))


@functools.lru_cache(maxsize=1)
def default_settings() -> Settings:
    """The complete default configuration: the method's values (docs/method.md)."""
    return Settings(_validated({}))


def _section_classes() -> dict[str, type]:
    """Every settings class by name (``SceneSettings``, ``DecomposeObjectSettings``, ...,
    and ``RootSettings``, what :class:`Settings` holds), made from the schema: the types
    stages annotate their sections with, and what pickle finds them by."""
    out: dict[str, type] = {}

    def walk(cls: type) -> None:
        out[cls.__name__] = cls
        for _, _, node in cls._keys:
            node = _resolve(node)
            if "properties" in node:
                walk(_section_class(json.dumps(node, sort_keys=True)))

    walk(_root_class())
    return out


globals().update(_section_classes())
