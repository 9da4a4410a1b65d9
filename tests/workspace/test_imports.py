"""The workspace's import rules, read from the source: every package declares what it imports in
its pyproject.toml, the packages form no cycle, no module cycle exists inside a package, and no
node imports another service's node (a node is a deployment unit; what it shares lives in a
library package: messages, geometry, runtime, or the service's core modules)."""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class Package:
    name: str  # distribution name, e.g. stereogrid-grid
    root: Path  # folder holding the package's stereogrid/ tree
    declared: set[str]
    modules: dict[str, Path] = field(default_factory=dict)  # dotted name -> file


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _requirement_name(req: str) -> str:
    return _normalise(re.split(r"[<>=!~;\[ ]", req.strip(), maxsplit=1)[0])


def _packages() -> dict[str, Package]:
    root = tomllib.loads((ROOT / "pyproject.toml").read_text())
    out = {}
    for pattern in root["tool"]["uv"]["workspace"]["members"]:
        for folder in sorted(ROOT.glob(pattern)):
            meta = tomllib.loads((folder / "pyproject.toml").read_text())["project"]
            src = folder / "src" if (folder / "src").is_dir() else folder
            reqs = meta.get("dependencies", []) + [
                r for extra in meta.get("optional-dependencies", {}).values() for r in extra
            ]
            pkg = Package(_normalise(meta["name"]), src, {_requirement_name(r) for r in reqs})
            for path in sorted((src / "stereogrid").rglob("*.py")):
                if path.name.endswith("_pb2.py"):
                    continue
                rel = path.relative_to(src).with_suffix("")
                parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
                pkg.modules[".".join(parts)] = path
            out[pkg.name] = pkg
    return out


PACKAGES = _packages()
OWNER = {m: p.name for p in PACKAGES.values() for m in p.modules}
# the generated protobuf modules belong to the proto package
OWNER["stereogrid.v1"] = "stereogrid-proto"
# a service is a package under services/; runtime.node is the base class every node builds on
SERVICES = {
    m for p in PACKAGES.values() if p.root.parent.parent.name == "services" for m in p.modules
    if m.count(".") == 1
}  # fmt: skip
DISTRIBUTIONS = {
    k: {_normalise(d) for d in v} for k, v in importlib.metadata.packages_distributions().items()
}


def _imports(path: Path, module: str) -> list[tuple[str, bool]]:
    """(imported module, at module level) for each import in a file; relative ones resolved."""
    tree = ast.parse(path.read_text(), str(path))
    top = {id(n) for n in tree.body}
    for node in tree.body:  # `if TYPE_CHECKING:` blocks count as module level
        if isinstance(node, ast.If | ast.Try):
            top |= {id(n) for n in ast.walk(node)}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, id(node) in top) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
                base = ".".join(pkg[: len(pkg) - node.level + 1] + ([base] if base else []))
            out.append((base, id(node) in top))
            # `from stereogrid.grid import node` imports the module stereogrid.grid.node
            out += [
                (f"{base}.{a.name}", id(node) in top)
                for a in node.names
                if f"{base}.{a.name}" in OWNER
            ]
    return out


def _owner(module: str) -> str | None:
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in OWNER:
            return OWNER[".".join(parts[:n])]
    return None


def _distributions(module: str) -> set[str]:
    top = module.split(".")[0]
    if top == "stereogrid":
        owner = _owner(module)
        return {owner} if owner else set()
    if top in sys.stdlib_module_names or top == "__future__":
        return set()
    if top in DISTRIBUTIONS:
        return DISTRIBUTIONS[top]
    try:  # a wheel without top_level.txt: its module is named after it
        return {_normalise(importlib.metadata.distribution(top).metadata["Name"])}
    except importlib.metadata.PackageNotFoundError:
        return {f"<no installed distribution provides {top}>"}


def test_every_package_declares_what_it_imports():
    missing = []
    for pkg in PACKAGES.values():
        for module, path in pkg.modules.items():
            for imported, _ in _imports(path, module):
                dists = _distributions(imported)
                if dists and pkg.name not in dists and not (dists & pkg.declared):
                    missing.append(
                        f"{path.relative_to(ROOT)}: imports {imported} ({' or '.join(sorted(dists))}), not declared by {pkg.name}"
                    )
    assert not missing, "undeclared imports:\n" + "\n".join(sorted(set(missing)))


def test_the_workspace_packages_form_no_cycle():
    graph = {p.name: {d for d in p.declared if d in PACKAGES} for p in PACKAGES.values()}
    assert not _cycles(graph), f"package cycles: {_cycles(graph)}"


def test_no_module_imports_form_a_cycle():
    graph: dict[str, set[str]] = {}
    for pkg in PACKAGES.values():
        for module, path in pkg.modules.items():
            graph[module] = {
                m for imported, top in _imports(path, module) if top
                for m in [imported] if m in OWNER and m != module and not module.startswith(m + ".")
            }  # fmt: skip
    assert not _cycles(graph), f"module cycles (module-level imports): {_cycles(graph)}"


# Imports that break the rule today, each to go when its code moves (a ratchet: the list may only
# shrink; an entry that no longer breaks the rule fails the test until it is removed).
KNOWN_NODE_IMPORTS: set[str] = set()  # none left


def test_no_node_imports_another_services_node():
    wrong = set()
    for pkg in PACKAGES.values():
        for module, path in pkg.modules.items():
            for imported, _ in _imports(path, module):
                service = imported.rsplit(".", 1)[0]
                outside = module != service and not module.startswith(service + ".")
                if imported.endswith(".node") and service in SERVICES and outside:
                    wrong.add(f"{path.relative_to(ROOT)} imports {imported}")
    new, gone = sorted(wrong - KNOWN_NODE_IMPORTS), sorted(KNOWN_NODE_IMPORTS - wrong)
    assert not new, "node modules imported from outside their service:\n" + "\n".join(new)
    assert not gone, "no longer imported (take them off KNOWN_NODE_IMPORTS):\n" + "\n".join(gone)


def test_the_checks_see_what_they_check():
    # the rules above would pass on an empty workspace: show that they read the real one
    assert {"stereogrid-grid", "stereogrid-messages", "stereogrid-runtime"} <= set(PACKAGES)
    grid_node = PACKAGES["stereogrid-grid"].modules["stereogrid.grid.node"]
    seen = {m for m, _ in _imports(grid_node, "stereogrid.grid.node")}
    assert "stereogrid.messages.codec" in seen and "numpy" in seen
    assert _distributions("cv2") & {"opencv-python-headless", "opencv-python"}
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Each strongly connected component of more than one node (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out = []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)
