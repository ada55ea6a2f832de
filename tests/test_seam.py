"""The sim-to-real seam and the layering (docs/architecture.md): what each package may import.

Robot-side code (``bridge/``, ``runtime/``, ``policies/``) and ``learning/`` never import ``cosim``
or ``mujoco``; the robot side never imports ``learning``; nodes never subscribe to ``sim/**``;
only the expert policy reads the privileged ``oracle/dock_pose``; DVDP's model file and the
baselines share layers without importing each other; nothing pickles anything.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import json
import subprocess
import sys
from pathlib import Path

import pytest

from bridge.node import Node
from bridge.transport import resolve_key

REPO = Path(__file__).resolve().parents[1]
ROBOT_SIDE = ("policies", "bridge", "runtime")
#: package -> the top-level modules it must never import (the "Packages" table of the contract)
LAYERS = {
    "bridge": ("cosim", "mujoco", "runtime", "policies", "learning"),
    "runtime": ("cosim", "mujoco", "policies", "learning"),
    "policies": ("cosim", "mujoco", "runtime", "learning"),
    "learning": ("cosim", "mujoco", "runtime"),
    "robots": ("cosim", "bridge", "runtime", "policies", "learning"),
}
#: module (or package prefix) -> modules it must not import: shared layers, not each other
SEPARATE = {
    "policies.dvdp.modeling_dvdp": ("policies.baselines",),
    "policies.baselines": ("policies.dvdp.modeling_dvdp", "policies.dvdp"),
}
#: what the baselines may take from policies.dvdp
BASELINE_MAY_USE = ("policies.dvdp.layers", "policies.dvdp.encoders", "policies.dvdp.configuration_dvdp")
PICKLERS = ("pickle", "cPickle", "_pickle", "dill", "cloudpickle", "joblib", "shelve", "marshal")


def _py_files(*packages: str) -> list[Path]:
    files = [p for pkg in packages for p in sorted((REPO / pkg).rglob("*.py"))]
    assert files, f"no sources found under {packages}"
    return files


def _module_name(path: Path) -> str:
    return ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")


def _imported_modules(tree: ast.AST, module: str | None = None) -> list[tuple[int, str]]:
    """Every module name an AST imports, statically or via importlib.import_module/__import__ literals.

    Relative imports are resolved when the importing ``module``'s dotted name is given (a package's
    ``__init__`` as ``package.__init__``), and skipped otherwise.
    """
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.ImportFrom) and node.level > 0 and module is not None:
            base = module.split(".")[: -node.level]
            target = ".".join(base + ([node.module] if node.module else []))
            found.append((node.lineno, target))
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
            if name in ("import_module", "__import__") and isinstance(node.args[0].value, str):
                found.append((node.lineno, node.args[0].value))
    return found


def _top(module: str) -> str:
    return module.split(".", 1)[0]


def _layer_violations(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in ``path`` that its package's rules forbid."""
    module = _module_name(path)
    if path.name == "__init__.py":
        module += ".__init__"  # relative imports in a package's __init__ resolve from the package
    imported = _imported_modules(ast.parse(path.read_text(), filename=str(path)), module)
    name = module.removesuffix(".__init__")
    bad = [(line, m) for line, m in imported if _top(m) in LAYERS.get(_top(name), ())]
    for owner, forbidden in SEPARATE.items():
        if name == owner or name.startswith(owner + "."):
            for line, m in imported:
                if any(m == f or m.startswith(f + ".") for f in forbidden) and not (
                    owner == "policies.baselines" and m.startswith(BASELINE_MAY_USE)
                ):
                    bad.append((line, m))
    return bad


@pytest.mark.parametrize("path", _py_files(*LAYERS), ids=lambda p: str(p.relative_to(REPO)))
def test_each_package_imports_only_what_its_layer_allows(path):
    bad = _layer_violations(path)
    assert not bad, f"{path.relative_to(REPO)} imports {bad}"


def test_layer_check_catches_what_it_claims_to(tmp_path, monkeypatch):
    """The checker itself: forbidden imports, relative ones included, are found; allowed ones are not."""
    fake = tmp_path / "repo"
    cases = {
        "policies/x.py": ("from learning.data import Sample\nimport bridge.node\n", ["learning.data"]),
        "runtime/y.py": ("import cosim.run.graph\nfrom bridge import transport\n", ["cosim.run.graph"]),
        "policies/dvdp/modeling_dvdp.py": (
            "from ..baselines import pvn3d\nfrom .layers import mlp\n",
            ["policies.baselines"],
        ),
        "policies/baselines/z.py": (
            "from policies.dvdp.modeling_dvdp import DVDPEncoder\nfrom policies.dvdp.layers import mlp\n",
            ["policies.dvdp.modeling_dvdp"],
        ),
        "learning/w.py": ("from policies.checkpoint import load_checkpoint\n", []),
    }
    monkeypatch.setattr(sys.modules[__name__], "REPO", fake)
    for rel, (src, expect) in cases.items():
        path = fake / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(src)
        assert [m for _, m in _layer_violations(path)] == expect, rel


