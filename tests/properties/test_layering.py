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
