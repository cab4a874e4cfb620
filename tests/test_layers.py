"""The package's layers (docs/conventions.md, "Layers"): every import of the package's
own modules, at the top of a module or inside a function, goes to the same layer or a
layer before it, and the module graph has no cycle, so any function-level import could
move to the top of its module. A function-level import of the package's own modules is
allowed only where a heavy optional dependency justifies it, with a comment saying which.
"""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "rcm_drake"

#: The layers, first to last: a module may import from its own layer and the ones before.
LAYERS = ("core", "plant", "sensing", "control", "lcm", "scenario", "sim", "analysis",
          "outputs", "hardware", "studies", "cli")


def module_name(path: Path, root: Path = PACKAGE) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_modules(root: Path = PACKAGE) -> dict:
    """module name -> file, every module of the package."""
    return {module_name(p, root): p for p in sorted(root.rglob("*.py"))}


def own_imports(path: Path, modules: dict, root: Path = PACKAGE):
    """(imported module, line, is_function_level, comment on the line) for each import of
    the package's own modules in ``path``; ``from pkg import name`` counts as an import
    of the submodule pkg.name when that is a module, else of pkg."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    lines = path.read_text(encoding="utf-8").splitlines()
    here, top = module_name(path, root), root.name
    is_pkg = path.name == "__init__.py"
    found = []

    def visit(node, nested):
        for child in ast.iter_child_nodes(node):
            inner = nested or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            targets = []
            if isinstance(child, ast.Import):
                targets = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:  # relative import
                    anchor = here.split(".") if is_pkg else here.split(".")[:-1]
                    anchor = anchor[: len(anchor) - (child.level - 1)]
                    base = ".".join(anchor + ([base] if base else []))
                for alias in child.names:
                    sub = f"{base}.{alias.name}"
                    targets.append(sub if sub in modules else base)
            for t in targets:
                if t == top or t.startswith(top + "."):
                    comment = lines[child.lineno - 1].partition("#")[2].strip()
                    found.append((t, child.lineno, nested, comment))
            visit(child, inner)

    visit(tree, False)
    return found


def layer_of(module: str) -> int:
    parts = module.split(".")
    if len(parts) == 1:
        return -1  # the package root (the model folder's path): below every layer
    return LAYERS.index(parts[1])


def violations(root: Path = PACKAGE) -> list[str]:
    """Upward imports, cycles and unjustified function-level imports, as messages."""
    modules = package_modules(root)
    problems, graph = [], {m: set() for m in modules}
    for mod, path in modules.items():
        parts = mod.split(".")
        if len(parts) > 1 and parts[1] not in LAYERS:
            problems.append(f"{mod}: subpackage {parts[1]!r} is not one of the layers {LAYERS}")
            continue
        for target, line, nested, comment in own_imports(path, modules, root):
            if target not in modules:
                problems.append(f"{path.name}:{line}: {target} is not a module of the package")
                continue
            if target != mod:
                graph[mod].add(target)
            if layer_of(target) > layer_of(mod):
                problems.append(f"{mod}:{line} imports {target}: a later layer "
                                f"({LAYERS[layer_of(target)]} after {LAYERS[layer_of(mod)]})")
            if nested and "optional" not in comment:
                problems.append(f"{mod}:{line}: function-level import of {target} without a "
                                "comment naming the heavy optional dependency that justifies it")
    problems += [f"import cycle: {' -> '.join(c)}" for c in cycles(graph)]
    return problems


def cycles(graph: dict) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def strong(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                strong(w)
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
            strong(v)
    return out


def argparse_outside_cli(root: Path = PACKAGE) -> list[str]:
    """Modules outside the cli layer that import argparse: the command line's parsers and
    help texts live in rcm_drake.cli only; the library takes plain arguments."""
    found = []
    for mod, path in package_modules(root).items():
        if mod.split(".")[1:2] == ["cli"]:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or ""]
            else:
                continue
            if any(n.split(".")[0] == "argparse" for n in names):
                found.append(f"{mod}:{node.lineno} imports argparse (parsers belong in cli)")
    return found


def test_every_import_goes_to_an_earlier_layer_and_no_cycle():
    assert violations() == []


def test_only_the_cli_builds_parsers(tmp_path):
    assert argparse_outside_cli() == []
    root = _plant(tmp_path, {
        "__init__.py": "", "cli/__init__.py": "import argparse\n", "studies/__init__.py": "",
        "studies/sweep.py": "def add_arguments(p):\n    from argparse import ArgumentParser\n",
    })
    assert argparse_outside_cli(root) == [
        "rcm_drake.studies.sweep:2 imports argparse (parsers belong in cli)"]


def _plant(tmp_path: Path, files: dict) -> Path:
    root = tmp_path / "rcm_drake"
    for name, text in files.items():
        p = root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return root


def test_a_planted_upward_import_fails(tmp_path):
    root = _plant(tmp_path, {
        "__init__.py": "", "core/__init__.py": "", "plant/__init__.py": "",
        "core/checks.py": "def f():\n    from rcm_drake.plant import station\n",
        "plant/station.py": "from rcm_drake.core import checks\n",
    })
    found = violations(root)
    assert any("rcm_drake.core.checks:2 imports rcm_drake.plant.station: a later layer" in p
               for p in found), found
    assert any("import cycle" in p for p in found), found
    assert any("function-level import" in p for p in found), found


def test_a_cycle_inside_one_layer_fails_and_a_clean_tree_passes(tmp_path):
    root = _plant(tmp_path, {
        "__init__.py": "", "control/__init__.py": "",
        "control/a.py": "from rcm_drake.control.b import x\n",
        "control/b.py": "from rcm_drake.control import a\nx = 1\n",
    })
    assert violations(root) == ["import cycle: rcm_drake.control.a -> rcm_drake.control.b"]
    (root / "control/b.py").write_text("x = 1\n")
    assert violations(root) == []


@pytest.mark.parametrize("layer", LAYERS)
def test_every_layer_is_a_subpackage(layer):
    assert (PACKAGE / layer / "__init__.py").is_file()
