"""Layers: infogather_env never imports baselines; policies and commands arrive by entry points."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

BLOCKED_IMPORT = """
import importlib, pkgutil, sys

class Blocker:
    def find_spec(self, name, path=None, target=None):
        if name == "baselines" or name.startswith("baselines."):
            raise ImportError("baselines is absent: " + name)

sys.meta_path.insert(0, Blocker())
import infogather_env
names = [m.name for m in pkgutil.walk_packages(infogather_env.__path__, "infogather_env.")]
for name in names:
    importlib.import_module(name)
from infogather_env import benchmark, registry
assert registry.policy_names()  # names are read from the metadata, nothing imported
print(len(names))
"""


def test_every_module_imports_with_baselines_absent():
    r = subprocess.run([sys.executable, "-c", BLOCKED_IMPORT], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert int(r.stdout.split()[-1]) > 30


def test_no_module_of_the_package_names_baselines():
    found = []
    for path in sorted((ROOT / "infogather_env").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            if any(n.split(".")[0] == "baselines" for n in names):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not found, found


def test_train_and_eval_come_from_the_registered_commands():
    from infogather_env import registry
    from infogather_env.cli import build_parser

    assert set(registry.commands()) >= {"train", "eval"}
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert {"run", "sweep", "bench", "benchmark", "train", "eval"} <= set(sub.choices)


def _reaches_and_writes(tree) -> list[str]:
    """``line: what`` for every private attribute read or import, attribute write or ``global``."""
    found = []

    def private(name: str) -> bool:
        return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))

    def attribute_targets(target):
        if isinstance(target, (ast.Tuple, ast.List)):
            for t in target.elts:
                yield from attribute_targets(t)
        elif isinstance(target, ast.Starred):
            yield from attribute_targets(target.value)
        elif isinstance(target, ast.Attribute):
            yield target

    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and private(node.attr):
            found.append(f"{node.lineno}: reads .{node.attr}")
        elif isinstance(node, ast.ImportFrom):
            found += [f"{node.lineno}: imports {a.name}" for a in node.names if private(a.name)]
        elif isinstance(node, (ast.Assign, ast.AugAssign, ast.AnnAssign, ast.Delete)):
            targets = node.targets if isinstance(node, (ast.Assign, ast.Delete)) else [node.target]
            for t in targets:
                found += [f"{a.lineno}: writes .{a.attr}" for a in attribute_targets(t)]
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            if node.func.id in ("setattr", "delattr"):
                found.append(f"{node.lineno}: calls {node.func.id}")
            args = node.args[1:2] if node.func.id in ("getattr", "hasattr") else []
            if args and isinstance(args[0], ast.Constant) and private(str(args[0].value)):
                found.append(f"{node.lineno}: {node.func.id}(..., {args[0].value!r})")
        elif isinstance(node, (ast.Global, ast.Nonlocal)):
            found.append(f"{node.lineno}: {type(node).__name__.lower()} {', '.join(node.names)}")
    return sorted(found, key=lambda hit: int(hit.split(":")[0]))


def test_the_benchmarks_use_public_functions_and_patch_nothing():
    """No module of ``infogather_env.bench`` reads another's private names (``env._state``,
    ``from x import _y``, ``getattr(m, "_f")``) or writes any attribute (``physics.step = ...``,
    ``setattr``: monkeypatching) or module state (``global``)."""
    files = sorted((ROOT / "infogather_env" / "bench").glob("*.py"))
    assert len(files) >= 8
    found = [f"{p.name}:{hit}" for p in files for hit in _reaches_and_writes(ast.parse(p.read_text()))]
    assert not found, found


def test_the_scan_sees_private_reach_and_patching():
    code = ("import x\nfrom y import _z\nx._state.a\nx.f = 1\nx.a, (x.b, y) = 1, (2, 3)\nx.n += 1\n"
            "del x.f\nsetattr(x, 'f', 1)\ngetattr(x, '_g')\nglobal G\nx.__doc__\ngetattr(x, '__doc__')\n")
    assert [hit.split(":")[0] for hit in _reaches_and_writes(ast.parse(code))] == [
        "2", "3", "4", "5", "5", "6", "7", "8", "9", "10"]
