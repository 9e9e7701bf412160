"""notebooks/03_train_ppo.ipynb runs top to bottom at a tiny budget (nbclient)."""

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("stable_baselines3")
pytest.importorskip("supersuit")

NOTEBOOK = Path(__file__).resolve().parents[2] / "notebooks" / "03_train_ppo.ipynb"

TINY_PARAMETERS = """\
TIMESTEPS = 320
N_SAMPLES = 30
MAX_CYCLES = 8
REWARD = "utility"
SEED = 0
EVAL_SEED = 1000
EPISODES = 1
PPO_KWARGS = {"n_steps": 16, "batch_size": 80, "n_epochs": 1}
OUT = "runs/03_train_ppo"
"""


def test_train_notebook_runs_at_a_tiny_budget(tmp_path, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    first = next(c for c in nb.cells if c.cell_type == "code")
    names = {line.split("=")[0].strip() for line in first.source.splitlines()
             if "=" in line and not line.lstrip().startswith("#")}
    # the test replaces every parameter the notebook declares, and nothing else
    assert names == {line.split("=")[0].strip() for line in TINY_PARAMETERS.splitlines()}
    first.source = TINY_PARAMETERS
    client = nbclient.NotebookClient(
        nb, kernel_name="python3", timeout=300, resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3, "learning curve, entropy curves, trajectories"
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    for label in ("ppo", "gradient", "lawnmower", "random", "±"):
        assert label in text
    out = tmp_path / "runs" / "03_train_ppo"
    assert (out / "model.zip").exists() and (out / "learning_curve.csv").exists()