def test_ast_check_catches_the_forms_it_claims_to():
    src = "import mujoco\nfrom cosim.sim.world import World\nimportlib.import_module('cosim.sim.scenes')\n"
    src += "from . import x\n"
    assert [m for _, m in _imported_modules(ast.parse(src))] == [
        "mujoco",
        "cosim.sim.world",
        "cosim.sim.scenes",
    ]


@pytest.mark.parametrize(
    "path",
    _py_files("bridge", "cosim", "policies", "runtime", "learning"),
    ids=lambda p: str(p.relative_to(REPO)),
)
def test_nothing_pickles(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    bad = [(line, m) for line, m in _imported_modules(tree) if _top(m) in PICKLERS]
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            for kw in node.keywords:
                if kw.arg == "allow_pickle" and not (
                    isinstance(kw.value, ast.Constant) and kw.value.value is False
                ):
                    bad.append((node.lineno, "allow_pickle"))
            fn = node.func
            if isinstance(fn, ast.Attribute) and fn.attr == "load" and getattr(fn.value, "id", "") == "torch":
                safe = any(
                    kw.arg == "weights_only" and isinstance(kw.value, ast.Constant) and kw.value.value is True
                    for kw in node.keywords
                )
                if not safe:
                    bad.append((node.lineno, "torch.load without weights_only=True"))
    assert not bad, f"{path.relative_to(REPO)}: {bad}"


@pytest.mark.process
def test_importing_the_robot_side_pulls_in_neither_cosim_nor_mujoco():
    """In a fresh interpreter, so nothing the test process imported can hide a leak."""
    code = (
        "import importlib, json, pkgutil, sys\n"
        "names = ['policies.nodes']\n"
        "import bridge, runtime\n"
        "names += [m.name for m in pkgutil.walk_packages(bridge.__path__, 'bridge.')]\n"
        "names += [m.name for m in pkgutil.walk_packages(runtime.__path__, 'runtime.')]\n"
        "for n in names: importlib.import_module(n)\n"
        "print(json.dumps({'imported': names,"
        " 'leaks': sorted(m for m in sys.modules if m.split('.')[0] in ('cosim', 'mujoco'))}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert "bridge.node" in result["imported"] and "runtime.launcher" in result["imported"]
    assert result["leaks"] == []


def _robot_side_nodes() -> list[Node]:
    """An instance of every Node class defined in policies/ (inputs may depend on arguments)."""
    from policies.registry import list_policies

    # Find the modules that define Node subclasses from their AST (importing all of policies/
    # would pull in torch for nothing), then import just those.
    bases_of: dict[str, tuple[str, set[str]]] = {}
    for path in _py_files("policies"):
        module = ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef):
                names = {b.id if isinstance(b, ast.Name) else getattr(b, "attr", "") for b in node.bases}
                bases_of[node.name] = (module, names)
    node_like = {"Node"}
    while True:
        grown = node_like | {c for c, (_, bases) in bases_of.items() if bases & node_like}
        if grown == node_like:
            break
        node_like = grown
    classes = set()
    for name in sorted({bases_of[c][0] for c in node_like if c in bases_of}):
        module = importlib.import_module(name)
        for _, obj in inspect.getmembers(module, inspect.isclass):
            if issubclass(obj, Node) and obj is not Node and obj.__module__.startswith("policies"):
                classes.add(obj)
    assert classes, "no Node classes found in policies/"
    nodes = []
    for cls in sorted(classes, key=lambda c: c.__qualname__):
        if "policy" in inspect.signature(cls).parameters:
            for policy in list_policies():
                try:
                    nodes.append(cls(policy=policy))
                except ValueError as err:  # e.g. a learned policy without a checkpoint
                    assert "ckpt" in str(err), err
        else:
            nodes.append(cls())
    return nodes


@pytest.fixture(scope="module")
def robot_nodes() -> list[Node]:
    return _robot_side_nodes()


def test_no_robot_side_node_subscribes_under_sim(robot_nodes):
    assert {n.name for n in robot_nodes} >= {"policy", "controller"}
    for node in robot_nodes:
        for inp in node.inputs:
            for prefix in ("", "run3"):
                key = resolve_key(inp.name, "scout", prefix)
                bare = key[len(prefix) + 1 :] if prefix else key
                assert not bare.startswith("sim/"), f"{type(node).__name__} subscribes to {key}"


def test_only_the_expert_policy_reads_the_oracle(robot_nodes):
    readers = []
    for node in robot_nodes:
        keys = {resolve_key(i.name, "scout") for i in node.inputs}
        if "scout/oracle/dock_pose" in keys:
            readers.append((type(node).__name__, getattr(node, "policy", None)))
    assert readers == [("PolicyNode", "expert")]
    policies = {getattr(n, "policy", None) for n in robot_nodes if type(n).__name__ == "PolicyNode"}
    assert {"expert", "marker"} <= policies  # both input branches were looked at
