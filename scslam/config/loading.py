"""Reading settings: YAML files and ``--set`` overrides onto a :class:`Config`, type coercion,
path resolution and the sections' range checks, with errors that name the key and its source."""

from __future__ import annotations

import copy
import dataclasses
import os
import re
import types
import typing
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Union

import yaml

from scslam.config.moved import RESOLVED_HEADER, moved_key_note, upgrade_resolved
from scslam.config.sections import SHIPPED_WEIGHTS, Config
from scslam.errors import ConfigError, ScslamError


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (list, tuple):
        args = [a for a in typing.get_args(tp) if a is not Ellipsis] or [Any]
        if origin is tuple and Ellipsis not in typing.get_args(tp) and len(args) > 1:
            return f"list of {len(args)} {_type_name(args[0])}"
        return f"list of {_type_name(args[0])}"
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Return ``value`` checked against the annotation ``tp``; raise ConfigError naming ``where``."""
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        for arg in typing.get_args(tp):
            try:
                return _coerce(value, arg, where)
            except ConfigError:
                continue
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
    if origin in (list, tuple):
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
        if origin is tuple and Ellipsis not in args and len(args) != len(value):
            raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
        items = [_coerce(v, args[0] if Ellipsis in args or origin is list else args[i], f"{where}[{i}]")
                 for i, v in enumerate(value)]
        return items if origin is list else tuple(items)
    if tp is type(None):
        if value is None:
            return None
    elif tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            # YAML reads `sequence: 09` as a string but `sequence: 9` as an int; accept the number.
            return str(value)
    else:  # pragma: no cover - only the types above are used in the dataclasses
        raise TypeError(f"unsupported config type {tp!r}")
    raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")


def is_setting(f: dataclasses.Field) -> bool:
    """Whether a dataclass field is a user setting (fields marked ``metadata={"setting": False}``
    are set by the code that uses the dataclass, e.g. the loop detector's RANSAC seed)."""
    return f.metadata.get("setting", True)


def _settings(section: Any) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(section) if is_setting(f)}


def _check(section: Any, where: str) -> None:
    """Run ``section``'s own range checks (``__post_init__``, the library's for library classes),
    nested sections first; a failure is a ConfigError naming ``where`` and the key."""
    for name, _f in _settings(section).items():
        value = getattr(section, name)
        if dataclasses.is_dataclass(value):
            _check(value, f"{where}.{name}")
    post_init = getattr(section, "__post_init__", None)
    if post_init is None:
        return
    try:
        post_init()
    except ScslamError as exc:
        # the classes name the field as "Class.field: ..."; say it as the config key
        message = re.sub(r"^\w+\.(\w+):", lambda m: f"{where}.{m.group(1)}:", str(exc), count=1)
        raise ConfigError(message) from None


def checked_section(cfg: Config, name: str) -> Any:
    """``cfg.<name>`` after its range checks (as a config file's values get them), for settings
    that code set directly; ConfigError naming the key otherwise."""
    section = getattr(cfg, name)
    _check(section, name)
    return section


def check_config(cfg: Config) -> Config:
    """Run the range checks of every section of ``cfg``; ConfigError naming the key otherwise."""
    for name in _settings(cfg):
        checked_section(cfg, name)
    return cfg


def _resolve_path(value: str, kind: Any, base: Path | None) -> str:
    """A path setting's value: ``shipped`` for weights keys, ``~`` expanded, relative paths joined
    to ``base`` (the folder of the config file the value came from; None: left as given)."""
    if not value:
        return value
    if kind == "weights" and value == "shipped":
        return str(SHIPPED_WEIGHTS)
    expanded = os.path.expanduser(value)
    if base is None or os.path.isabs(expanded):
        return expanded
    return os.path.normpath(os.path.join(base, expanded))


def absolute_paths(cfg: Config, base: str | os.PathLike | None = None) -> Config:
    """A copy of ``cfg`` whose path keys (the fields marked as paths, in every section and
    sub-section) are absolute: ``~`` expanded, relative values joined to ``base`` (default: the
    working directory, against which the code that opens them reads relative paths); empty values
    stay empty (unset)."""
    base = os.path.abspath(os.getcwd() if base is None else os.fspath(base))
    out = copy.deepcopy(cfg)

    def walk(section: Any) -> None:
        for name, f in _settings(section).items():
            value = getattr(section, name)
            if dataclasses.is_dataclass(value):
                walk(value)
            elif f.metadata.get("path") and isinstance(value, str) and value:
                setattr(section, name, _resolve_path(value, f.metadata["path"], Path(base)))

    walk(out)
    return out


def _set_value(section: Any, key: str, value: Any, where: str, base: Path | None = None,
               dotted: str = "") -> None:
    """Set ``section.key`` (``dotted``: its whole dotted key, for the note on a moved key)."""
    fields = _settings(section)
    if key not in fields:
        note = moved_key_note(dotted)
        if note:
            raise ConfigError(f"{where}: {note}")
        raise ConfigError(f"{where}: unknown key (valid keys: {', '.join(fields)})")
    current = getattr(section, key)
    if dataclasses.is_dataclass(current):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping of keys ({', '.join(_settings(current))})")
        for sub, v in value.items():
            _set_value(current, str(sub), v, f"{where}.{_shown(str(sub))}", base, f"{dotted}.{sub}")
        return
    hints = typing.get_type_hints(type(section))
    value = _coerce(value, hints[key], where)
    choices = fields[key].metadata.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{where}: expected one of {', '.join(map(str, choices))}, got {value!r}")
    kind = fields[key].metadata.get("path")
    if kind:
        value = _resolve_path(value, kind, base)
    setattr(section, key, value)


