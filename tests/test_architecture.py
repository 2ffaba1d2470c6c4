"""The package's shape: the import graph (AST over sydebo/) has no cycles and follows the layer order,
the MuJoCo layer and the front door load no optimiser, and the planner's functions stay short."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "sydebo"

# Each layer may import its own modules and the layers before it, never one after it.
LAYERS = (
    ("model", ("errors", "config", "threads", "datafiles", "spatial", "robot", "dynamics", "kinematics", "ballistics",
               "trajectory")),
    ("scenes and symbolic", ("scenes", "symbolic", "playback")),
    ("collision", ("collision",)),
    ("trajectory optimisation", ("to",)),
    ("geometric query", ("query",)),
    ("search", ("search",)),
    ("planner", ("planner",)),
    ("simulator, records, viewer", ("sim", "records", "viz")),
    ("applications", ("sweep", "figures", "cli", "__main__")),
)
LONGEST_FUNCTION = 80  # lines, in the packages that split a pipeline into steps
SHORT_FUNCTION_PACKAGES = ("planner", "query")


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _type_checking_lines(tree: ast.AST) -> set[int]:
    """Lines inside ``if TYPE_CHECKING:`` blocks (annotation-only imports, not dependencies)."""
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            for child in node.body:
                lines.update(range(child.lineno, child.end_lineno + 1))
    return lines


def imports_of(path: Path) -> set[str]:
    """The sydebo modules a file imports (module level and inside functions; relative imports resolved;
    ``from package import name`` counts as the package, or the submodule when ``name`` is one)."""
    tree = ast.parse(path.read_text(), str(path))
    skip = _type_checking_lines(tree)
    package = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if getattr(node, "lineno", None) in skip:
            continue
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name.split(".")[0] == "sydebo")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "sydebo":
                continue
            for alias in node.names:
                candidate = f"{target}.{alias.name}"
                is_module = (PACKAGE.parent / Path(*candidate.split("."))).with_suffix(".py").exists() or \
                    (PACKAGE.parent / Path(*candidate.split(".")) / "__init__.py").exists()
                found.add(candidate if is_module else target)
    return found - {"sydebo"}


def layer_of(module: str) -> int:
    top = module.split(".")[1]
    for index, (_, members) in enumerate(LAYERS):
        if top in members:
            return index
    raise AssertionError(f"{module} belongs to no layer of tests/test_architecture.py: place it in LAYERS")


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    files = [p for p in PACKAGE.rglob("*.py") if p != PACKAGE / "__init__.py"]
    return {module_name(p): imports_of(p) for p in files}


def test_every_module_has_a_layer_and_imports_downward(graph):
    upward = []
    for module, imported in graph.items():
        for target in imported:
            if layer_of(target) > layer_of(module):
                upward.append(f"{module} ({LAYERS[layer_of(module)][0]}) imports {target} ({LAYERS[layer_of(target)][0]})")
    assert not upward, "imports against the layer order:\n" + "\n".join(sorted(upward))


def test_no_import_cycles(graph):
    def package_closure(target):  # importing sydebo.a.b runs sydebo.a first
        parts = target.split(".")
        return {".".join(parts[:k]) for k in range(2, len(parts) + 1)} & set(graph)

    edges = {m: set().union(*(package_closure(t) for t in targets)) - {m} if targets else set()
             for m, targets in graph.items()}
    # a package's own __init__ importing its submodules is not a cycle with them
    edges = {m: {t for t in ts if not (t.startswith(m + ".") or m.startswith(t + "."))} for m, ts in edges.items()}
    state, cycle = {}, []

    def visit(node, stack):
        state[node] = "open"
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == "open":
                cycle.extend(stack[stack.index(nxt):] + [nxt])
                return True
            if nxt not in state and visit(nxt, stack + [nxt]):
                return True
        state[node] = "done"
        return False

    for module in sorted(edges):
        if module not in state and visit(module, [module]):
            break
    assert not cycle, "import cycle: " + " -> ".join(cycle)


def test_the_layer_test_sees_imports():
    """The checker itself: a relative import inside a function and a TYPE_CHECKING import."""
    tree_file = PACKAGE / "spatial.py"
    assert "sydebo.robot" not in imports_of(tree_file)  # only under TYPE_CHECKING there
    assert "sydebo.robot" in imports_of(PACKAGE / "dynamics.py")
    assert "sydebo.records" in imports_of(PACKAGE / "sim" / "tracking.py")  # a function-local import


def _python(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120,
                          cwd=PACKAGE.parent).stdout


def test_the_mujoco_layer_loads_no_optimiser():
    loaded = _python("import sys, sydebo.sim; print(sorted(m for m in sys.modules if m.startswith('sydebo.')))")
    assert "sydebo.to" not in loaded and "sydebo.planner" not in loaded and "sydebo.sim.plant" in loaded


def test_the_front_door_is_lazy():
    out = _python("import sys, sydebo; print('torch' in sys.modules, sorted(sydebo.__all__))")
    assert out.split()[0] == "False", "import sydebo loaded torch"
    for name in ("load_robot", "load_scene", "plan", "Plan", "PlannerConfig", "track", "load_run"):
        assert name in out
    names = _python("import sydebo; print(sydebo.plan.__module__, sydebo.load_run.__module__, sydebo.track.__module__)")
    assert names.split()[0].startswith("sydebo.planner") and names.split()[1] == "sydebo.records"


@pytest.mark.parametrize("package", SHORT_FUNCTION_PACKAGES)
def test_pipeline_steps_are_short_functions(package):
    long = []
    for path in sorted((PACKAGE / package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > LONGEST_FUNCTION:
                    long.append(f"{path.relative_to(PACKAGE)}:{node.lineno} {node.name} ({length} lines)")
    assert not long, f"functions over {LONGEST_FUNCTION} lines:\n" + "\n".join(long)
