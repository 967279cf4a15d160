"""Reading user files and values safely: size limits, alias limits, one-line errors.

Every YAML input of the project (parameter files, ROS params files given to
the node, campaign files, study files) goes through :func:`load_yaml`, and
every message that echoes user input quotes it with :func:`short_repr`, so a
hostile or broken file is refused in one line and well under a second:

* larger than :data:`MAX_YAML_BYTES`: refused before it is parsed;
* not UTF-8 text (a binary file), or holding NUL bytes: refused, naming the file;
* a syntax error: ``FILE:LINE:COLUMN: invalid YAML: <problem>``;
* more than :data:`MAX_ALIASES` alias references, a recursive alias, or a
  document that would expand (through aliases) to more than
  :data:`MAX_NODES` nodes: refused after composing the node graph and before
  anything is built from it (the "billion laughs" file).

:func:`parse_number` reads a number typed on the command line in any float or
integer syntax that Python or YAML (1.1 and 1.2) accepts.
"""
from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Any

import yaml

__all__ = ["InputError", "MAX_YAML_BYTES", "MAX_ALIASES", "MAX_NODES", "MAX_TEXT_BYTES",
           "short_repr", "quote_path", "clip", "read_text", "load_yaml", "load_yaml_text", "parse_number"]

#: Largest YAML file accepted, bytes (the shipped files are a few kB).
MAX_YAML_BYTES = 256 * 1024
#: Largest other text input (profile tables), bytes.
MAX_TEXT_BYTES = 16 * 1024 * 1024
#: Most alias references (``*name``) in one YAML document.
MAX_ALIASES = 100
#: Most nodes a YAML document may stand for once its aliases are expanded.
#: A file within :data:`MAX_YAML_BYTES` and without aliases has fewer.
MAX_NODES = 200_000
#: Longest quotation of user input in a message, characters.
REPR_LIMIT = 60
#: Longest quotation of a path in a message (the OS allows 4096).
PATH_LIMIT = 300

# CSafeLoader (libyaml) parses about 4x faster and limits nesting depth itself.
_Loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class InputError(ValueError):
    """A user file or value that cannot be used; the message is one line and names the file."""


def short_repr(value: Any, limit: int = REPR_LIMIT) -> str:
    """``repr(value)`` cut to about ``limit`` characters, for messages that echo user input.

    Containers are cut while they are rendered, so a huge (or alias-expanded)
    value costs no more than its first few elements.
    """
    out = _bounded_repr(value, limit + 1)
    return out if len(out) <= limit else out[: limit - 3] + "..."


def _bounded_repr(value: Any, budget: int) -> str:
    if isinstance(value, (list, tuple, dict, set, frozenset)):
        if isinstance(value, dict):
            open_, close, items = "{", "}", value.items()
        elif isinstance(value, list):
            open_, close, items = "[", "]", value
        elif isinstance(value, tuple):
            open_, close, items = "(", ")", value
        else:
            open_, close, items = "{", "}", value
        parts, used = [], 1
        for item in items:
            if used > budget:
                parts.append("...")
                break
            if isinstance(value, dict):
                k, v = item
                s = _bounded_repr(k, budget - used) + ": " + _bounded_repr(v, budget - used)
            else:
                s = _bounded_repr(item, budget - used)
            parts.append(s)
            used += len(s) + 2
        return open_ + ", ".join(parts) + close
    if isinstance(value, str) and len(value) > budget:
        return repr(value[:budget]) + "..."
    if isinstance(value, (bytes, bytearray)) and len(value) > budget:
        return repr(bytes(value[:budget])) + "..."
    return repr(value)


def quote_path(path) -> str:
    """``repr`` of a path for a message, cut only when it is longer than any real path."""
    return short_repr(str(path), PATH_LIMIT)


