"""The example scripts run end to end on tiny settings (their arguments, imports and outputs)."""

import csv
import importlib.util
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fig13_at_scale_writes_one_summary_per_release(tmp_path, capsys):
    fig13 = load("fig13_at_scale")
    fig13.main(["--runs", "2", "--steps", "2", "--samples", "8", "--rounds", "0,2",
                "--presets", "swarm100,swarm100_staggered", "--out", str(tmp_path)])
    for preset in ("swarm100", "swarm100_staggered"):
        with open(tmp_path / preset / "summary.csv") as f:
            rows = list(csv.DictReader(f))
        # one row per (n_pi, step) with the step-0 prior: 10 cells of 1 bit
        assert sorted({(r["n_consensus_rounds"], r["step"]) for r in rows}) == [
            (n, k) for n in ("0", "2") for k in ("0", "1", "2")
        ]
        assert all(abs(float(r["mean_entropy_bits"]) - 10.0) < 1e-9 for r in rows if r["step"] == "0")
    assert "swarm100_staggered: mean entropy" in capsys.readouterr().out


def test_ppo_1e7_trains_and_writes_a_data_only_policy(tmp_path, capsys):
    import json

    from baselines import ppo

    load("ppo_1e7").main(["--timesteps", "640", "--num-envs", "2", "--out", str(tmp_path)])
    stats = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # 2 worlds x 5 robots x n_steps 32 = 320 agent-steps per rollout: two rollouts
    assert stats["total_timesteps"] == 640 and stats["n_envs"] == 2
    assert stats["overrides"]["reward"] == "'entropy_drop'"
    policy = ppo.load_policy(tmp_path / "policy.npz")
    assert policy.scenario.dtype == "float32" and policy.scenario.n_state_samples == 100


def test_ppo_1e7_with_a_centralized_critic_and_the_team_reward(tmp_path, capsys):
    import json

    load("ppo_1e7").main(["--timesteps", "320", "--num-envs", "1", "--out", str(tmp_path),
                          "--team-reward", "--centralized-critic", "--checkpoint-every", "320",
                          "--gamma", "0.999"])
    stats = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert stats["centralized_critic"] is True and stats["overrides"]["team_reward"] == "True"
    assert (tmp_path / "checkpoints" / "model_320_steps.zip").exists()
    assert json.loads((tmp_path / "train.json").read_text())["hyperparameters"]["gamma"] == 0.999
