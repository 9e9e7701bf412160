"""docs/ARCHITECTURE.md against the code: its layer table, its module names and its words.

The layer table (the first table under "Modules and their layers") lists every module of
``infogather_env`` in exactly one row, rows from the top layer down; ``pkg/`` stands for a package
and all its modules, ``__init__`` for the package itself. Every import of a module (those inside
functions too, ``typing.TYPE_CHECKING`` blocks aside) must point to a module of its own row or of
a lower one. Every dotted ``infogather_env.x`` / ``baselines.x`` name on the docs pages, and
every module the tables name, must import (and the attribute after it exist).
"""

import ast
import functools
import importlib
import pkgutil
import re
from pathlib import Path

import pytest

import baselines
import infogather_env
from infogather_env import faces

ROOT = Path(__file__).resolve().parents[2]
ARCHITECTURE = ROOT / "docs" / "ARCHITECTURE.md"
PACKAGE = "infogather_env"
#: a dotted name of the package or of ``baselines`` on a docs page
DOTTED = re.compile(r"\b(?:infogather_env|baselines)(?:\.[A-Za-z_]\w*)+")


def _section(text: str, heading: str) -> str:
    """The lines of ``text`` under ``## heading`` up to the next ``## `` heading."""
    start = text.index(f"## {heading}\n")
    end = text.find("\n## ", start + 1)
    return text[start:] if end < 0 else text[start:end]


def _tables(section: str) -> list[list[list[str]]]:
    """Every markdown table of ``section``: rows of cells, header and rule dropped."""
    tables, rows = [], []
    for line in section.splitlines() + [""]:
        if line.startswith("|"):
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
        elif rows:
            tables.append([r for r in rows[2:]])
            rows = []
    return tables


def _names(cell: str) -> list[str]:
    return re.findall(r"`([^`]+)`", cell)


def layer_rows(text: str) -> list[tuple[str, list[str]]]:
    """``[(layer, [module, ...]), ...]`` of the layer table, top row first, full dotted names."""
    table = _tables(_section(text, "Modules and their layers"))[0]
    rows = []
    for layer, modules, *_ in table:
        names = []
        for name in _names(modules):
            if name == "__init__":
                names.append(PACKAGE)
            else:
                names.append(f"{PACKAGE}.{name.rstrip('/')}")
        rows.append((layer, names))
    return rows


@functools.cache
def package_modules() -> tuple[str, ...]:
    """Every module and package of ``infogather_env``, the package itself included."""
    found = [m.name for m in pkgutil.walk_packages(infogather_env.__path__, f"{PACKAGE}.")]
    return (PACKAGE, *found)


def row_of(rows: list[tuple[str, list[str]]]) -> dict[str, int]:
    """``module -> row index`` (0 = top) for every module of the package the table covers."""
    out = {}
    for i, (_, names) in enumerate(rows):
        for name in names:
            out[name] = i
    for module in package_modules():
        if module in out:
            continue
        parents = [p for p in out if p != PACKAGE and module.startswith(p + ".")]
        if parents:
            out[module] = out[max(parents, key=len)]
    return out


def _type_checking_lines(tree: ast.Module) -> set[int]:
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for inner in node.body:
                lines.update(range(inner.lineno, (inner.end_lineno or inner.lineno) + 1))
    return lines


