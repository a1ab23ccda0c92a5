"""The package's import graph: no circles, and imports at the top of modules except behind the
documented boundaries (ARCHITECTURE.md, "Imports")."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "spdpose"
#: Imported inside functions anywhere: optional extras (torch, ray) and the slow ONNX editor.
OPTIONAL = ("torch", "torchvision", "ray", "onnx")
#: Imported inside the command functions only, so `spdpose --help` and usage errors do not
#: load Open3D, the ONNX editor or PyTorch.
HEAVY = ("spdpose.pipeline.jobs", "spdpose.pipeline.predictor", "spdpose.batch.runner",
         "spdpose.batch.ray_engine", "spdpose.synth", "spdpose.bench", "spdpose.train",
         "spdpose.models.quantize",
         # the geometric detector: Open3D, 0.75 s to import
         "spdpose.detect.default")


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        yield name, ast.parse(path.read_text())


def _targets(node):
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if node.level:
        return []
    return [node.module, *(f"{node.module}.{a.name}" for a in node.names)]


def _inner_imports(tree):
    """Imports inside functions that are not in a try block (a guarded optional import)."""
    found = []

    def visit(node, in_function, in_try):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import | ast.ImportFrom) and in_function and not in_try:
                found.append(child)
            visit(child, in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef),
                  in_try or isinstance(child, ast.Try))

    visit(tree, False, False)
    return found


def test_no_import_circles():
    modules = dict(_modules())
    graph = {name: {t for node in tree.body if isinstance(node, ast.Import | ast.ImportFrom)
                    for t in _targets(node) if t in modules and t != name}
             for name, tree in modules.items()}
    # Tarjan's strongly connected components, iteratively
    index, low, on_stack, stack, circles, counter = {}, {}, set(), [], [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        top = stack.pop()
                        on_stack.discard(top)
                        component.append(top)
                        if top == node:
                            break
                    if len(component) > 1:
                        circles.append(sorted(component))
            elif child not in index:
                index[child] = low[child] = counter[0]
                counter[0] += 1
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph[child]))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    assert circles == []


def test_imports_inside_functions_only_behind_the_boundaries():
    misplaced = []
    for name, tree in _modules():
        for node in _inner_imports(tree):
            targets = _targets(node)
            if any(t.split(".")[0] in OPTIONAL for t in targets):
                continue
            if name.startswith("spdpose.commands") and any(
                    t == h or t.startswith(h + ".") for t in targets for h in HEAVY):
                continue
            misplaced.append(f"{name}:{node.lineno} {targets[0]}")
    assert misplaced == []
