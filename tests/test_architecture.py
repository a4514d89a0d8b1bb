"""The layer order of docs/architecture.md, checked on the source: every casmm module imports, and
no module imports one of a higher layer (function-level imports included), the packages form no
cycle, and the CLI finds its commands without importlib (so ``casmm.cli`` and ``casmm.commands``
cannot hide a cycle)."""

import ast
import importlib
from pathlib import Path

import pytest

import casmm

PKG = Path(casmm.__file__).resolve().parent

#: The layers, lowest first: a module may import its own layer and the ones before it.
#: Names are the first component below ``casmm`` (a module or a subpackage).
LAYERS = (
    ("base", {"params", "errors", "modes", "_validate", "_documents", "_linalg", "compiled", "steplib", "store"}),
    ("model", {"model"}),
    ("scenario", {"scenario"}),
    ("control", {"control"}),
    ("loop", {"loop"}),
    ("engine | export | theory", {"engine", "export", "theory"}),
    ("design", {"design"}),
    ("sweep", {"sweep"}),
    ("report", {"report"}),
    ("commands/cli", {"commands", "cli", "__main__"}),
)

#: ``casmm`` itself (the package face) re-exports up to the loop.
FACE = {"": "loop"}

LAYER_OF = {name: i for i, (_, names) in enumerate(LAYERS) for name in names}
LAYER_OF.update({name: [label for label, _ in LAYERS].index(label) for name, label in FACE.items()})


def _modules():
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).with_suffix("")
        parts = [p for p in rel.parts if p != "__init__"]
        yield ".".join(["casmm", *parts]), path, path.name == "__init__.py"


MODULES = list(_modules())


def _where(path: Path, line: int) -> str:
    return f"{path.relative_to(PKG.parent) if path.is_relative_to(PKG.parent) else path}:{line}"


def _unit(module: str) -> str:
    """The layer unit of a dotted casmm module name: its first component below casmm."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _imports(module: str, path: Path, is_pkg: bool):
    """Every casmm module ``path`` imports (at any depth of the file), as dotted names."""
    tree = ast.parse(path.read_text(), str(path))
    package = module if is_pkg else module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            yield node.lineno, name
            for alias in node.names:  # "from casmm.loop import sampled" imports a submodule
                yield node.lineno, f"{name}.{alias.name}"


def _casmm_imports(module, path, is_pkg):
    for line, name in _imports(module, path, is_pkg):
        if name == "casmm" or name.startswith("casmm."):
            yield line, name


def test_layers_are_explicit_for_every_module():
    unknown = sorted({_unit(m) for m, _, _ in MODULES} - set(LAYER_OF))
    assert not unknown, f"add these to LAYERS in tests/test_architecture.py: {unknown}"


@pytest.mark.parametrize("module", [m for m, _, _ in MODULES])
def test_every_module_imports(module):
    importlib.import_module(module)


def test_no_module_imports_a_higher_layer():
    bad = []
    for module, path, is_pkg in MODULES:
        mine = LAYER_OF.get(_unit(module))
        for line, name in _casmm_imports(module, path, is_pkg):
            theirs = LAYER_OF.get(_unit(name))
            if mine is not None and theirs is not None and theirs > mine:
                bad.append(f"{_where(path, line)} ({LAYERS[mine][0]}) imports {name} "
                           f"({LAYERS[theirs][0]})")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def _graph(nodes_of):
    graph = {}
    for module, path, is_pkg in MODULES:
        src = nodes_of(module)
        if src is None:
            continue
        for _, name in _casmm_imports(module, path, is_pkg):
            dst = nodes_of(name)
            if dst is not None and dst != src:
                graph.setdefault(src, set()).add(dst)
    return graph


def _cycle(graph):
    """One cycle of ``graph`` as a list of nodes, or None."""
    state, stack = {}, []

    def visit(n):
        state[n] = "open"
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == "open":
                return stack[stack.index(m):] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        state[n] = "done"
        stack.pop()
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def test_packages_form_no_cycle():
    graph = _graph(lambda name: _unit(name) or None)
    assert _cycle(graph) is None, f"package import cycle: {' -> '.join(_cycle(graph))}"


def test_cli_and_commands_form_no_cycle():
    known = {m for m, _, _ in MODULES}

    def node(name):
        while name and name not in known:
            name = name.rpartition(".")[0]
        return name if name and _unit(name) in ("cli", "commands") else None

    graph = _graph(node)
    assert _cycle(graph) is None, f"import cycle: {' -> '.join(_cycle(graph))}"
    assert not any("casmm.cli" in deps for src, deps in graph.items() if src.startswith("casmm.commands"))


def test_no_import_discovery():
    """Modules are imported by name (an importlib/pkgutil loop would hide cycles from the checks above)."""
    bad = []
    for module, path, is_pkg in MODULES:
        for line, name in _imports(module, path, is_pkg):
            if name == "pkgutil" or name.startswith("pkgutil.") or name in ("importlib.import_module",
                                                                             "importlib.__import__"):
                bad.append(f"{_where(path, line)} {name}")
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and (getattr(node.func, "attr", None) == "import_module"
                                               or getattr(node.func, "id", None) == "__import__"):
                bad.append(f"{_where(path, node.lineno)} dynamic import")
    assert not bad, "\n".join(bad)


def test_cli_lists_every_command_module():
    from casmm import cli

    on_disk = {p.stem for p in (PKG / "commands").glob("*.py") if not p.stem.startswith("_")}
    assert {m.__name__.rsplit(".", 1)[1] for m in cli.COMMANDS} == on_disk


def test_studies_only_orchestrate():
    """studies/*.py set no module state at run time (no ``global``) and edit no ``sys.path``."""
    bad = []
    for path in sorted((PKG.parent / "studies").glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Global):
                bad.append(f"{path.name}:{node.lineno} global {', '.join(node.names)}")
            if isinstance(node, ast.Attribute) and node.attr == "path" and getattr(node.value, "id", "") == "sys":
                bad.append(f"{path.name}:{node.lineno} sys.path")
    assert not bad, "\n".join(bad)
