"""Writing settings: a :class:`Config` as YAML that loads again (``scslam config show``, a run's
``config.yaml``), with the comments of ``configs/default.yaml`` beside the keys."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import yaml

from scslam.config.loading import absolute_paths, config_to_dict
from scslam.config.moved import RESOLVED_HEADER
from scslam.config.sections import Config
from scslam.config.tiers import select_keys
from scslam.io import write_text


class _Dumper(yaml.SafeDumper):
    """Sections and sub-sections as blocks, lists of values on one line."""


_Dumper.add_representer(
    list, lambda dumper, data: dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True)
)


#: The commented reference of every key, inside the package (in a checkout a link to
#: ``configs/default.yaml``, in an installed scslam a copy).
DEFAULT_YAML = Path(__file__).resolve().parent / "default.yaml"


def key_comments(path: str | os.PathLike = DEFAULT_YAML) -> dict[tuple[str, ...], str]:
    """The one-line comment of each key of a commented config file such as ``configs/default.yaml``
    (continuation comment lines joined), by key path; empty when the file is absent."""
    path = Path(path)
    if not path.is_file():
        return {}
    comments: dict[tuple[str, ...], str] = {}
    keys: list[str] = []
    last: tuple[str, ...] | None = None
    for line in path.read_text().splitlines():
        m = re.match(r"^( *)(\w+):[^#]*(?:#\s?(.*))?$", line)
        if m:
            depth = len(m.group(1)) // 2
            keys = keys[:depth] + [m.group(2)]
            last = tuple(keys)
            if m.group(3):
                comments[last] = m.group(3).strip()
            continue
        m = re.match(r"^ +#\s?(.*)$", line)
        if m and last in comments:
            comments[last] += " " + m.group(1).strip()
        elif not line.strip() or line.startswith("#"):
            last = None
    return comments


def _dump_value(value: Any) -> str:
    text = yaml.dump(value, Dumper=_Dumper, default_flow_style=True, width=1000).strip()
    return text[:-4].rstrip() if text.endswith("\n...") else text.removesuffix("...").rstrip()


def dump_config(cfg: Config, comments: dict[tuple[str, ...], str] | None = None,
                keys: tuple[str, ...] | list[str] | None = None) -> str:
    """``cfg`` as YAML text, loadable again by :func:`load_config` (what ``scslam config show``
    prints), with ``comments`` (:func:`key_comments`) after the keys they describe; with ``keys``
    (dotted, e.g. :data:`~scslam.config.tiers.USER_KEYS`) only those keys and their sections."""
    comments = comments or {}
    lines: list[str] = []

    def emit(mapping: dict, path: tuple[str, ...]) -> None:
        for key, value in mapping.items():
            where = path + (key,)
            note = f"  # {comments[where]}" if where in comments else ""
            indent = "  " * len(path)
            if isinstance(value, dict):
                lines.append(f"{indent}{key}:{note}")
                emit(value, where)
            else:
                lines.append(f"{indent}{key}: {_dump_value(value)}{note}")

    mapping = config_to_dict(cfg)
    emit(mapping if keys is None else select_keys(mapping, keys), ())
    return "\n".join(lines) + "\n"


def write_resolved_config(cfg: Config, path: str | os.PathLike) -> Path:
    """Atomically write the resolved config as YAML (loadable again by :func:`load_config`), with
    every path key absolute (:func:`~scslam.config.loading.absolute_paths`: relative values are
    taken from the working directory, as the code that reads them does), so the file works from
    any folder (``scslam run --config RUN/config.yaml``, ``scslam view RUN``)."""
    return write_text(path, RESOLVED_HEADER + "\n" + dump_config(absolute_paths(cfg)))

