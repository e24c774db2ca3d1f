"""ros2msg schema texts (with the full dependency text, as rosbag2 writes them) from installed .msg files."""

from __future__ import annotations

import importlib
import json
import re
import sys
from functools import cache
from pathlib import Path

PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
              "uint32", "int64", "uint64", "string", "wstring"}
SEPARATOR = "=" * 80


def _share(package: str) -> Path:
    """share/<package> from the ament index (full ROS install), else from this interpreter's prefix."""
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(package))
    except (ImportError, LookupError, OSError):  # no AMENT_PREFIX_PATH with the PyPI wheels
        path = Path(sys.prefix) / "share" / package
        if not path.is_dir():
            raise LookupError(f"interface package {package!r} is not installed") from None
        return path


def _split(type_name: str) -> tuple[str, str, str]:
    """'pkg/msg/Name' -> (pkg, 'msg', Name); 'pkg/srv/Name_Request' -> (pkg, 'srv', Name_Request)."""
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f"not a ROS 2 type name: {type_name!r}")


@cache
def definition_text(type_name: str) -> str:
    """The .msg text of one type (a service's request or response part for pkg/srv/Name_Request)."""
    pkg, kind, name = _split(type_name)
    if kind == "srv":
        base, part = name.rsplit("_", 1)
        text = (_share(pkg) / "srv" / f"{base}.srv").read_text()
        request, response = re.split(r"^---\s*$", text, maxsplit=1, flags=re.M)
        return (request if part == "Request" else response).strip("\n") + "\n"
    return (_share(pkg) / kind / f"{name}.msg").read_text()


def _dependencies(package: str, text: str) -> list[str]:
    deps = []
    for line in text.splitlines():
        tokens = line.split("#", 1)[0].split()
        if len(tokens) < 2 or "=" in tokens[1] or (len(tokens) > 2 and tokens[2].startswith("=")):
            continue  # blank, or a constant
        base = re.sub(r"\[.*\]$", "", tokens[0])
        base = re.sub(r"<=\d+$", "", base)
        if base in PRIMITIVES:
            continue
        full = base if "/" in base else f"{package}/{base}"
        if full.count("/") == 1:
            p, n = full.split("/")
            full = f"{p}/msg/{n}"
        deps.append(full)
    return deps


@cache
def schema_text(type_name: str) -> str:
    """rosbag2's ros2msg schema: the type's text, then every dependency once, behind a separator."""
    pkg = _split(type_name)[0]
    main = definition_text(type_name)
    seen: list[str] = []
    stack = _dependencies(pkg, main)
    while stack:
        dep = stack.pop(0)
        if dep in seen:
            continue
        seen.append(dep)
        stack.extend(_dependencies(_split(dep)[0], definition_text(dep)))
    parts = [main.rstrip("\n")]
    for dep in seen:
        p, _, n = _split(dep)
        parts.append(f"{SEPARATOR}\nMSG: {p}/{n}\n{definition_text(dep).rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


@cache
def type_hash(type_name: str) -> str:
    """RIHS01 type description hash from the installed .json (empty if unknown)."""
    pkg, kind, name = _split(type_name)
    base = name.rsplit("_", 1)[0] if kind == "srv" else name
    path = _share(pkg) / kind / f"{base}.json"
    try:
        hashes = json.loads(path.read_text())["type_hashes"]
    except (OSError, KeyError, ValueError):
        return ""
    for entry in hashes:
        if entry.get("type_name") == f"{pkg}/{kind}/{name}":
            return str(entry.get("hash_string", ""))
    return ""


def message_class(type_name: str) -> type:
    """'pkg/msg/Name' -> the generated Python class."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def decode(type_name: str, data: bytes) -> object:
    """A recorded message (CDR bytes) as its message object."""
    from rclpy.serialization import deserialize_message

    return deserialize_message(data, message_class(type_name))


def encode(msg: object) -> bytes:
    """A message object as CDR bytes (what a bag records)."""
    from rclpy.serialization import serialize_message

    return serialize_message(msg)
