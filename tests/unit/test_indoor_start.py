"""The indoor start as Sec. V-B states it: "deploying the five robots from the bottom of the
environment, including one robot that started on the environment boundary and another outside"."""

import numpy as np
import pytest

from infogather_env import scenarios
from infogather_env.scenarios import start_positions


def test_indoor_preset_starts_one_outside_one_on_the_boundary_the_rest_inside():
    sc = scenarios.get("indoor")
    assert sc.start == "bottom_boundary"
    pts = start_positions(sc)
    part = sc.partition
    eps = 1e-6
    cell = part.locate(pts)
    up, down = part.locate(pts + [0, eps]), part.locate(pts - [0, eps])
    assert cell[0] == -1 and up[0] == -1  # robot 0: outside, below the environment
    assert pts[0, 1] < part.bounds[0][1] + 0.6
    assert up[1] >= 0 and down[1] == -1  # robot 1: on the boundary (in just above, out below)
    assert np.all(cell[2:] >= 0)  # robots 2-4: inside, in the bottom row of cells
    bottom_row = np.isclose(part.centers[:, 1], part.centers[:, 1].min())
    assert np.all(bottom_row[cell[2:]])
    # deployed from the bottom: every robot below the bottom row's centres
    assert np.all(pts[:, 1] < part.centers[:, 1].min())
    # the safety radius (1 m) holds between all starts (the Scenario also validates it)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 1e9
    assert d.min() >= sc.safety_radius


@pytest.mark.parametrize("n_robots", [2, 11, 12, 25])
def test_bottom_boundary_adapts_to_n_robots(n_robots):
    sc = scenarios.get("indoor").replace(n_robots=n_robots)
    pts = start_positions(sc)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(n_robots) * 1e9
    assert d.min() >= sc.safety_radius - 1e-9
    assert sc.partition.locate(pts[:1]).item() == -1
