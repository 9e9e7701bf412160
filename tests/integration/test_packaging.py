"""The package as a newcomer gets it: build the wheel, ``pip install`` it into a clean venv, run it.

The wheel is built once per session from a copy of the sources (the working tree gets no
``build/`` or ``*.egg-info``), with the build backend of the running interpreter, so no network
is needed for the build itself. The clean venv installs the wheel with its dependencies through
pip's ordinary resolution (pip's configured indexes and cache), exactly as ``pip install
infogather_env-*.whl`` would (run by the test interpreter's pip with ``--python``, so the venv
needs no pip of its own); only byte-compilation is skipped (``--no-compile``) to save time.
"""

import csv
import os
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # a wheel build and a venv install: minutes

ROOT = Path(__file__).resolve().parents[2]
SOURCES = ("pyproject.toml", "README.md", "LICENSE", "infogather_env", "baselines")
DOI = "https://doi.org/10.1177/0278364912452675"


def _clean_env() -> dict:
    """The environment without anything that would import the working tree instead of the wheel."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env.update(SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg")
    return env


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """``(wheel path, build log)`` of one build from a copy of the sources."""
    src = tmp_path_factory.mktemp("src")
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(path, src / name)
    out = tmp_path_factory.mktemp("dist")
    code = "import sys, setuptools.build_meta as b; print(b.build_wheel(sys.argv[1]))"
    proc = subprocess.run(
        [sys.executable, "-W", "always", "-c", code, str(out)],
        cwd=src, env=_clean_env(), capture_output=True, text=True, timeout=300,
    )
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log
    wheel = out / proc.stdout.strip().splitlines()[-1]
    assert wheel.is_file(), log
    return wheel, log


def test_wheel_metadata_has_spdx_license_and_no_deprecation_warning(built):
    wheel, log = built
    # setuptools warns "`project.license` as a TOML table is deprecated" for the old form
    assert "deprecat" not in log.lower(), log
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        info = next(n.split("/")[0] for n in names if n.endswith(".dist-info/METADATA"))
        meta = zf.read(f"{info}/METADATA").decode()
        licence = zf.read(f"{info}/licenses/LICENSE").decode()
    assert "License-Expression: MIT" in meta
    assert "License-File: LICENSE" in meta
    assert f"Project-URL: Paper, {DOI}" in meta
    assert "Classifier: Programming Language :: Python :: 3" in meta
    assert "MIT License" in licence and "the infogather_env authors" in licence
    # both packages, and nothing from the tests or notebooks
    assert any(n.startswith("infogather_env/") for n in names)
    assert any(n.startswith("baselines/") for n in names)
    assert not any(n.startswith(("tests/", "notebooks/")) for n in names)


def test_wheel_installs_and_runs_in_a_clean_venv(built, tmp_path):
    wheel, _ = built
    env_dir = tmp_path / "venv"
    # a venv without its own pip (ensurepip costs seconds); the running pip installs into it
    venv.EnvBuilder(with_pip=False, clear=True).create(env_dir)
    py = env_dir / "bin" / "python"
    env = _clean_env()
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "--no-compile", "--quiet",
         str(wheel)],
        env=env, capture_output=True, text=True, timeout=900,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    work = tmp_path / "work"  # not the repository: nothing to import from the working tree
    work.mkdir()
    where = subprocess.run(
        [str(py), "-c", "import infogather_env, baselines; print(infogather_env.__file__)"],
        cwd=work, env=env, capture_output=True, text=True, timeout=120,
    )
    assert where.returncode == 0, where.stderr
    assert Path(where.stdout.strip()).resolve().is_relative_to(env_dir.resolve()), where.stdout
    out = tmp_path / "run"
    run = subprocess.run(
        [str(env_dir / "bin" / "infogather"), "run", "indoor", "--steps", "2", "--out", str(out),
         "--no-gif"],
        cwd=work, env=env, capture_output=True, text=True, timeout=300,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    with open(out / "episode.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) >= 3  # step 0 (reset) and the two steps
    assert (out / "entropy.png").stat().st_size > 0
    assert not (out / "episode.gif").exists()