def clip(text: str, limit: int = 200) -> str:
    """``text`` on one line and cut to ``limit`` characters (for messages built from user input)."""
    line = " ".join(str(text)[: 4 * limit].split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def read_text(path: str | os.PathLike, what: str = "file", *, max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The UTF-8 text of ``path``, or :class:`InputError` naming the file and the reason.

    Reads at most ``max_bytes + 1`` bytes, so ``/dev/zero`` or a huge file is
    refused at once.
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise InputError(f"cannot read {what} {quote_path(p)}: {exc.strerror or exc}") from None
    if len(data) > max_bytes:
        raise InputError(f"{p}: {what} is larger than the limit of {max_bytes} bytes")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: {what} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                         f"{exc.start}); is it a binary file?") from None
    if "\x00" in text:
        raise InputError(f"{p}: {what} holds NUL bytes (offset {text.index(chr(0))}); is it a binary file?")
    return text


def load_yaml(path: str | os.PathLike, what: str = "YAML file", *, max_bytes: int = MAX_YAML_BYTES,
              max_aliases: int = MAX_ALIASES, max_nodes: int = MAX_NODES) -> Any:
    """Load one YAML document from ``path`` with the limits of this module.

    Returns the plain Python value (``None`` for an empty file). Raises
    :class:`InputError` (a ``ValueError``) with a one-line message that names
    the file, and for syntax errors the line and column.
    """
    text = read_text(path, what, max_bytes=max_bytes)
    return load_yaml_text(text, str(path), what, max_aliases=max_aliases, max_nodes=max_nodes)


def load_yaml_text(text: str, source: str = "<string>", what: str = "YAML", *,
                   max_aliases: int = MAX_ALIASES, max_nodes: int = MAX_NODES) -> Any:
    """:func:`load_yaml` for text already read; ``source`` names it in messages."""
    if len(text) > MAX_YAML_BYTES:
        raise InputError(f"{source}: {what} is larger than the limit of {MAX_YAML_BYTES} bytes")
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_graph(node, source, what, max_aliases, max_nodes)
        return loader.construct_document(node)
    except InputError:
        raise
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark is not None else source
        problem = " ".join(x for x in (exc.context, exc.problem) if x)
        raise InputError(f"{where}: {what} is not valid YAML: {clip(problem) or 'syntax error'}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"{source}: {what} is not valid YAML: {clip(exc)}") from None
    except RecursionError:
        raise InputError(f"{source}: {what} is nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise InputError(f"{source}: {what} is not valid YAML: {clip(exc)}") from None
    finally:
        loader.dispose()


def _check_graph(root, source: str, what: str, max_aliases: int, max_nodes: int) -> None:
    """Refuse alias bombs and recursive aliases, without expanding anything.

    An alias makes the composer hand out the anchored node object again, so
    the node graph is a DAG (or cyclic, for a recursive alias). Its expanded
    size is counted bottom-up with one visit per distinct node.
    """
    size: dict[int, int] = {}
    on_path: set[int] = set()
    aliases = 0
    stack = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            on_path.discard(key)
            total = 1 + sum(size[id(c)] for c in _children(node))
            if total > max_nodes:
                raise InputError(f"{source}: {what} expands to more than {max_nodes} nodes through "
                                 "aliases; refused")
            size[key] = total
            continue
        if key in on_path:
            raise InputError(f"{source}:{node.start_mark.line + 1}:{node.start_mark.column + 1}: "
                             f"{what} holds a recursive alias; refused")
        if key in size:  # reached again: an alias
            aliases += 1
            if aliases > max_aliases:
                raise InputError(f"{source}: {what} uses more aliases (*name) than the limit of "
                                 f"{max_aliases}; refused")
            continue
        on_path.add(key)
        stack.append((node, True))
        stack.extend((c, False) for c in _children(node))


def _children(node) -> list:
    if isinstance(node, yaml.MappingNode):
        return [x for kv in node.value for x in kv]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


_YAML_NUMBER_TAGS = ("tag:yaml.org,2002:float", "tag:yaml.org,2002:int")
# YAML 1.2 core schema forms that YAML 1.1 (PyYAML) reads as strings.
_YAML12_FLOAT = re.compile(r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?$")
_YAML12_INT = re.compile(r"(0o[0-7]+|0x[0-9a-fA-F]+)$")


def parse_number(text: str) -> float | None:
    """The number ``text`` spells, in any float or integer syntax of Python or YAML; else ``None``.

    Accepted: Python ``float()`` syntax (``2e0``, ``1_000.5``, ``inf``,
    ``nan``), Python integer literals (``0x1f``, ``0o17``, ``0b101``), YAML 1.2
    core numbers (``1e3``, ``.5``, ``.inf``, ``.nan``, ``0o17``) and YAML 1.1
    numbers (``1.5e+3``, ``190:20:30``, ``0x_1f``). Booleans (``true``,
    ``yes``) are not numbers. Non-finite values are returned as such: the
    caller's range check refuses them.
    """
    s = text.strip()
    if not s or len(s) > 200:
        return None
    try:
        return float(s)
    except ValueError:
        pass
    try:
        return _int_to_float(int(s, 0))
    except ValueError:
        pass
    if _YAML12_FLOAT.match(s):
        return float(s)
    if _YAML12_INT.match(s):
        return _int_to_float(int(s, 0))
    try:
        node = yaml.compose(s, Loader=yaml.SafeLoader)
    except yaml.YAMLError:
        return None
    if isinstance(node, yaml.ScalarNode) and node.tag in _YAML_NUMBER_TAGS:
        try:
            value = yaml.safe_load(s)
        except (yaml.YAMLError, ValueError):
            return None
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return _int_to_float(value) if isinstance(value, int) else value
    return None


def _int_to_float(value: int) -> float:
    try:
        return float(value)
    except OverflowError:
        return math.copysign(math.inf, value)
