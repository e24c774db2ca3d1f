"""The package's import graph (every import, also those inside functions and under TYPE_CHECKING): no cycles,
and each part imports only what docs/architecture.md's table allows, with no exception; no module over 800 lines."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "biped_planner"
MAX_MODULE_LINES = 800


def _is_message_package(root: str) -> bool:
    return root.endswith("_msgs") or root.endswith("_interfaces")  # incl. builtin_ / rcl_ / biped_planner_interfaces


# docs/architecture.md's table: part -> (the parts it may import, whether a third-party root is allowed). The
# standard library is allowed everywhere; `cli` and `main_job` (the entry points) and `analysis` may import anything.
ANYTHING = None
RULES = {
    "core": ({"core"}, lambda r: r in {"numpy", "casadi", "yaml", "ray"}),
    "bags": ({"bags", "core"}, lambda r: r in {"numpy", "yaml", "mcap", "rclpy.serialization", "ament_index_python"}
             or _is_message_package(r)),
    "ros": ({"ros", "bags", "core"}, lambda r: r in {"numpy", "yaml"} or r == "rclpy" or r.startswith("rclpy.")
            or _is_message_package(r)),
    "sim": ({"sim", "bags", "core"}, lambda r: r in {"numpy", "casadi", "mujoco", "pybullet", "matplotlib"}),
    "analysis": ANYTHING,
    "cli": ANYTHING,
    "main_job": ANYTHING,
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports (relative imports resolved; `from pkg import mod` counted)."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        base = name.split(".") if is_pkg else name.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    anchor = base[:len(base) - node.level + 1]
                    mod = ".".join(anchor + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
            for t in targets:
                if t in modules and t != name:
                    graph[name].add(t)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle (a list of modules, first = last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            # a package's __init__ importing its own submodules is not a cycle through the package
            if n in m.split(".")[:-1] or m.startswith(n + "."):
                continue
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state and (c := visit(n)):
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (c := visit(m)):
            return c
    return None


def test_find_cycle_detects_a_cycle() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycles() -> None:
    graph = import_graph()
    assert "biped_planner.core.planner" in graph["biped_planner.analysis.bench"]
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph) or [])


def _part(module: str) -> str:
    """biped_planner.<part>[.module]: the table's row of a module."""
    return module.split(".")[1]


def third_party_imports(path: Path) -> set[str]:
    """The non-standard-library modules a file imports (rclpy submodules by name, other packages by root)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                 else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
        for name in names:
            root = name.split(".")[0]
            if root in sys.stdlib_module_names or root in ("__future__", "biped_planner"):
                continue
            out.add(name if root == "rclpy" else root)
    return out


def test_every_module_belongs_to_a_row_of_the_table() -> None:
    assert {_part(m) for m in import_graph() if m != "biped_planner"} == set(RULES)


def test_each_part_imports_only_the_parts_the_table_allows() -> None:
    graph = import_graph()
    for mod, deps in graph.items():
        rule = RULES.get(_part(mod)) if mod != "biped_planner" else ANYTHING
        if rule is ANYTHING:
            continue
        outside = sorted(d for d in deps if _part(d) not in rule[0])
        assert not outside, f"{mod} imports {outside}: {_part(mod)} may import only {sorted(rule[0])}"


def test_each_part_imports_only_the_libraries_the_table_allows() -> None:
    for path in PACKAGE.rglob("*.py"):
        part = _part(_module_name(path)) if path.parent != PACKAGE or path.stem != "__init__" else "cli"
        rule = RULES[part]
        if rule is ANYTHING:
            continue
        refused = sorted(n for n in third_party_imports(path) if not rule[1](n))
        assert not refused, f"{path.relative_to(PACKAGE.parent)} imports {refused} ({part}: docs/architecture.md)"


def test_core_imports_only_core() -> None:
    graph = import_graph()
    for mod, deps in graph.items():
        if mod.startswith("biped_planner.core"):
            outside = {d for d in deps if not d.startswith("biped_planner.core")}
            assert not outside, f"{mod} imports {sorted(outside)}"


def test_no_module_over_800_lines() -> None:
    long = {str(p.relative_to(PACKAGE.parent)): n for p in PACKAGE.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, f"split these (at most {MAX_MODULE_LINES} lines a module): {long}"


def test_the_documented_table_has_no_exceptions() -> None:
    text = (PACKAGE.parent / "docs" / "architecture.md").read_text()
    assert "not yet enforced" not in text
    for part in RULES:
        if part not in ("cli", "main_job"):
            assert f"`biped_planner/{part}`" in text, f"docs/architecture.md's table has no row for {part}"


def test_core_imports_no_ros() -> None:
    for path in (PACKAGE / "core").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            for n in names:
                root = n.split(".")[0]
                assert root not in {"rclpy", "rosidl_runtime_py", "mujoco", "matplotlib", "mcap"} \
                    and not root.endswith("_msgs"), f"{path.name} imports {n}"
