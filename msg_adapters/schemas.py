"""Full `ros2msg` schema text of a message type, as rosbag2 writes it into MCAP files.

The text is the type's .msg file verbatim, then for each dependency (depth first, each type once,
a type's direct dependencies in sorted order) "\\n", a line of 80 '=', "MSG: pkg/Type\\n" and that
type's .msg file verbatim. This is the layout of rosbag2_cpp's LocalMessageDefinitionSource
(Jazzy), so our bags carry the same schema bytes a `ros2 bag record` would, and both mcap_ros2 and
rosbags can decode them.

Definitions are looked up, in order, in
1. the installed interface packages: <prefix>/share/<pkg>/msg/<Type>.msg for each prefix in
   AMENT_PREFIX_PATH, then the prefix the package's Python module is installed under (the PyPI
   wheels put share/ into the venv without setting AMENT_PREFIX_PATH), then sys.prefix;
2. msg_adapters/third_party_msgs/<pkg>/<Type>.msg, the verbatim copies of the detector messages
   that are usually not installed.
An installed definition wins so that a recorded bag describes the bytes that were on the wire.
"""
from __future__ import annotations

import functools
import importlib.util
import os
import re
import sys
from pathlib import Path

THIRD_PARTY_DIR = Path(__file__).resolve().parent / "third_party_msgs"
SEPARATOR = "=" * 80

# rosbag2 treats a line's first token as a field type when it is made of these characters and
# followed by optional [..] and whitespace; anything else (comments, blank lines) is skipped.
_FIELD_TYPE = re.compile(r"^\s*([A-Za-z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(("bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
                         "uint16", "int32", "uint32", "int64", "uint64", "string", "wstring"))


class SchemaNotFoundError(LookupError):
    """No .msg definition for a type (or one of its dependencies); names the type."""


def _split_type_name(type_name: str) -> tuple[str, str]:
    """'pkg/msg/Type' or 'pkg/Type' -> ('pkg', 'Type')."""
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        parts = [parts[0], parts[2]]
    if len(parts) != 2 or not all(re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", p) for p in parts):
        raise ValueError(f"not a message type name: {type_name!r} (expected pkg/msg/Type or pkg/Type)")
    return parts[0], parts[1]


def _install_prefixes(package: str) -> list[Path]:
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    try:
        spec = importlib.util.find_spec(package)   # locates, does not import
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.origin:
        # <prefix>/lib/pythonX.Y/site-packages/<pkg>/__init__.py -> walk up to a share/<pkg>.
        prefixes.extend(Path(spec.origin).resolve().parents)
    prefixes.append(Path(sys.prefix))
    return prefixes


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The verbatim .msg text of one type (no dependencies). Raises SchemaNotFoundError."""
    package, name = _split_type_name(type_name)
    for prefix in _install_prefixes(package):
        candidate = prefix / "share" / package / "msg" / f"{name}.msg"
        if candidate.is_file():
            return candidate.read_text(encoding="utf-8")
    candidate = THIRD_PARTY_DIR / package / f"{name}.msg"
    if candidate.is_file():
        return candidate.read_text(encoding="utf-8")
    raise SchemaNotFoundError(f"{package}/msg/{name}: no {name}.msg in the installed interface "
                              f"packages nor in {THIRD_PARTY_DIR}")


def definition_dependencies(text: str, package: str) -> list[str]:
    """Sorted 'pkg/Type' names of the non-primitive field types in one .msg text; a type
    without a package belongs to `package`."""
    found = set()
    for line in text.splitlines():
        match = _FIELD_TYPE.match(line + "\n")
        if match is None:
            continue
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        found.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(found)


@functools.lru_cache(maxsize=None)
def ros2msg_schema(type_name: str) -> str:
    """Full ros2msg schema text of 'pkg/msg/Type' (or 'pkg/Type'), dependencies appended.

    Raises SchemaNotFoundError naming the type whose definition is missing, ValueError for a
    malformed name.
    """
    seen: set[str] = set()

    def expand(name: str, depth: int) -> str:
        if depth > 50:
            raise SchemaNotFoundError(f"{type_name}: dependency chain deeper than 50 at {name}")
        package, _ = _split_type_name(name)
        text = message_definition(name)
        for dependency in definition_dependencies(text, package):
            if dependency not in seen:
                seen.add(dependency)
                text += f"\n{SEPARATOR}\nMSG: {dependency}\n" + expand(dependency, depth + 1)
        return text

    return expand(type_name, 0)
