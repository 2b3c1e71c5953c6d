"""The shape of the code: layers import only downwards, functions stay short (60 lines, their
docstrings aside), public modules declare what they export."""

from __future__ import annotations

import ast

import pytest

from conftest import LAYERS, ROOT, layer_modules

MAX_LINES = 60
#: Functions allowed to be longer, and why: each is one list of equations or one symbolic
#: problem written out in the order of its docstring, which splitting would only scatter.
LONG_ALLOWED = {
    ("plant/model.py", "_equations"): "the plant's equation list, component by component",
}


def _modules():
    return layer_modules(with_init=True)


def _imports(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            yield node.module
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names)


@pytest.mark.parametrize(("layer", "path"), list(_modules()),
                         ids=lambda v: v if isinstance(v, str) else v.name)
def test_a_layer_imports_only_itself_and_the_layers_below(layer, path):
    below = LAYERS[: LAYERS.index(layer) + 1]
    for name in _imports(ast.parse(path.read_text())):
        parts = name.split(".")
        assert parts[0] not in LAYERS, f"{path.name} imports {name}: use torqueshape.{name}"
        if parts[0] == "torqueshape" and len(parts) > 1:
            assert parts[1] in below, f"{layer}/{path.name} imports the higher layer {name}"


def _length(node: ast.FunctionDef) -> int:
    """Lines of a function, its docstring left out (numpydoc sections are not logic)."""
    n = node.end_lineno - node.lineno + 1
    first = node.body[0]
    if isinstance(first, ast.Expr) and isinstance(getattr(first, "value", None), ast.Constant) \
            and isinstance(first.value.value, str):
        n -= first.end_lineno - first.lineno + 1
    return n


def test_no_function_is_longer_than_the_limit_outside_the_allow_list():
    long = []
    for layer, path in _modules():
        rel = f"{layer}/{path.name}"
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = _length(node)
                if n > MAX_LINES and (rel, node.name) not in LONG_ALLOWED:
                    long.append(f"{rel}:{node.lineno} {node.name} ({n} lines)")
    assert not long, "functions over 60 lines: " + ", ".join(long)


def test_the_allow_list_names_functions_that_exist_and_are_long():
    for (rel, name), why in LONG_ALLOWED.items():
        tree = ast.parse((ROOT / rel).read_text())
        (node,) = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == name]
        assert _length(node) > MAX_LINES, (rel, name, why)


@pytest.mark.parametrize(("layer", "path"), [m for m in _modules() if m[1].name != "__init__.py"],
                         ids=lambda v: v if isinstance(v, str) else v.name)
def test_every_public_function_and_class_is_exported(layer, path):
    tree = ast.parse(path.read_text())
    exported = None
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "__all__"
                                                for t in node.targets):
            exported = {e.value for e in node.value.elts}
    public = {n.name for n in tree.body
              if isinstance(n, (ast.FunctionDef, ast.ClassDef)) and not n.name.startswith("_")}
    if not public:
        return
    assert exported is not None, f"{layer}/{path.name} has no __all__"
    assert public <= exported, f"{layer}/{path.name}: not in __all__: {sorted(public - exported)}"
    module = __import__(f"torqueshape.{layer}.{path.stem}", fromlist=["_"])
    assert all(hasattr(module, n) for n in exported), f"{layer}/{path.name}: __all__ names a ghost"
