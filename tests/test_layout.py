"""The package's layout: a core that runs without the simulator, layers that import only the
layers below them, no import cycles, and one clear error for a missing extra."""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import cjik

PACKAGE = Path(cjik.__file__).resolve().parent

#: the layers, lowest first; a module may import its own layer's and lower layers' modules
LAYERS = (
    ("cjik.exceptions", "cjik.validation", "cjik.linalg", "cjik.optional", "cjik.testing"),
    ("cjik.model",),
    ("cjik.constraints", "cjik.control", "cjik.limits"),
    ("cjik.sensing",),  # on the model alone; below safety and teleop, which react to contacts
    ("cjik.solvers",),
    ("cjik.analysis",),
    ("cjik.integrations",),
    ("cjik.safety",),
    ("cjik.teleop",),
    ("cjik.ros",),
    ("cjik.sim",),
    ("cjik.experiments",),
    ("cjik.console",),
    ("cjik.cli",),
)

#: what a robot computer does not install (the extras)
OPTIONAL = (
    "mujoco", "matplotlib", "qpsolvers", "scipy", "tqdm", "mink", "osqp", "proxsuite",
    "quadprog", "ray", "tomllib", "tomli", "cyclonedds", "websockets",
)  # fmt: skip


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every cjik module ``path`` imports: module level, inside functions and under
    TYPE_CHECKING alike (a cycle hidden in a function or a type annotation is still one)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("cjik"))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parent + ([base] if base else []))
            if base.startswith("cjik"):
                for alias in node.names:  # `from cjik.x import y` may import module cjik.x.y
                    sub = f"{base}.{alias.name}"
                    found.add(
                        sub
                        if (PACKAGE.parent / sub.replace(".", "/")).exists()
                        or (PACKAGE.parent / (sub.replace(".", "/") + ".py")).exists()
                        else base
                    )
    return found - {name}


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    return {name: {m for m in _imports(path) if m in modules} for name, path in modules.items()}


def _layer(module: str) -> int:
    for i, layer in enumerate(LAYERS):
        if any(module == top or module.startswith(top + ".") for top in layer):
            return i
    raise AssertionError(f"{module} is in no layer: add it to LAYERS")


def test_every_layer_imports_only_the_layers_below_it():
    graph = _graph()
    wrong = [
        f"{module} (layer {_layer(module)}) imports {target} (layer {_layer(target)})"
        for module, targets in graph.items()
        if module != "cjik"  # the lazy public API names every layer (PEP 562)
        for target in targets
        if _layer(target) > _layer(module)
    ]
    assert not wrong, "\n".join(wrong)


def test_no_import_cycles():
    graph = {m: t for m, t in _graph().items() if m != "cjik"}
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    cycles: list[list[str]] = []

    def visit(module: str, stack: list[str]) -> None:
        state[module] = 1
        for target in sorted(graph.get(module, ())):
            if state.get(target) == 1:
                cycles.append(stack[stack.index(target) :] + [target])
            elif target not in state:
                visit(target, [*stack, target])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


def test_the_walk_sees_imports():
    """The checks above are not vacuous: the graph has the edges everyone knows about."""
    graph = _graph()
    assert "cjik.model.robot" in graph["cjik.constraints.insertion"]
    assert "cjik.solvers.kernel" in graph["cjik.solvers.qp"]
    assert "cjik.sim.loop" in graph["cjik.experiments.build"]
    assert len(graph) > 40


#: run in a fresh interpreter where the optional packages cannot be imported
CORE_ONLY = textwrap.dedent(
    """
    import importlib.abc, sys
    BLOCKED = {blocked!r}

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ModuleNotFoundError(f"No module named {{name!r}} (blocked)", name=name)
            return None

    sys.meta_path.insert(0, Block())
    import time
    t0 = time.perf_counter()
    import numpy as np
    import cjik
    robot = cjik.load_robot()
    results = {{}}
    for name in ("cj", "qp"):
        c = cjik.InsertionConstraint(robot)
        solver = cjik.make_solver(name, robot, c)
        q = robot.q_home.copy()
        statuses = set()
        for k in range(30):  # a paper-like step, then a saturating one every 3rd
            twist = np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0]) * (40.0 if k % 3 == 0 else 1.0)
            sol = solver.solve(q, twist, 0.025)
            statuses.add(sol.status.value)
            assert np.all(np.isfinite(sol.qdot))
            q = q + sol.qdot * 0.025
        results[name] = sorted(statuses), c.axis_distance(q)
    try:
        import cjik.sim
    except cjik.MissingExtraError as exc:
        results["sim"] = str(exc)
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    print(repr((results, loaded)))
    """
)


def test_the_core_runs_without_the_optional_packages():
    code = CORE_ONLY.format(blocked=set(OPTIONAL))
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    results, loaded = eval(done.stdout.strip().splitlines()[-1])  # noqa: S307 (our own repr)
    assert loaded == []
    for name in ("cj", "qp"):
        statuses, distance = results[name]
        assert "ok" in statuses and "limited" in statuses, statuses  # both paths ran
        assert distance < 1e-6  # and held the opening
    assert 'pip install "cjik[sim]"' in results["sim"] and "mujoco" in results["sim"]


def test_import_cjik_loads_no_optional_package():
    code = "import sys, cjik; print(sorted(m for m in sys.modules if m.split('.')[0] in %r))"
    done = subprocess.run(
        [sys.executable, "-c", code % (OPTIONAL,)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert done.stdout.strip() == "[]"


@pytest.mark.parametrize(
    "name",
    ["load_robot", "InsertionConstraint", "OpeningConstraint", "make_solver", "PoseLaw", "Status"],
)
def test_the_public_api_is_lazy_and_complete(name):
    assert name in cjik.__all__ and name in dir(cjik)
    assert getattr(cjik, name) is not None


def test_unknown_attribute():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        cjik.nope  # noqa: B018
