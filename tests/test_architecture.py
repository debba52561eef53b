"""The layers of docs/architecture.md: no import runs from a lower layer to a higher one, and
no two modules import each other (directly or round a longer circle), counting imports inside
functions too (imports for the type checker only are not counted). Parsed from the source
(AST), so it needs nothing installed."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("wmrf_env", "baselines", "training")

# Bottom to top; a module may import modules of its own layer or of layers below.
# The first matching prefix names a module's layer (longest prefixes first in each entry).
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("base", ("wmrf_env._validation", "wmrf_env._io", "wmrf_env._jobs", "wmrf_env._compiled")),
    (
        "physics",
        (
            "wmrf_env.params",
            "wmrf_env.formation",
            "wmrf_env.dynamics",
            "wmrf_env.disturbances",
            "wmrf_env.trajectories",
            "wmrf_env.stats",
            "wmrf_env.comm",
        ),
    ),
    ("robots", ("wmrf_env.robots",)),
    ("config", ("wmrf_env.config",)),
    ("interface", ("wmrf_env.interface",)),
    ("engine", ("wmrf_env.engine",)),
    (
        "envs",
        (
            "wmrf_env.envs",
            "wmrf_env.render",
            "wmrf_env.vector",
            "wmrf_env.formation_v0",
            "wmrf_env.formation_v1",
            "wmrf_env.formation_v2",
            "wmrf_env.__init__",
        ),
    ),
    ("controllers", ("baselines",)),
    ("views", ("wmrf_env.sb3", "wmrf_env.residual", "wmrf_env.loop", "wmrf_env.wrappers")),
    ("training", ("training",)),
    ("bench", ("wmrf_env.bench",)),
    ("cli", ("wmrf_env.cli",)),
]
LOWER_FLOORS = ("base", "physics", "robots", "config", "interface", "engine", "envs")


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts)


def layer_of(mod: str) -> int:
    best = (-1, -1)
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if mod == p or mod.startswith(p + "."):
                best = max(best, (len(p), i))
    if best[1] < 0:
        raise AssertionError(f"module {mod} has no layer in LAYERS: add it")
    return best[1]


def _is_type_checking(test: ast.expr) -> bool:
    """``if TYPE_CHECKING:`` or ``if typing.TYPE_CHECKING:`` (and nothing else)."""
    if isinstance(test, ast.Name):
        return test.id == "TYPE_CHECKING"
    return isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"


def internal_imports(path: Path, module: str | None = None) -> set[str]:
    """Project modules imported anywhere in ``path`` (top level or inside functions);
    ``module`` is its dotted name (default: from its place in the repository)."""
    tree = ast.parse(path.read_text(), str(path))
    # imports for the type checker only (``if TYPE_CHECKING:``) do not run: not counted
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            node.body = []
    package = (module or module_name(path)).split(".")
    package = package[:-1] if package[-1] != "__init__" else package[:-1]
    out: set[str] = set()
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolved against the module's package
                base = package[: len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # "from pkg import mod" may name a submodule: count the deepest module that exists
            names = [mod]
            for a in node.names:
                full = f"{mod}.{a.name}"
                if resolve(full) is not None:
                    names.append(full)
        elif isinstance(node, ast.Call) and ast.unparse(node.func).endswith("import_module"):
            if node.args and isinstance(node.args[0], ast.Constant):
                names = [str(node.args[0].value)]
        for n in names:
            r = resolve(n)
            if r is not None:
                out.add(r)
    return out


def resolve(name: str) -> str | None:
    if name.split(".")[0] not in PACKAGES:
        return None
    p = ROOT.joinpath(*name.split("."))
    if p.with_suffix(".py").exists():
        return name
    if (p / "__init__.py").exists():
        return name + ".__init__"
    return None


def graph() -> dict[str, set[str]]:
    g = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            g[module_name(path)] = internal_imports(path)
    return g


def test_every_module_has_a_layer():
    for mod in graph():
        layer_of(mod)


def test_no_import_from_a_lower_layer_to_a_higher_one():
    bad = []
    for mod, deps in graph().items():
        for dep in deps:
            if layer_of(dep) > layer_of(mod):
                bad.append(
                    f"{mod} ({LAYERS[layer_of(mod)][0]}) imports {dep} ({LAYERS[layer_of(dep)][0]})"
                )
    assert not bad, "\n".join(sorted(bad))


def test_lower_floors_import_no_controller_training_bench_or_cli():
    lower = {n for n, _ in LAYERS[: len(LOWER_FLOORS)]}
    assert lower == set(LOWER_FLOORS)
    for mod, deps in graph().items():
        if LAYERS[layer_of(mod)][0] in LOWER_FLOORS:
            for dep in deps:
                assert not dep.startswith(("baselines", "training", "wmrf_env.bench")), (mod, dep)
                assert dep != "wmrf_env.cli", mod


def find_cycle(g: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``g`` (a package importing its own ``__init__`` is no circle)."""
    WHITE, GREY, BLACK = 0, 1, 2
    colour = dict.fromkeys(g, WHITE)
    stack: list[str] = []

    def visit(u: str) -> list[str] | None:
        colour[u] = GREY
        stack.append(u)
        for v in sorted(g.get(u, ())):
            if v not in colour:
                continue
            if colour[v] == GREY:
                return stack[stack.index(v) :] + [v]
            if colour[v] == WHITE:
                c = visit(v)
                if c:
                    return c
        stack.pop()
        colour[u] = BLACK
        return None

    for u in sorted(g):
        if colour[u] == WHITE:
            c = visit(u)
            if c:
                return c
    return None


def _without_package_inits(g: dict[str, set[str]]) -> dict[str, set[str]]:
    # a package __init__ that re-exports its submodules is imported by them implicitly
    # (Python runs it first); only explicit module-to-module imports are checked
    return {m: {d for d in deps if not d.endswith(".__init__")} for m, deps in g.items()}


def test_no_import_circle():
    cycle = find_cycle(_without_package_inits(graph()))
    assert cycle is None, " -> ".join(cycle or [])


def test_the_import_reader_sees_relative_runtime_and_dynamic_imports(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(
        "from typing import TYPE_CHECKING\n"
        "from .bench import runner\n"
        "if not TYPE_CHECKING:\n    import baselines.policy\n"
        "if TYPE_CHECKING:\n    import training.train\n"
        "import importlib\nimportlib.import_module('wmrf_env.cli')\n"
    )
    found = internal_imports(probe, module="wmrf_env.probe")
    assert {"wmrf_env.bench.runner", "baselines.policy", "wmrf_env.cli"} <= found
    assert "training.train" not in found  # for the type checker only


def test_checker_finds_a_circle_and_an_upward_import():
    # the oracle of the two tests above: a made-up graph with a known circle
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}
    assert find_cycle(g) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None
    assert layer_of("wmrf_env.engine") < layer_of("baselines.policy") < layer_of("wmrf_env.cli")
    with pytest.raises(AssertionError):
        layer_of("somewhere.else")
