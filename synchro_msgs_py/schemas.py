"""Message definitions and type hashes as rosbag2 stores them, from the installed interfaces.

:func:`ros2msg_schema` rebuilds the ``ros2msg`` text that rosbag2 (Jazzy)
puts in an MCAP Schema record (``rosbag2_cpp::LocalMessageDefinitionSource``):

* the root type's ``.msg`` file, verbatim;
* then, depth first, every dependency not seen before, each as ``"\\n"``, a
  line of 80 ``=``, a line ``MSG: <name>`` and that type's ``.msg`` text.

The dependencies of one file are the non-primitive field types found by
rosbag2's pattern, taken in sorted order; a type named without a package is
in the package of the file that names it. ``<name>`` is spelled as the field
type is written in the ``.msg`` file (``std_msgs/Header``, no ``/msg/``),
which is what rosbag2 writes.

:func:`type_hash` gives the ``RIHS01_...`` type description hash that Jazzy
records as ``topic_type_hash`` (MCAP channel metadata) and
``type_description_hash`` (``metadata.yaml``), read from the
``share/<pkg>/<kind>/<Type>.json`` file rosidl installs beside the ``.msg``.

No rclpy import is needed; interface packages are found through the ament
resource index of ``AMENT_PREFIX_PATH`` and of the running interpreter's
prefix (where the ROS wheels install ``share/``).
"""
from __future__ import annotations

import json
import os
import re
import sys
from functools import lru_cache
from pathlib import Path

from .bag.format import SCHEMA_ENCODING, split_type_name

#: Line between definitions (exactly 80 '=').
SEPARATOR = "=" * 80

_PRIMITIVE_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string",
})
# rosbag2's MSG_FIELD_TYPE_REGEX: a word at the start of a line, optionally an
# array suffix, then whitespace. Python's ``^`` without MULTILINE matches only at
# the start of the text, as std::regex's does under sregex_iterator.
_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+", re.ASCII)


class DefinitionNotFoundError(LookupError):
    """No installed definition file for a type."""


def _prefixes() -> list[str]:
    seen: list[str] = []
    for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + [sys.prefix]:
        if p and p not in seen:
            seen.append(p)
    return seen


@lru_cache(maxsize=None)
def package_share_directory(package: str) -> Path:
    """``<prefix>/share/<package>`` of an installed ROS package.

    Looks for the package's marker in the ament resource index
    (``share/ament_index/resource_index/packages/<package>``) under each entry
    of ``AMENT_PREFIX_PATH``, then under ``sys.prefix``, the same rule as
    ``ament_index_python.get_package_share_directory``.
    """
    for prefix in _prefixes():
        marker = Path(prefix, "share", "ament_index", "resource_index", "packages", package)
        if marker.is_file():
            return Path(prefix, "share", package)
    raise DefinitionNotFoundError(
        f"ROS package {package!r} not found in the ament index of {', '.join(_prefixes())}"
    )


def _definition_path(type_name: str, ext: str) -> Path:
    pkg, kind, name = split_type_name(type_name)
    path = package_share_directory(pkg) / kind / f"{name}{ext}"
    if not path.is_file():
        raise DefinitionNotFoundError(f"no {ext} definition for {type_name} (looked for {path.name} in {pkg})")
    return path


@lru_cache(maxsize=None)
def msg_text(type_name: str) -> str:
    """The installed ``.msg`` file of a type, verbatim."""
    data = _definition_path(type_name, ".msg").read_bytes()
    return data.decode("utf-8")


def msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of one ``.msg`` text, sorted, as rosbag2 finds them."""
    deps = set()
    for m in _FIELD_TYPE_RE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVE_TYPES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


@lru_cache(maxsize=None)
def ros2msg_schema(type_name: str) -> str:
    """rosbag2's complete ``ros2msg`` definition of ``type_name`` (e.g. ``"sensor_msgs/msg/JointState"``).

    Raises
    ------
    DefinitionNotFoundError
        A ``.msg`` file of the type or of a dependency is not installed.
    """
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"definition of {type_name} nests too deep")
        text = msg_text(name)
        result = [text]
        for dep in msg_dependencies(text, split_type_name(name)[0]):
            if dep not in seen:
                seen.add(dep)
                result.append(f"\n{SEPARATOR}\nMSG: {dep}\n")
                result.append(append(dep, depth - 1))
        return "".join(result)

    return append(type_name, 50)


def ros2msg_schema_bytes(type_name: str) -> bytes:
    """:func:`ros2msg_schema` encoded as the Schema record's data (UTF-8)."""
    return ros2msg_schema(type_name).encode("utf-8")


@lru_cache(maxsize=None)
def type_description(type_name: str) -> dict:
    """The rosidl type-description JSON installed for ``type_name`` (parsed)."""
    path = _definition_path(type_name, ".json")
    return json.loads(path.read_text(encoding="utf-8"))


@lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """``RIHS01_<sha256 hex>`` type description hash of ``type_name`` (Jazzy's ``topic_type_hash``)."""
    pkg, kind, name = split_type_name(type_name)
    full = f"{pkg}/{kind}/{name}"
    for entry in type_description(type_name).get("type_hashes", ()):
        if entry.get("type_name") == full:
            return entry["hash_string"]
    raise DefinitionNotFoundError(f"no type hash for {full} in its type description file")


def schema_and_hash(type_name: str) -> tuple[str, str]:
    """(``ros2msg`` schema text, ``RIHS01_...`` hash) of an installed type: the bag writer's schema source.

    The hash is empty when the type installs no type description (rosbag2 records an
    empty hash for such types too); a missing ``.msg`` raises DefinitionNotFoundError.
    """
    try:
        th = type_hash(type_name)
    except (DefinitionNotFoundError, ValueError, OSError):
        th = ""
    return ros2msg_schema(type_name), th


def full_type_name(type_name: str) -> str:
    """``"pkg/Type"`` -> ``"pkg/msg/Type"`` (the form used as MCAP schema name and topic type)."""
    pkg, kind, name = split_type_name(type_name)
    return f"{pkg}/{kind}/{name}"


__all__ = [
    "SEPARATOR", "SCHEMA_ENCODING", "DefinitionNotFoundError", "package_share_directory",
    "split_type_name", "msg_text", "msg_dependencies", "ros2msg_schema", "ros2msg_schema_bytes",
    "type_description", "type_hash", "schema_and_hash", "full_type_name",
]