def _shown(text: str) -> str:
    """``text`` as messages show it: on one line (``repr`` when it holds other characters)."""
    return text if text.isprintable() else repr(text)


def _apply(cfg: Config, name: str, values: Any, source: str, sep: str = ": ", base: Path | None = None) -> None:
    """Set ``values`` (a mapping) in section ``name``; messages start ``source + sep + key``;
    relative path settings are joined to ``base``."""
    sections = _settings(cfg)
    if name not in sections:
        raise ConfigError(f"{source}: unknown section '{_shown(name)}' (valid: {', '.join(sections)})")
    if values is None:
        return
    if not isinstance(values, dict):
        raise ConfigError(f"{source}: section '{_shown(name)}' must be a mapping of keys")
    section = getattr(cfg, name)
    for key, value in values.items():
        _set_value(section, str(key), value, f"{source}{sep}{name}.{_shown(str(key))}", base, f"{name}.{key}")
    _check(section, f"{source}{sep}{name}")


def apply_mapping(cfg: Config, mapping: Any, source: str, base: str | os.PathLike | None = None) -> Config:
    """Apply a nested ``{section: {key: value}}`` mapping from ``source`` onto ``cfg`` in place
    (sub-sections nest: ``{"tracker": {"direct": {"points": 2000}}}``), then run the range checks
    of every section it touched. Relative path settings are joined to ``base`` when given (a
    config file's folder)."""
    if mapping is None:
        return cfg
    if not isinstance(mapping, dict):
        raise ConfigError(f"{source}: expected a mapping of sections at the top level")
    for name, values in mapping.items():
        _apply(cfg, str(name), values, source, base=None if base is None else Path(base))
    return cfg


class _Loader(yaml.SafeLoader):
    """YAML's safe loader with two YAML 1.1 surprises removed.

    Numbers with a leading zero (``sequence: 06``) stay strings (YAML 1.1 reads ``06`` as the
    octal number 6), and exponents without a dot (``lr: 1e-4``) are floats (YAML 1.1 reads them
    as strings).
    """


_Loader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != "tag:yaml.org,2002:int"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:int", re.compile(r"^(?:[-+]?(?:0|[1-9][0-9_]*)|0x[0-9a-fA-F_]+)$"),
    list("-+0123456789"),
)
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+.0123456789"),
)


def load_yaml_file(path: str | os.PathLike) -> Any:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        with open(path) as fh:
            return yaml.load(fh, Loader=_Loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f":{mark.line + 1}" if mark is not None else ""
        detail = " ".join(str(getattr(exc, "problem", None) or exc).split())
        raise ConfigError(f"{path}{at}: not valid YAML ({detail})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file") from None


def _is_resolved(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a run's resolved config (it starts with :data:`RESOLVED_HEADER`)."""
    with open(path, "rb") as fh:
        return fh.read(len(RESOLVED_HEADER) + 1).decode("utf-8", "replace").rstrip("\r\n") == RESOLVED_HEADER


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse ``section.key=value`` (or ``section.sub.key=value``; value in YAML syntax) into
    ``(path, value)``."""
    shown = text if text.isprintable() else repr(text)  # messages stay on one line
    if "=" not in text:
        raise ConfigError(f"--set {shown}: expected section.key=value")
    dotted, raw = text.split("=", 1)
    parts = dotted.strip().split(".")
    if len(parts) < 2 or not all(p.isprintable() and p.strip() == p and p for p in parts):
        raise ConfigError(f"--set {shown}: expected section.key=value")
    try:
        value = yaml.load(raw, Loader=_Loader) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw.strip()  # not YAML (e.g. a glob such as *.color.*): the text itself, checked as any value
    return parts, value


def load_config(files: Iterable[str | os.PathLike] = (), overrides: Iterable[str] = ()) -> Config:
    """Build a :class:`Config`: defaults, then each YAML file in order, then ``--set`` overrides.

    A run's resolved ``config.yaml`` from before keys moved loads with its old keys read as their
    replacements (:func:`~scslam.config.moved.upgrade_resolved`); in any other file an old key is
    an error naming its replacement.

    Relative paths in a file (``data.root``, ``train.init_weights``, ...: the keys marked as paths)
    are relative to that file's folder; those of ``--set`` to the working directory. ``output.dir``
    is not a path key: runs go under the working directory unless it is absolute.
    """
    cfg = Config()
    for path in files:
        mapping = load_yaml_file(path)
        if _is_resolved(path):  # a run's own config.yaml, perhaps from before keys moved
            mapping = upgrade_resolved(mapping, str(path))
        apply_mapping(cfg, mapping, str(path), base=os.path.abspath(os.path.dirname(os.fspath(path))))
    for text in overrides:
        parts, value = parse_override(text)
        nested: Any = value
        for key in reversed(parts[2:]):
            nested = {key: nested}
        if parts[0] not in _settings(cfg):
            raise ConfigError(f"--set {_shown('.'.join(parts))}: unknown section '{_shown(parts[0])}' "
                              f"(valid: {', '.join(_settings(cfg))})")
        _apply(cfg, parts[0], {parts[1]: nested}, "--set", sep=" ")
    return cfg


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value) if is_setting(f)}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """The settings of ``cfg`` as nested plain dicts and lists (what :func:`load_config` reads)."""
    return _plain(cfg)

