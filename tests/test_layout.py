"""The package's floors: no import cycle between its modules, counting imports inside functions,
and no commit hash in the package, the benchmarks' and examples' code, recipes or docs."""

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "torchrl_goalmap"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """Module → the package modules it imports anywhere in its body (functions included)."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            for t in targets:
                if t in modules and t != name:
                    graph[name].add(t)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_cycle_finder_finds_a_planted_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle_between_package_modules():
    graph = import_graph()
    # A package's __init__ re-exports its modules; a module importing a sibling through the
    # package would close a cycle through the __init__ and is caught the same way.
    assert len(graph) > 30
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph))


HASH = re.compile(r"\b[0-9a-f]{7,40}\b")


def test_no_commit_hash_in_code_recipes_or_docs():
    files = [
        *PACKAGE.rglob("*.py"),
        *(ROOT / "benchmarks").glob("*.py"),
        *(ROOT / "examples").glob("*.py"),
        *(ROOT / "recipes").glob("*.yaml"),
        ROOT / "README.md",
        *(ROOT / "docs").glob("*.md"),
    ]
    found = []
    for f in files:
        for word in HASH.findall(f.read_text()):
            if re.search(r"[a-f]", word) and re.search(r"[0-9]", word):
                found.append(f"{f.relative_to(ROOT)}: {word}")
    assert not found, found


# Where a whole recipe may be read: the recipe's own module, the use cases and the CLI.
RECIPE_FLOORS = ("torchrl_goalmap.config", "torchrl_goalmap.workflows", "torchrl_goalmap.cli")


def recipe_readers(modules: dict[str, Path]) -> list[str]:
    """Functions outside the recipe floors that take a ``recipe`` (by name or annotation), and
    modules there that import ``Recipe``."""
    found = []
    for name, path in modules.items():
        if name.startswith(RECIPE_FLOORS) or name == "torchrl_goalmap.__main__":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and any(a.name == "Recipe" for a in node.names):
                found.append(f"{name} imports Recipe")
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                args = node.args
                for a in [*args.posonlyargs, *args.args, *args.kwonlyargs]:
                    note = ast.unparse(a.annotation) if a.annotation else ""
                    if a.arg == "recipe" or "Recipe" in note:
                        found.append(f"{name}.{node.name}({a.arg})")
    return found


def test_nothing_below_the_workflows_takes_a_recipe(tmp_path):
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    assert recipe_readers(modules) == []
    # the check finds a planted reader
    planted = tmp_path / "planted.py"
    planted.write_text("def build(recipe):\n    return recipe.env\n")
    assert recipe_readers({"torchrl_goalmap.envs.planted": planted}) == [
        "torchrl_goalmap.envs.planted.build(recipe)"
    ]
