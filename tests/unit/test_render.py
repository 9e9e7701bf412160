"""Tests of infogather_env.render: images, the transform, human mode headless."""

import os

os.environ["SDL_VIDEODRIVER"] = "dummy"  # headless, set before pygame starts

import builtins  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from infogather_env.render import Renderer  # noqa: E402

ARENA = ((0.0, 0.0), (6.0, 3.0))
N_CELLS = 10


def square_cells():
    """Ten 1 m square cells, 5 x 2, inside the 6 x 3 arena; index 2 i + j."""
    return [
        np.array([[i, j], [i + 1, j], [i + 1, j + 1], [i, j + 1]], float) + 0.5
        for i in range(5)
        for j in range(2)
    ]


def frame(**changes):
    """Keyword arguments of one draw() call, with some of them replaced."""
    kwargs = {
        "truth": np.zeros(N_CELLS, dtype=int),
        "positions": np.array([[1.2, 1.0], [3.0, 2.0], [4.6, 1.4]]),
        "marginals": np.full((3, N_CELLS), 0.5),
        "sensor_radii": np.array([0.8, 1.0, 0.6]),
        "adjacency": np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]]),
        "active": np.array([True, True, True]),
        "step": 3,
        "entropy_bits": 7.31,
    }
    kwargs.update(changes)
    return kwargs


@pytest.fixture
def renderer():
    """An rgb_array renderer, closed after the test."""
    r = Renderer(square_cells(), ARENA, render_mode="rgb_array", size=320)
    yield r
    r.close()


def test_rgb_array_shape_and_dtype(renderer):
    image = renderer.draw(**frame())
    assert image.dtype == np.uint8
    assert image.shape == (160, 320, 3)  # height from the arena's aspect ratio
    assert (renderer.height, renderer.width) == (160, 320)
    assert image.flags["C_CONTIGUOUS"]


def test_returns_fresh_arrays(renderer):
    first = renderer.draw(**frame())
    first[:] = 0
    second = renderer.draw(**frame())
    assert second.max() == 255


def test_image_changes_with_truth_and_robot(renderer):
    base = renderer.draw(**frame())
    truth = np.zeros(N_CELLS, dtype=int)
    truth[4] = 1
    assert not np.array_equal(base, renderer.draw(**frame(truth=truth)))
    moved = frame()["positions"].copy()
    moved[2] += [0.5, -0.3]
    assert not np.array_equal(base, renderer.draw(**frame(positions=moved)))
    marginals = frame()["marginals"].copy()
    marginals[0, :] = 1.0
    assert not np.array_equal(base, renderer.draw(**frame(marginals=marginals)))
    again = renderer.draw(**frame())
    np.testing.assert_array_equal(base, again)  # same input, same picture


def test_world_to_screen_keeps_aspect_and_flips_y(renderer):
    corners = renderer.world_to_screen(np.array([[0.0, 3.0], [6.0, 0.0], [3.0, 1.5]]))
    np.testing.assert_allclose(corners, [[0.0, 0.0], [320.0, 160.0], [160.0, 80.0]])
    assert renderer.scale == pytest.approx(320.0 / 6.0)


def pixel_at(renderer, image, x, y):
    """The image's pixel at world point (x, y)."""
    column, row = np.rint(renderer.world_to_screen(np.array([[x, y]]))[0])
    return image[int(row), int(column)]


def uncluttered(**changes):
    """A frame with the robots in the arena's corners, no links, small sensors."""
    kwargs = {
        "positions": np.array([[0.2, 0.2], [0.2, 2.8], [5.8, 0.2]]),
        "sensor_radii": np.full(3, 0.1),
        "adjacency": np.zeros((3, 3), dtype=int),
    }
    kwargs.update(changes)
    return frame(**kwargs)


def test_black_cell_is_dark_at_its_centre(renderer):
    truth = np.zeros(N_CELLS, dtype=int)
    truth[7] = 1  # cell i = 3, j = 1: [3.5, 4.5] x [1.5, 2.5], centre (4, 2)
    image = renderer.draw(**uncluttered(truth=truth))
    assert pixel_at(renderer, image, 4.0, 2.0).max() < 40  # black
    assert pixel_at(renderer, image, 3.6, 2.4).max() < 40  # still inside it
    # the cell below it, (3, 0), is white: y is not mirrored
    assert pixel_at(renderer, image, 4.0, 1.0).min() > 215
    assert pixel_at(renderer, image, 2.0, 2.0).min() > 215


