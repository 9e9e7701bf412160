"""``infogather run``: the files it writes and what is in them."""

import csv

import numpy as np
import pytest

from infogather_env.cli import main
from infogather_env.rollout import EpisodeLog
from tests.configs import SMALL, cli_args

PIL = pytest.importorskip("PIL.Image")

SMALL_ARGS = cli_args(SMALL)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    rc = main(["run", "indoor", "--policy", "gradient", "--steps", "5", "--seed", "3",
               "--out", str(out), *SMALL_ARGS])
    assert rc == 0
    return out


def test_run_writes_every_file(run_dir):
    for name in ("entropy.png", "episode.gif", "episode.csv", "episode.npz", "frame.png"):
        assert (run_dir / name).stat().st_size > 0, name


def test_csv_has_a_row_per_step_and_the_columns(run_dir):
    with open(run_dir / "episode.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    assert header == ["step", "mean_entropy_bits", "centralized_entropy_bits", "mean_reward"] + [
        f"entropy_bits_robot_{i}" for i in range(5)
    ]
    assert len(body) == 5 + 1  # k = 0 (after reset) .. 5
    assert [int(r[0]) for r in body] == list(range(6))
    assert body[0][3] == ""  # no reward before the first step
    ent = np.array([[float(v) for v in r[4:]] for r in body])
    assert np.allclose(ent.mean(axis=1), [float(r[1]) for r in body])
    assert float(body[0][2]) == pytest.approx(10.0)  # centralized reference: 10 uniform cells
    assert all(r[3] != "" for r in body[1:])
    log = EpisodeLog.load(run_dir / "episode.npz")
    assert np.allclose(log.entropy_bits, ent)
    assert np.allclose(log.centralized_entropy_bits, [float(r[2]) for r in body])


def test_gif_opens_and_animates(run_dir):
    with PIL.open(run_dir / "episode.gif") as im:
        assert im.n_frames == 6  # every step, the last included
        assert im.size[0] > 100
    with PIL.open(run_dir / "frame.png") as im:
        assert im.mode == "RGB"


def test_gif_is_subsampled(tmp_path):
    from infogather_env.runner import MAX_GIF_FRAMES, write_gif

    frames = [np.full((8, 8, 3), i, dtype=np.uint8) for i in range(250)]
    write_gif(frames, tmp_path / "a.gif")
    with PIL.open(tmp_path / "a.gif") as im:
        assert 1 < im.n_frames <= MAX_GIF_FRAMES


def test_no_gif_and_no_centralized(tmp_path, capsys):
    rc = main(["run", "indoor", "--steps", "3", "--no-gif", "--no-centralized",
               "--policy", "random", "--out", str(tmp_path), *SMALL_ARGS])
    assert rc == 0
    assert not (tmp_path / "episode.gif").exists()
    assert "final mean entropy" in capsys.readouterr().out
    with open(tmp_path / "episode.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 and all(r["centralized_entropy_bits"] == "" for r in rows)


def test_bad_override_is_an_error(tmp_path, capsys):
    rc = main(["run", "indoor", "--steps", "2", "--out", str(tmp_path), "--set", "n_robots=0"])
    assert rc == 2
    assert "n_robots" in capsys.readouterr().err
