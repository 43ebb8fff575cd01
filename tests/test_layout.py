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


# Private names of other libraries the package reads on purpose, each with why: none is TorchRL's.
FOREIGN_PRIVATE_OK = {
    "_exit": "os._exit: a collector worker that reported its env's failure ends at once",
    "_fields": "a namedtuple's public field list",
    "_asdict": "a namedtuple's public conversion",
    # gymnasium-robotics' MujocoRobotEnv has no public way to set a state and re-read it
    "_utils": "gymnasium-robotics' MuJoCo helpers",
    "_mujoco": "gymnasium-robotics' MuJoCo module",
    "_step_callback": "gymnasium-robotics' post-step hook",
    "_get_obs": "gymnasium-robotics' observation",
    "_set_action": "gymnasium-robotics' action hook",
    "_version": "torch.Tensor's in-place version counter (autograd's): the planner's cache key",
}


def _private_names_used(tree: ast.AST) -> dict[str, int]:
    """Each ``x._name`` read or called (not dunder), with a line where it occurs."""
    used = {}
    for node in ast.walk(tree):
        name = None
        if isinstance(node, ast.Attribute):
            name = node.attr
        elif (  # getattr(x, "_name"), hasattr(x, "_name")
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in ("getattr", "hasattr", "setattr")
            and len(node.args) > 1
            and isinstance(node.args[1], ast.Constant)
            and isinstance(node.args[1].value, str)
        ):
            name = node.args[1].value
        if name and re.fullmatch(r"_[a-z]\w*", name) and not name.endswith("__"):
            used.setdefault(name, node.lineno)
    return used


def _private_names_defined(trees) -> set[str]:
    """The private names a set of modules defines: functions, classes, and attributes or
    variables they assign."""
    out = set()
    for tree in trees:
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                out.add(node.name)
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
                out.add(node.attr)
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                out.add(node.id)
            elif isinstance(node, ast.arg):
                out.add(node.arg)
    return {n for n in out if n.startswith("_")}


def _torchrl_private_names() -> set[str]:
    import tensordict
    import torchrl

    names = set()
    for root in (Path(torchrl.__file__).parent, Path(tensordict.__file__).parent):
        for path in root.rglob("*.py"):
            text = path.read_text(errors="replace")
            names.update(re.findall(r"def (_[a-z]\w*)", text))
            names.update(re.findall(r"\.(_[a-z]\w*)\s*=[^=]", text))
    return names


def private_torchrl_uses(package: Path, torchrl_names: set[str]) -> list[str]:
    """``file:line name`` for each private TorchRL or tensordict name ``package`` reads that it
    does not define itself."""
    trees = {p: ast.parse(p.read_text()) for p in sorted(package.rglob("*.py"))}
    own = _private_names_defined(trees.values())
    return [
        f"{path.relative_to(package.parent)}:{line} {name}"
        for path, tree in trees.items()
        for name, line in _private_names_used(tree).items()
        if name in torchrl_names and name not in own and name not in FOREIGN_PRIVATE_OK
    ]


def test_the_private_scan_finds_a_planted_private_torchrl_access(tmp_path):
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "m.py").write_text(
        "def f(buffer, env, c):\n"
        "    return buffer._storage, env.base_env._env, buffer.storage, getattr(c, '_policy')\n"
    )
    found = private_torchrl_uses(package, _torchrl_private_names())
    assert sorted(f.split()[-1] for f in found) == ["_env", "_policy", "_storage"]


def test_the_package_reads_no_private_torchrl_attribute():
    """TorchRL's private attributes change without notice: the package reads its public API
    and owns what TorchRL has no public way to do (HER's episode ranges)."""
    found = private_torchrl_uses(ROOT / "torchrl_goalmap", _torchrl_private_names())
    assert not found, "private TorchRL/tensordict names read:\n" + "\n".join(found)
