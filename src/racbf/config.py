"""Typed configuration: frozen dataclasses read from and written to YAML / plain mappings.

One mechanism for every config of the project (``TrainConfig``, ``FilterConfig``,
``VerdictConfig``, ``FitConfig`` ...): a YAML file holds the fields of the dataclass, nested
dataclasses as nested mappings, tuples as lists; a key it leaves out keeps its default. Field
types understood: ``bool``, ``int``, ``float``, ``str``, :class:`pathlib.Path`, ``Literal[...]``,
``tuple[X, ...]`` / ``tuple[X, Y]``, nested dataclasses and ``X | None`` (null or an X).

Every float must be finite: YAML's ``.inf`` / ``.nan`` (and ints too large for a float) are
refused, and :func:`validate_finite` applies the same rule to a config built in Python. Any
problem is one :class:`RacbfError` line naming the source (usually the file) and the dotted key::

    run.yaml: 'loss.lambda1': must be a finite number, got inf

A config file is read with bounds a hostile file cannot get past: it must be a regular file
(a FIFO or device is refused without being opened) of at most :data:`MAX_CONFIG_BYTES`, its
nesting at most :data:`MAX_CONFIG_DEPTH` levels deep, and its anchors and aliases (``<<: *base``
merges are allowed) may expand to at most :data:`MAX_CONFIG_NODES` nodes, so an alias bomb
("billion laughs") is one error line instead of gigabytes of memory.
"""

from __future__ import annotations

import dataclasses
import io
import math
import numbers
import os
import reprlib
import stat
import types
import typing
from collections.abc import Hashable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import yaml

from racbf.errors import RacbfError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

C = TypeVar("C", bound="DataclassInstance")