def test_grey_levels_for_more_values():
    r = Renderer(square_cells(), ARENA, size=320, n_values=3)
    truth = np.zeros(N_CELLS, dtype=int)
    truth[1], truth[2] = 1, 2  # cells (0, 1) and (1, 0)
    image = r.draw(**uncluttered(truth=truth))
    assert pixel_at(r, image, 1.0, 1.0).min() > 215  # value 0: white
    assert 100 < pixel_at(r, image, 1.0, 2.0).mean() < 155  # value 1 of 0..2: grey
    assert pixel_at(r, image, 2.0, 1.0).max() < 40  # value 2: black
    r.close()


def test_miniature_shows_the_belief(renderer):
    """A robot's disc holds its belief about the map, in miniature, y up."""
    centre = np.array([3.0, 1.5])
    positions = np.array([centre, [0.2, 2.8], [5.8, 0.2]])
    light = renderer.draw(**uncluttered(positions=positions))  # marginals 0.5
    marginals = np.full((3, N_CELLS), 0.5)
    marginals[0] = 0.0
    marginals[0, 9] = 1.0  # top-right cell (4, 1) of the map believed black
    image = renderer.draw(**uncluttered(positions=positions, marginals=marginals))
    x0, y0 = np.rint(renderer.world_to_screen(centre[None])[0]).astype(int)
    r = int(renderer.robot_radius)
    patch = image[y0 - r : y0 + r, x0 - r : x0 + r].astype(int)
    assert not np.array_equal(patch, light[y0 - r : y0 + r, x0 - r : x0 + r])
    dark = np.argwhere(patch.max(axis=-1) < 20)  # black pixels of the miniature
    assert len(dark) > 0
    rows, columns = dark.mean(axis=0) - r
    assert columns > 0 and rows < 0  # right of and above the robot's centre


def test_failed_robot_is_drawn_differently(renderer):
    base = renderer.draw(**frame())
    failed = renderer.draw(**frame(active=np.array([True, True, False])))
    assert not np.array_equal(base, failed)


def test_bad_shapes_are_rejected(renderer):
    with pytest.raises(ValueError, match="marginals"):
        renderer.draw(**frame(marginals=np.zeros((3, N_CELLS + 1))))
    with pytest.raises(ValueError, match="render_mode"):
        Renderer(square_cells(), ARENA, render_mode="ansi")


def test_human_mode_headless_and_close():
    pygame = pytest.importorskip("pygame")
    r = Renderer(square_cells(), ARENA, render_mode="human", size=200, fps=1000)
    assert r.draw(**frame()) is None
    assert r.draw(**frame(step=4)) is None
    assert pygame.display.get_surface().get_size() == (200, 100)
    r.close()
    assert not pygame.display.get_init()
    r.close()  # idempotent
    with pytest.raises(RuntimeError):
        r.draw(**frame())
    # a new window can be opened after closing
    again = Renderer(square_cells(), ARENA, render_mode="human", size=200, fps=1000)
    assert again.draw(**frame()) is None
    again.close()


def test_missing_pygame_raises_dependency_not_installed(monkeypatch):
    from gymnasium.error import DependencyNotInstalled

    real_import = builtins.__import__

    def no_pygame(name, *args, **kwargs):
        if name == "pygame" or name.startswith("pygame."):
            raise ImportError("No module named 'pygame'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pygame)
    r = Renderer(square_cells(), ARENA)  # constructing needs no pygame
    with pytest.raises(DependencyNotInstalled, match="pip install"):
        r.draw(**frame())


def test_closing_one_of_two_human_envs_leaves_the_other_drawing():
    pygame = pytest.importorskip("pygame")
    from infogather_env import infogather_v0

    small = {"n_state_samples": 16, "n_obs_samples": 16}
    env1 = infogather_v0.parallel_env(render_mode="human", **small)
    env2 = infogather_v0.parallel_env(render_mode="human", **small)
    env1.reset(seed=0)
    env2.reset(seed=1)
    env1.render()
    env2.render()
    env1.close()
    assert pygame.display.get_init()  # env2 still has its window
    env2.step({a: np.ones(2) for a in env2.agents})  # human mode renders every step
    assert env2.render() is None
    assert pygame.display.get_surface() is not None
    env2.close()
    assert not pygame.display.get_init()  # the last one quits the display


def test_rendering_after_every_robot_failed():
    import warnings

    from infogather_env import infogather_v0

    env = infogather_v0.parallel_env(
        render_mode="rgb_array", n_state_samples=16, n_obs_samples=16,
        failures={f"robot_{i}": 1 for i in range(5)},
    )
    env.reset(seed=0)
    env.step({a: np.zeros(2) for a in env.agents})
    assert env.agents == []
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "mean of empty slice"
        image = env.render()
    assert image.dtype == np.uint8 and image.ndim == 3
    env.close()
