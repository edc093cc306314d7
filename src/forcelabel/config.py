"""The configuration: ``config.yaml`` validated once, at the edge, into read-only settings.

The schema (``forcelabel/schemas/config.schema.yaml``, also reachable as
``workflow/schemas/``) is the one list of keys, with their types, ranges, defaults
and meanings. :func:`load_settings` checks a config against it (a bad key or value is
one line naming it, :class:`ConfigError`), fills in every default, and returns
:class:`Settings`: one read-only attribute per section, each section an instance of a
class made from the schema (``SceneSettings``, ``DecomposeObjectSettings``, ...: one
attribute per key, compared by value, picklable), so that stages read
``settings.scene.timestep_s`` and nothing can change it under them. Lists are tuples;
the one free-keyed mapping (``metrics.published_sd_cm``) is read-only. A section whose
name is a Python keyword is reached with a trailing underscore: ``settings.import_``.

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


#: PyYAML's C loader where it was built with libyaml (the same documents, ten times
#: faster: the schema is read by every command as it starts), else its Python one.
YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def read_yaml(text: str) -> Any:
    """A YAML document's data (safe: plain types only)."""
    return yaml.load(text, Loader=YAML_LOADER)


@functools.lru_cache(maxsize=1)
def _schema() -> dict[str, Any]:
    return read_yaml(CONFIG_SCHEMA.read_text())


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


def _freeze(value: Any, node: dict[str, Any], section: type | None = None) -> Any:
    """A validated value as the settings hold it: a section as its class (``section``),
    lists as tuples, free-keyed mappings read-only."""
    if section is not None:
        return section._from_dict(value)
    node = _resolve(node)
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
    if isinstance(value, _Section):
        return value.as_dict()
    if isinstance(value, Mapping):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [_thaw(v) for v in value]
    return value


class _Section:
    """A section of the settings: one read-only attribute per config key (the schema's
    ``properties``), compared and hashed by value."""

    __slots__ = ()
    #: (config key, attribute, schema node, the class of a sub-section or None)
    _keys: tuple[tuple[str, str, dict[str, Any], type | None], ...] = ()

    def __init__(self, **values: Any):
        for _, attr, _, _ in self._keys:
            object.__setattr__(self, attr, values[attr])

    @classmethod
    def _from_dict(cls, values: Mapping[str, Any]) -> "_Section":
        return cls(**{attr: _freeze(values[key], node, sub) for key, attr, node, sub in cls._keys})

    def as_dict(self) -> dict[str, Any]:
        """The section as plain data (dicts, lists), keyed as in the config file."""
        return {key: _thaw(getattr(self, attr)) for key, attr, _, _ in self._keys}

    def _values(self) -> tuple:
        return tuple(getattr(self, attr) for _, attr, _, _ in self._keys)

    def __setattr__(self, name: str, value: Any) -> None:
        raise dataclasses.FrozenInstanceError(f"settings are read-only: use settings.updated({{...}}) for {name}")

    __delattr__ = __setattr__

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and other._values() == self._values()

    def __hash__(self) -> int:
        return hash(self._values())

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{a}={getattr(self, a)!r}' for _, a, _, _ in self._keys)})"

    def __reduce__(self):
        return (_section_of, (type(self), {attr: getattr(self, attr) for _, attr, _, _ in self._keys}))


def _section_of(cls: type, values: dict[str, Any]) -> _Section:
    """A section of class ``cls`` from its attributes' values (what pickle calls)."""
    return cls(**values)


def _class_name(path: tuple[str, ...]) -> str:
    """``("decompose", "object")`` -> ``DecomposeObjectSettings``; the root: ``RootSettings``."""
    words = [w for key in path for w in key.split("_")] or ["root"]
    return "".join(w[:1].upper() + w[1:] for w in words) + "Settings"


def _make_classes(node: dict[str, Any], path: tuple[str, ...], out: dict[str, type]) -> type:
    """The class of the schema object ``node`` at ``path`` (and, into ``out``, those of
    every object below it), its docstring each key's description."""
    node = _resolve(node)
    keys, lines = [], []
    for key, sub in node["properties"].items():
        sub = _resolve(sub)
        section = _make_classes(sub, (*path, key), out) if "properties" in sub else None
        keys.append((key, attribute(key), sub, section))
        text = " ".join(str(sub.get("description", "")).split())
        lines.append(f"    {attribute(key)}: {text}" if text else f"    {attribute(key)}")
    doc = " ".join(str(node.get("description", "")).split())
    name = _class_name(path)
    cls = type(name, (_Section,), {
        "__slots__": tuple(attr for _, attr, _, _ in keys),
        "__module__": __name__,
        "__qualname__": name,
        "__doc__": "\n".join(([doc, ""] if doc else []) + ["Fields (config keys):"] + lines),
        "_keys": tuple(keys),
    })
    out[name] = cls
    return cls


@functools.lru_cache(maxsize=1)
def _section_classes() -> dict[str, type]:
    """Every settings class by name (``SceneSettings``, ``DecomposeObjectSettings``, ...,
    and ``RootSettings``, what :class:`Settings` holds), made from the schema: the types
    stages annotate their sections with, and what pickle finds them by."""
    out: dict[str, type] = {}
    _make_classes(_schema(), (), out)
    return out


def _root_class() -> type:
    return _section_classes()["RootSettings"]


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
        raw = read_yaml(Path(path).read_text()) or {}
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


#: the settings classes, importable by name (``from forcelabel.config import SceneSettings``)
globals().update(_section_classes())