def imported_modules(module: str) -> set[str]:
    """The modules of the package that ``module`` imports anywhere in its file."""
    spec = importlib.util.find_spec(module)
    path = Path(spec.origin)
    tree = ast.parse(path.read_text())
    skip = _type_checking_lines(tree)
    here = module if path.name == "__init__.py" else module.rpartition(".")[0]
    known = set(package_modules())
    out = set()
    for node in ast.walk(tree):
        if not isinstance(node, (ast.Import, ast.ImportFrom)) or node.lineno in skip:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        else:
            base = node.module or ""
            if node.level:
                parts = here.split(".")[: len(here.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        for target in targets:
            while target not in known and "." in target:
                target = target.rpartition(".")[0]
            if target in known and target != module:
                out.add(target)
    return out


def downward_violations(rows) -> list[str]:
    """``"a (row i) imports b (row j)"`` for every import that points up the table."""
    rank = row_of(rows)
    bad = []
    for module in package_modules():
        for target in sorted(imported_modules(module)):
            if rank[target] < rank[module]:
                bad.append(f"{module} ({rows[rank[module]][0]}) imports {target} ({rows[rank[target]][0]})")
    return bad


def resolves(name: str) -> bool:
    """Whether a dotted name is a module, or a module's attribute (``pkg.mod.attr.attr``)."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        try:
            for attr in parts[i:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return False
        return True
    return False


@pytest.fixture(scope="module")
def text() -> str:
    return ARCHITECTURE.read_text()


def test_every_module_is_in_exactly_one_row(text):
    rows = layer_rows(text)
    named = [n for _, names in rows for n in names]
    assert len(named) == len(set(named)), sorted(n for n in named if named.count(n) > 1)
    assert sorted(set(named) - set(package_modules())) == []  # no row names a missing module
    assert sorted(set(package_modules()) - set(row_of(rows))) == []  # no module without a row


def test_imports_point_down_the_layer_table(text):
    assert downward_violations(layer_rows(text)) == []


def _top_level_imports(module: str) -> set[str]:
    """The first dotted part of every absolute import in ``module``'s file."""
    tree = ast.parse(Path(importlib.util.find_spec(module).origin).read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            out.add((node.module or "").split(".")[0])
    return out


def test_the_ground_imports_nothing_and_the_numerical_layer_no_framework(text):
    rows = dict(layer_rows(text))
    assert {m: sorted(imported_modules(m)) for m in rows["ground"] if imported_modules(m)} == {}
    rank = row_of(layer_rows(text))
    numerical = [m for m in package_modules() if rank[m] == list(rows).index("numerical")]
    frameworks = {"gymnasium", "pettingzoo", "pygame"}
    assert {m: sorted(_top_level_imports(m) & frameworks) for m in numerical
            if _top_level_imports(m) & frameworks} == {}


def test_the_check_sees_an_import_that_points_up(text):
    rows = layer_rows(text)
    swapped = [rows[-1], *rows[1:-1], rows[0]]  # the ground on top, the command line at the bottom
    bad = downward_violations(swapped)
    assert any(line.startswith(f"{PACKAGE}.cli (") for line in bad)
    assert any(f"imports {PACKAGE}.validation (" in line for line in bad)


def test_the_inside_of_the_packages_names_their_modules(text):
    table = _tables(_section(text, "Modules and their layers"))[1]
    for package, modules in ((r[0], r[1]) for r in table):
        pkg = f"{PACKAGE}.{_names(package)[0].rstrip('/')}"
        listed = {f"{PACKAGE}.{n}" for n in _names(modules) if re.fullmatch(r"[a-z_]+(\.[a-z_]+)?", n)
                  and n.split(".")[0] == pkg.rpartition(".")[2]}
        actual = {m for m in package_modules() if m.startswith(pkg + ".")}
        assert listed - {pkg} == actual, pkg  # the package's own __init__ may be named too


def test_the_baselines_table_names_every_baselines_module(text):
    table = _tables(_section(text, "Modules and their layers"))[2]
    listed = {n for row in table for n in _names(row[0])}
    actual = {"baselines", *(m.name for m in pkgutil.walk_packages(baselines.__path__, "baselines."))}
    assert listed == actual


def test_every_dotted_name_on_the_docs_pages_imports():
    missing = []
    for page in sorted((ROOT / "docs").glob("*.md")):
        for name in sorted(set(DOTTED.findall(page.read_text()))):
            if not resolves(name):
                missing.append(f"{page.name}: {name}")
    assert missing == []


def test_every_module_of_the_architecture_tables_imports(text):
    section = _section(text, "Modules and their layers")
    layer, inside, base = _tables(section)[:3]
    names = [n for _, ns in layer_rows(text) for n in ns]
    names += [f"{PACKAGE}.{n}" for package, modules, *_ in inside for n in _names(modules)
              if n.split(".")[0] == _names(package)[0].rstrip("/") and "." in n]
    names += [n for row in base for n in _names(row[0])]
    assert [n for n in names if not resolves(n)] == []


def test_the_words_are_those_of_the_faces_docstring(text):
    doc = faces.__doc__
    defined = re.findall(r"^([a-z]+)\n    \S", doc[doc.index("Words"): doc.index("Slot convention")], re.M)
    table = _tables(_section(text, "The words, and the one slot convention"))[0]
    assert [row[0] for row in table] == defined
    assert defined == ["alive", "released", "participating", "live", "slot"]