MAX_CONFIG_BYTES = 1 << 20  # 1 MiB: a config file is a few hundred bytes
MAX_CONFIG_DEPTH = 64  # nesting levels of mappings and lists
MAX_CONFIG_NODES = 100_000  # nodes of the document with every alias expanded


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key written twice in one mapping (plain
    ``safe_load`` keeps the last one silently, so a duplicated setting would be half-applied),
    nesting deeper than :data:`MAX_CONFIG_DEPTH` and documents whose aliases expand beyond
    :data:`MAX_CONFIG_NODES` nodes (checked on the node graph, before anything is built)."""

    _depth = 0

    def compose_node(self, parent, index):
        self._depth += 1
        try:
            if self._depth > MAX_CONFIG_DEPTH:
                raise yaml.composer.ComposerError(
                    None,
                    None,
                    f"nested deeper than {MAX_CONFIG_DEPTH} levels",
                    self.peek_event().start_mark,
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def get_single_node(self):
        node = super().get_single_node()
        if node is not None:
            _expanded_size(node, {}, set())
        return node

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # ``<<: *base`` may be overridden
                continue
            key = self.construct_object(key_node, deep=deep)
            if isinstance(key, Hashable) and key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r}", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep)


def _expanded_size(node: yaml.Node, sizes: dict[int, int], open_: set[int]) -> int:
    """Nodes under ``node`` (itself included) with every alias expanded, memoised on the node
    graph (``sizes``), so that a bomb is measured without being built; raises a YAML error
    beyond :data:`MAX_CONFIG_NODES` or for an alias inside its own anchor."""
    key = id(node)
    if key in sizes:
        return sizes[key]
    if key in open_:
        raise yaml.composer.ComposerError(
            None, None, "an alias refers to a node that contains it", node.start_mark
        )
    open_.add(key)
    children: list[yaml.Node] = []
    if isinstance(node, yaml.SequenceNode):
        children = list(node.value)
    elif isinstance(node, yaml.MappingNode):
        children = [part for pair in node.value for part in pair]
    size = 1 + sum(_expanded_size(child, sizes, open_) for child in children)
    open_.discard(key)
    if size > MAX_CONFIG_NODES:
        raise yaml.composer.ComposerError(
            None,
            None,
            f"its aliases expand to more than {MAX_CONFIG_NODES} nodes",
            node.start_mark,
        )
    sizes[key] = size
    return size


def read_text_bounded(path: str | Path, limit: int = MAX_CONFIG_BYTES) -> str:
    """The UTF-8 text of the regular file ``path``, at most ``limit`` bytes. A FIFO, device or
    folder is refused from its ``stat`` (never opened, so a FIFO cannot block), and the file
    is opened non-blocking and checked again, in case it was swapped in between."""
    path = Path(path)
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise RacbfError(f"{path}: not a regular file")
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError as err:
        raise RacbfError(f"{path}: config file not found") from err
    except OSError as err:
        raise RacbfError(f"{path}: not a readable file ({err.strerror or err})") from err
    with os.fdopen(fd, "rb") as handle:
        if not stat.S_ISREG(os.fstat(handle.fileno()).st_mode):
            raise RacbfError(f"{path}: not a regular file")
        try:
            data = handle.read(limit + 1)
        except OSError as err:
            raise RacbfError(f"{path}: not a readable file ({err.strerror or err})") from err
    if len(data) > limit:
        raise RacbfError(f"{path}: larger than the {limit} bytes a config file may have")
    return data.decode("utf-8")


def read_yaml(path: str | Path) -> object:
    """The parsed YAML of ``path`` (safe loader, duplicate keys refused; empty file: None),
    read within the bounds of the module docstring. Raises :class:`RacbfError` naming the
    file."""
    try:
        text = read_text_bounded(path)
    except UnicodeDecodeError as err:
        raise RacbfError(f"{path}: not a readable YAML file ({_one_line(err)[:300]})") from err
    return parse_yaml(text, str(path))


def parse_yaml(text: str, source: str) -> object:
    """``text`` parsed like a config file (:func:`read_yaml`'s loader and bounds, e.g. for a
    YAML value given on the command line); RacbfError naming ``source``."""
    stream = io.StringIO(text)
    stream.name = source  # type: ignore[misc]  # for the marks of YAML errors
    try:
        return yaml.load(stream, Loader=_UniqueKeyLoader)  # a SafeLoader: builds no objects
    except yaml.YAMLError as err:
        reason = _one_line(err)[:300]
        raise RacbfError(f"{source}: not a readable YAML file ({reason})") from err


def load_config(cls: type[C], path: str | Path) -> C:
    """Read the YAML file ``path`` (safe loader) as dataclass ``cls``; an empty file gives the
    defaults. Raises :class:`RacbfError` naming the file (and key).

    The keys read override ``cls()`` (:func:`replace_from_mapping`), so a nested section keeps
    the field's own default for every key it leaves out — also where that default differs from
    the nested class's (e.g. the evaluation's filter cost); a ``cls`` without defaults is
    built from the file alone."""
    data = read_yaml(path)
    mapping = {} if data is None else data
    try:
        base = cls()
    except TypeError:  # required fields: nothing to override
        return config_from_mapping(cls, mapping, str(path))
    return validate_finite(replace_from_mapping(base, mapping, str(path)), str(path))


def config_from_mapping(cls: type[C], data: object, source: str, prefix: str = "") -> C:
    """Build dataclass ``cls`` from a mapping (e.g. parsed YAML), checking keys, types and
    finiteness; ``source`` names where it came from in errors, ``prefix`` is the dotted key of
    ``data`` inside the top-level mapping."""
    mapping = _check_keys(cls, data, source, prefix)
    hints = typing.get_type_hints(cls)
    values = {k: _convert(hints[k], v, source, f"{prefix}{k}") for k, v in mapping.items()}
    config = _build(cls, values, source, prefix)
    # the values read are checked above (with their keys); this also covers the defaults
    return validate_finite(config, source) if not prefix else config


def replace_from_mapping(config: C, mapping: object, source: str, prefix: str = "") -> C:
    """``config`` with the keys of ``mapping`` overridden (checked like
    :func:`config_from_mapping`); a mapping given for a nested dataclass overrides only the
    keys it names, the rest of that section is kept."""
    cls = type(config)
    checked = _check_keys(cls, mapping, source, prefix)
    hints = typing.get_type_hints(cls)
    changes = {}
    for key, value in checked.items():
        current = getattr(config, key)
        if (
            dataclasses.is_dataclass(current)
            and not isinstance(current, type)
            and isinstance(value, Mapping)
        ):
            changes[key] = replace_from_mapping(current, value, source, f"{prefix}{key}.")
        else:
            changes[key] = _convert(hints[key], value, source, f"{prefix}{key}")
    try:
        return dataclasses.replace(config, **changes)
    except (ValueError, TypeError) as err:
        raise RacbfError(f"{source}: {_section(prefix)}{_one_line(err)}") from err


def config_to_mapping(config: Any) -> dict:
    """The config as plain data (dicts, lists, str, int, float, bool, None) for JSON / YAML;
    :func:`config_from_mapping` reads it back to an equal config."""
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise TypeError(f"expected a dataclass instance, got {type(config).__name__}")
    return {f.name: _plain(getattr(config, f.name)) for f in dataclasses.fields(config) if f.init}


def config_to_yaml(config: Any) -> str:
    """The full config as YAML (field order kept), readable by :func:`load_config`."""
    return yaml.safe_dump(config_to_mapping(config), sort_keys=False, allow_unicode=True)


def validate_finite(config: C, source: str | None = None) -> C:
    """Raise :class:`RacbfError` ``"<source>: '<key>': must be a finite number, got inf"`` for
    the first NaN / ±inf number among the fields of ``config``, nested dataclasses and tuples
    included; returns ``config``. ``source`` defaults to the class name (for ``__post_init__``)."""
    found = _first_non_finite(config, "")
    if found is not None:
        key, value = found
        raise RacbfError(
            f"{source or type(config).__name__}: '{key}': must be a finite number, got {value!r}"
        )
    return config


def _first_non_finite(value: Any, key: str) -> tuple[str, Any] | None:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            found = _first_non_finite(getattr(value, f.name), f"{key}.{f.name}" if key else f.name)
            if found is not None:
                return found
    elif isinstance(value, list | tuple):
        for k, item in enumerate(value):
            found = _first_non_finite(item, f"{key}[{k}]")
            if found is not None:
                return found
    elif (
        isinstance(value, numbers.Real)
        and not isinstance(value, numbers.Integral)
        and not math.isfinite(value)
    ):
        return key, float(value)
    return None


def _check_keys(cls: type, data: object, source: str, prefix: str) -> Mapping[Any, Any]:
    """``data`` itself, once it is known to be a mapping of fields of ``cls``."""
    if not isinstance(data, Mapping):
        where = f"'{prefix.rstrip('.')}'" if prefix else "top level"
        raise RacbfError(f"{source}: {where}: expected a mapping, got {_show(data)}")
    known = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(str(k) for k in data if k not in known)
    if unknown:
        raise RacbfError(
            f"{source}: unknown key '{prefix}{_clip(unknown[0])}' "
            f"(known: {', '.join(sorted(known))})"
        )
    return data


def _build(cls: type[C], values: dict, source: str, prefix: str) -> C:
    try:
        return cls(**values)
    except (ValueError, TypeError) as err:
        raise RacbfError(f"{source}: {_section(prefix)}{_one_line(err)}") from err


def _section(prefix: str) -> str:
    """``"loss: "`` for an error raised by a nested section, ``""`` at the top level."""
    return f"{prefix.rstrip('.')}: " if prefix else ""


def _convert(kind: Any, value: object, source: str, key: str) -> Any:
    """``value`` as type ``kind`` (see the module docstring for the types understood)."""
    if isinstance(kind, type) and dataclasses.is_dataclass(kind):  # a hint is never an instance
        if isinstance(value, kind):  # an instance given in Python (replace_from_mapping)
            found = _first_non_finite(value, key)
            if found is not None:
                raise RacbfError(
                    f"{source}: '{found[0]}': must be a finite number, got {found[1]!r}"
                )
            return value
        return config_from_mapping(kind, value, source, f"{key}.")
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in args if a is not type(None)]
        if value is None and len(options) < len(args):
            return None
        if len(options) != 1:
            raise RacbfError(f"{source}: '{key}': this key cannot be set from a file")
        return _convert(options[0], value, source, key)
    if origin is typing.Literal:
        if value not in args or isinstance(value, bool) != isinstance(args[0], bool):
            raise RacbfError(f"{source}: '{key}': expected one of {list(args)}, got {_show(value)}")
        return value
    if origin is tuple:
        return _convert_tuple(args, value, source, key)
    return _convert_scalar(kind, value, source, key)


def _convert_tuple(args: tuple, value: object, source: str, key: str) -> tuple:
    if not isinstance(value, list | tuple):
        raise RacbfError(f"{source}: '{key}': expected a list, got {_show(value)}")
    items = args[:1] * len(value) if len(args) == 2 and args[-1] is Ellipsis else args
    if len(items) != len(value):
        raise RacbfError(f"{source}: '{key}': expected {len(items)} values, got {len(value)}")
    return tuple(
        _convert(a, v, source, f"{key}[{k}]")
        for k, (a, v) in enumerate(zip(items, value, strict=True))
    )


def _convert_scalar(kind: Any, value: object, source: str, key: str) -> Any:
    is_int = isinstance(value, int) and not isinstance(value, bool)
    if kind is float and isinstance(value, int | float) and not isinstance(value, bool):
        try:
            number = float(value)
        except OverflowError:  # an int beyond float range
            number = math.inf
        if not math.isfinite(number):
            raise RacbfError(f"{source}: '{key}': must be a finite number, got {_show(value)}")
        return number
    ok = {
        bool: isinstance(value, bool),
        str: isinstance(value, str),
        int: is_int,
        Path: isinstance(value, str | Path),
        float: False,
    }
    if kind not in ok:
        raise RacbfError(f"{source}: '{key}': this key cannot be set from a file")
    if not ok[kind]:
        raise RacbfError(f"{source}: '{key}': expected {kind.__name__}, got {_show(value)}")
    return kind(value)


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return config_to_mapping(value)
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, bool | str) or value is None:
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    return value


_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxstring, _SHORT.maxother, _SHORT.maxlong = 2, 60, 60, 60
_SHORT.maxdict = _SHORT.maxlist = _SHORT.maxtuple = _SHORT.maxset = 6


def _show(value: object) -> str:
    """A short repr for error lines, built within bounds (:mod:`reprlib`: a huge or deeply
    nested value is never rendered whole)."""
    return _clip(_SHORT.repr(value))


def _clip(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _one_line(err: Exception) -> str:
    return " ".join(str(err).split()) or type(err).__name__
