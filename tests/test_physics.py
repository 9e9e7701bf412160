"""Tests of infogather_env.physics: integration, safety radius, arena, failures."""


import numpy as np
import pytest

from infogather_env.physics import BatchedPhysics, RobotPhysics

ARENA = ((0.0, 0.0), (10.0, 10.0))
TOL = 1e-9


def min_distance(positions, mask=None):
    """Smallest distance between two (masked) robots."""
    points = positions if mask is None else positions[mask]
    diff = points[:, None, :] - points[None, :, :]
    dist = np.sqrt((diff**2).sum(-1))
    np.fill_diagonal(dist, np.inf)
    return dist.min()


def inside(positions, arena=ARENA):
    """Whether every position is in the arena box."""
    lo, hi = np.asarray(arena)
    return bool(np.all(positions >= lo) and np.all(positions <= hi))


@pytest.mark.parametrize("safety_radius", [0.0, 0.3])
@pytest.mark.parametrize("substeps", [1, 10])
def test_far_apart_integration_is_exact(safety_radius, substeps):
    start = np.array([[2.0, 2.0], [8.0, 2.0], [5.0, 8.0]])
    velocities = np.array([[0.3, -0.1], [-0.2, 0.25], [0.05, -0.4]])
    physics = RobotPhysics(start, safety_radius, ARENA, substeps=substeps)
    out = physics.step(velocities, 2.0)
    np.testing.assert_allclose(out, start + 2.0 * velocities, rtol=0, atol=1e-12)
    np.testing.assert_allclose(physics.positions, out, rtol=0, atol=0)
    out2 = physics.step(velocities, 1.5)
    np.testing.assert_allclose(out2, start + 3.5 * velocities, rtol=0, atol=1e-12)


def test_positions_are_fresh_copies():
    physics = RobotPhysics([[1.0, 1.0], [5.0, 5.0]], 0.5, ARENA)
    positions = physics.positions
    positions[:] = 0.0
    assert physics.positions[1, 0] == 5.0
    out = physics.step(np.zeros((2, 2)), 1.0)
    out[:] = -1.0
    assert physics.positions[1, 0] == 5.0
    assert physics.positions.dtype == np.float64
    assert physics.positions.shape == (2, 2)


def test_two_robots_head_on_never_closer_than_radius():
    radius = 0.5
    physics = RobotPhysics([[3.0, 5.0], [7.0, 5.0]], radius, ARENA, substeps=10)
    velocities = np.array([[2.0, 0.0], [-2.0, 0.0]])  # straight into each other
    for _ in range(20):
        out = physics.step(velocities, 0.5)
        assert min_distance(out) >= radius - TOL
        assert inside(out)
    # they met in the middle and stay blocked there, still on their line
    np.testing.assert_allclose(out[:, 1], 5.0, atol=1e-6)
    assert abs(out[0, 0] + out[1, 0] - 10.0) < 1e-6
    assert min_distance(out) < radius + 1e-3


def feasible_start(n_robots, radius, seed):
    """Random starts in the arena, pairwise at least ``1.5 * radius`` apart."""
    rng = np.random.default_rng(seed)
    points = []
    while len(points) < n_robots:
        candidate = rng.uniform(0.5, 9.5, 2)
        if all(np.linalg.norm(candidate - p) >= 1.5 * radius for p in points):
            points.append(candidate)
    return np.array(points)


@pytest.mark.parametrize(
    "start_kind, n_robots, radius, speed",
    [("ring", 10, 0.5, 2.0), ("random", 30, 0.8, 5.0), ("random", 60, 0.5, 3.0)],
)
def test_robots_driven_to_one_point_keep_the_radius(start_kind, n_robots, radius, speed):
    centre = np.array([5.0, 5.0])
    if start_kind == "ring":
        angle = np.linspace(0.0, 2.0 * np.pi, n_robots, endpoint=False)
        start = centre + 4.0 * np.c_[np.cos(angle), np.sin(angle)]
    else:
        start = feasible_start(n_robots, radius, seed=n_robots)
    physics = RobotPhysics(start, radius, ARENA, substeps=10)
    for _ in range(30):
        towards = centre - physics.positions
        norm = np.linalg.norm(towards, axis=1, keepdims=True)
        velocities = speed * towards / np.maximum(norm, 1e-12)  # full speed, always
        out = physics.step(velocities, 0.5)
        assert min_distance(out) >= radius - TOL
        assert inside(out)
    # they did gather around the point, into a fairly tight pack
    distance = np.linalg.norm(out - centre, axis=1)
    assert distance.min() < radius
    packed = radius * np.sqrt(n_robots / (0.9069 * 4.0))  # hexagonal packing radius
    assert distance.max() < 1.5 * packed + radius


def test_same_velocity_into_a_corner_keeps_radius_and_arena():
    radius = 0.6
    rng = np.random.default_rng(3)
    start = np.array([[x, y] for x in (2.0, 4.0, 6.0) for y in (2.0, 4.0, 6.0)])
    start += rng.uniform(-0.2, 0.2, start.shape)
    physics = RobotPhysics(start, radius, ARENA, substeps=10)
    velocities = np.tile([3.0, 3.0], (len(start), 1))
    for _ in range(20):
        out = physics.step(velocities, 0.5)
        assert min_distance(out) >= radius - TOL
        assert inside(out)
    assert np.isclose(out.max(), 10.0)


def test_arena_clamp():
    physics = RobotPhysics([[1.0, 1.0], [9.0, 9.0]], 0.5, ARENA)
    out = physics.step(np.array([[-5.0, -1.0], [4.0, 0.5]]), 3.0)
    assert inside(out)
    np.testing.assert_allclose(out[0], [0.0, 0.0])
    np.testing.assert_allclose(out[1], [10.0, 10.0])
    # and it moves off the wall as soon as it is told to
    out = physics.step(np.array([[1.0, 0.0], [0.0, 0.0]]), 1.0)
    np.testing.assert_allclose(out[0], [1.0, 0.0], atol=1e-12)


def test_starts_outside_the_arena_are_clamped():
    physics = RobotPhysics([[-1.0, 5.0], [5.0, 12.0]], 0.0, ARENA)
    np.testing.assert_allclose(physics.positions, [[0.0, 5.0], [5.0, 10.0]])


def test_zero_safety_radius_has_no_shapes_and_integrates_exactly():
    start = np.array([[5.0, 5.0], [5.0, 5.0], [5.2, 5.0]])  # co-located is fine
    physics = RobotPhysics(start, 0.0, ARENA, substeps=7)
    assert len(physics.space.shapes) == 0
    assert len(physics.space.bodies) == 3
    velocities = np.array([[0.1, 0.2], [-0.1, 0.2], [-0.1, 0.0]])  # 2 and 0 cross
    out = physics.step(velocities, 3.0)
    np.testing.assert_allclose(out, start + 3.0 * velocities, rtol=0, atol=1e-12)


def test_shapes_have_half_the_safety_radius():
    physics = RobotPhysics([[1.0, 1.0], [3.0, 3.0]], 0.8, ARENA)
    assert sorted(shape.radius for shape in physics.space.shapes) == [0.4, 0.4]
    assert physics.space.gravity == (0.0, 0.0)


def run_crowd(seed):
    """A busy random run, to compare two simulations."""
    rng = np.random.default_rng(seed)
    start = np.stack(np.meshgrid(np.arange(1.0, 10.0), np.arange(1.0, 10.0)), -1)
    physics = RobotPhysics(start.reshape(-1, 2), 0.7, ARENA, substeps=10)
    history = []
    for _ in range(15):
        history.append(physics.step(rng.uniform(-2.0, 2.0, (81, 2)), 0.5))
    return np.array(history)


def test_determinism():
    first, second = run_crowd(7), run_crowd(7)
    np.testing.assert_array_equal(first, second)
    assert not np.array_equal(first, run_crowd(8))
    for out in first:
        assert min_distance(out) >= 0.7 - TOL


def test_inactive_robot_does_not_move_or_block():
    radius = 0.5
    start = np.array([[2.0, 5.0], [5.0, 5.0], [8.0, 8.0]])
    physics = RobotPhysics(start, radius, ARENA)
    active = np.array([True, False, True])
    velocities = np.array([[1.0, 0.0], [-3.0, 2.0], [0.0, 0.0]])
    for _ in range(6):
        out = physics.step(velocities, 1.0, active=active)
    np.testing.assert_array_equal(out[1], start[1])  # failed: stays where it is
    np.testing.assert_allclose(out[0], [8.0, 5.0], atol=1e-12)  # went straight through
    assert len(physics.space.bodies) == 2
    assert physics.active.tolist() == [True, False, True]


def test_remove_is_permanent():
    start = np.array([[4.0, 5.0], [5.0, 5.0]])
    physics = RobotPhysics(start, 0.5, ARENA)
    physics.remove(1)
    out = physics.step(np.array([[1.0, 0.0], [1.0, 1.0]]), 2.0)
    np.testing.assert_array_equal(out[1], start[1])
    np.testing.assert_allclose(out[0], [6.0, 5.0], atol=1e-12)
    # an "active" mask cannot bring it back
    out = physics.step(np.ones((2, 2)), 1.0, active=np.array([True, True]))
    np.testing.assert_array_equal(out[1], start[1])
    assert len(physics.space.shapes) == 1


def test_reactivated_robot_collides_again():
    physics = RobotPhysics([[4.0, 5.0], [6.0, 5.0]], 0.5, ARENA)
    physics.step(np.zeros((2, 2)), 1.0, active=np.array([True, False]))
    out = physics.step(np.array([[2.0, 0.0], [0.0, 0.0]]), 2.0)
    assert min_distance(out) >= 0.5 - TOL


def test_set_positions():
    physics = RobotPhysics([[1.0, 1.0], [3.0, 3.0]], 0.5, ARENA)
    physics.set_positions([[6.0, 6.0], [2.0, 2.0]])
    np.testing.assert_allclose(physics.positions, [[6.0, 6.0], [2.0, 2.0]])
    out = physics.step(np.array([[1.0, 0.0], [0.0, 1.0]]), 1.0)
    np.testing.assert_allclose(out, [[7.0, 6.0], [2.0, 3.0]], atol=1e-12)


def test_colocated_start_is_pushed_apart_deterministically():
    def run():
        physics = RobotPhysics(np.full((5, 2), 5.0), 0.5, ARENA)
        return [physics.step(np.zeros((5, 2)), 1.0) for _ in range(5)]

    first, second = run(), run()
    assert min_distance(first[-1]) >= 0.5 - TOL
    np.testing.assert_array_equal(first, second)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"safety_radius": -1.0}, "safety_radius"),
        ({"arena": ((0.0, 0.0), (0.0, 1.0))}, "arena"),
        ({"substeps": 0}, "substeps"),
        ({"positions": np.zeros((3, 3))}, "positions"),
    ],
)
def test_invalid_arguments(kwargs, message):
    arguments = {"positions": np.zeros((2, 2)), "safety_radius": 0.5, "arena": ARENA}
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=message):
        RobotPhysics(**arguments)


def test_invalid_step_arguments():
    physics = RobotPhysics([[1.0, 1.0], [3.0, 3.0]], 0.5, ARENA)
    with pytest.raises(ValueError, match="velocities"):
        physics.step(np.zeros((3, 2)), 1.0)
    with pytest.raises(ValueError, match="velocities"):
        physics.step(np.full((2, 2), np.nan), 1.0)
    with pytest.raises(ValueError, match="duration"):
        physics.step(np.zeros((2, 2)), -1.0)
    with pytest.raises(ValueError, match="active"):
        physics.step(np.zeros((2, 2)), 1.0, active=[True])
    with pytest.raises(ValueError, match="index"):
        physics.remove(2)


def test_100_robots_random_walk_keep_the_radius():
    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(np.arange(10.0), np.arange(10.0)), -1).reshape(-1, 2)
    start = 5.0 * grid + 2.5
    physics = RobotPhysics(start, 1.0, ((0.0, 0.0), (50.0, 50.0)), substeps=10)
    commands = [rng.uniform(-1.0, 1.0, (100, 2)) for _ in range(30)]
    for velocities in commands:
        out = physics.step(velocities, 1.0)
    assert min_distance(out) >= 1.0 - TOL


# ------------------------------------------------------------------ many worlds at once
def world_commands(n_worlds, n_robots, steps, seed, speed=1.0):
    """Random velocity commands ``(steps, n_worlds, n_robots, 2)``."""
    return np.random.default_rng(seed).uniform(-speed, speed, (steps, n_worlds, n_robots, 2))


def test_batched_far_apart_worlds_are_bit_for_bit_pymunk():
    # robots far apart: every world takes the numpy path, which must equal pymunk's integration
    start = np.array([[[2.0, 2.0], [8.0, 2.0], [5.0, 8.0]], [[1.0, 9.0], [9.0, 9.0], [5.0, 1.0]]])
    commands = world_commands(2, 3, 8, seed=1, speed=0.4)
    batch = BatchedPhysics(start, 0.3, ARENA, substeps=10)
    singles = [RobotPhysics(start[k], 0.3, ARENA, substeps=10) for k in range(2)]
    for u in commands:
        out = batch.step(u, 0.5)
        for k, single in enumerate(singles):
            np.testing.assert_array_equal(out[k], single.step(u[k], 0.5))
    assert all(space is None for space in batch._spaces)  # no pymunk space was needed


def crowd_worlds(n_worlds=3, n_robots=9, radius=0.7):
    """Grids of robots per world, shifted so that worlds overlap one another."""
    grid = np.stack(np.meshgrid([3.0, 5.0, 7.0], [3.0, 5.0, 7.0]), -1).reshape(-1, 2)[:n_robots]
    return np.stack([grid + 0.3 * k for k in range(n_worlds)]), radius


def test_batched_world_equals_its_own_single_world_run_with_contacts():
    start, radius = crowd_worlds()
    commands = world_commands(3, 9, 15, seed=2, speed=2.0)
    batch = BatchedPhysics(start, radius, ARENA)
    alone = [BatchedPhysics(start[k : k + 1], radius, ARENA) for k in range(3)]
    used_pymunk = 0
    for u in commands:
        out = batch.step(u, 0.5)
        used_pymunk += sum(space is not None for space in batch._spaces)
        for k, world in enumerate(alone):
            np.testing.assert_array_equal(out[k], world.step(u[k : k + 1], 0.5)[0])
            assert min_distance(out[k]) >= radius - TOL
            assert inside(out[k])
    assert used_pymunk > 0  # the crowds did collide


def test_batched_contacts_match_the_single_world_physics():
    # head-on pairs: pymunk solves the contacts exactly as RobotPhysics does
    start = np.array([[[3.0, 5.0], [7.0, 5.0]], [[2.0, 2.0], [2.0, 8.0]]])
    u = np.array([[[2.0, 0.0], [-2.0, 0.0]], [[0.0, 1.5], [0.0, -1.5]]])
    batch = BatchedPhysics(start, 0.5, ARENA)
    singles = [RobotPhysics(start[k], 0.5, ARENA) for k in range(2)]
    for _ in range(12):
        out = batch.step(u, 0.5)
        for k, single in enumerate(singles):
            np.testing.assert_allclose(out[k], single.step(u[k], 0.5), rtol=0, atol=1e-12)
    assert min_distance(out[0]) < 0.5 + 1e-3  # they met


def test_batched_worlds_never_interact():
    # world 1 has a robot exactly on world 0's robot: no push, both run straight
    start = np.array([[[5.0, 5.0]], [[5.0, 5.0]]])
    batch = BatchedPhysics(start, 1.0, ARENA)
    out = batch.step(np.array([[[0.5, 0.0]], [[-0.5, 0.0]]]), 2.0)
    np.testing.assert_allclose(out[:, 0], [[6.0, 5.0], [4.0, 5.0]], atol=1e-12)


def test_batched_worlds_driven_to_a_point_keep_the_radius():
    radius = 0.6
    rng = np.random.default_rng(4)
    start = np.stack([feasible_start(12, radius, seed=s) for s in range(4)])
    batch = BatchedPhysics(start, radius, ARENA)
    centre = np.array([5.0, 5.0])
    for _ in range(25):
        towards = centre - batch.positions
        norm = np.linalg.norm(towards, axis=-1, keepdims=True)
        u = 3.0 * towards / np.maximum(norm, 1e-12) + rng.uniform(-0.5, 0.5, towards.shape)
        out = batch.step(u, 0.5)
        for k in range(4):
            assert min_distance(out[k]) >= radius - TOL
            assert inside(out[k])
    assert np.linalg.norm(out - centre, axis=-1).min() < radius


def test_batched_remove_and_reset_worlds():
    start = np.array([[[4.0, 5.0], [5.0, 5.0]], [[4.0, 5.0], [5.0, 5.0]]])
    batch = BatchedPhysics(start, 0.5, ARENA)
    batch.remove(np.array([[False, True], [False, False]]))
    out = batch.step(np.tile([1.0, 0.0], (2, 2, 1)), 2.0)
    np.testing.assert_array_equal(out[0, 1], [5.0, 5.0])  # failed: stays, blocks nobody
    np.testing.assert_allclose(out[0, 0], [6.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(out[1], [[6.0, 5.0], [7.0, 5.0]], atol=1e-12)
    # an active mask cannot bring it back; reset_worlds does
    out = batch.step(np.ones((2, 2, 2)), 1.0, active=np.ones((2, 2), dtype=bool))
    np.testing.assert_array_equal(out[0, 1], [5.0, 5.0])
    batch.reset_worlds(np.array([True, False]), [[1.0, 1.0], [3.0, 3.0]])
    assert not batch.removed.any()
    np.testing.assert_array_equal(batch.positions[0], [[1.0, 1.0], [3.0, 3.0]])
    out = batch.step(np.ones((2, 2, 2)), 1.0)
    np.testing.assert_allclose(out[0], [[2.0, 2.0], [4.0, 4.0]], atol=1e-12)


def test_batched_invalid_arguments():
    with pytest.raises(ValueError, match="positions"):
        BatchedPhysics(np.zeros((2, 2)), 0.5, ARENA)
    with pytest.raises(ValueError, match="safety_radius"):
        BatchedPhysics(np.zeros((1, 2, 2)), -1.0, ARENA)
    batch = BatchedPhysics(np.zeros((2, 3, 2)), 0.5, ARENA)
    with pytest.raises(ValueError, match="velocities"):
        batch.step(np.zeros((2, 2, 2)), 1.0)
    with pytest.raises(ValueError, match="velocities"):
        batch.step(np.full((2, 3, 2), np.inf), 1.0)
    with pytest.raises(ValueError, match="duration"):
        batch.step(np.zeros((2, 3, 2)), np.nan)
    with pytest.raises(ValueError, match="active"):
        batch.step(np.zeros((2, 3, 2)), 1.0, active=np.ones(3, dtype=bool))


def test_batched_contact_test_never_misses_a_contact():
    # many two-robot worlds a step from touching, some heading into a wall: wherever the batch
    # skips pymunk, pymunk itself finds no contact (same positions as a RobotPhysics step)
    rng = np.random.default_rng(5)
    n_worlds, radius = 300, 0.5
    first = rng.uniform(0.0, 10.0, (n_worlds, 2))
    first[::3, 0] = 0.1  # a third start by the left wall: clamped there
    angle = rng.uniform(0, 2 * np.pi, n_worlds)
    gap = rng.uniform(radius, 1.6, (n_worlds, 1)) * np.c_[np.cos(angle), np.sin(angle)]
    start = np.stack([first, first + gap], axis=1)
    start = start[np.all((start[:, 1] >= 0) & (start[:, 1] <= 10), axis=1)]  # both inside
    u = rng.uniform(-1.0, 1.0, start.shape)
    batch = BatchedPhysics(start, radius, ARENA)
    out = batch.step(u, 1.0)
    skipped = [k for k, space in enumerate(batch._spaces) if space is None]
    assert 0 < len(skipped) < len(start)
    for k in range(len(start)):
        np.testing.assert_allclose(out[k], RobotPhysics(start[k], radius, ARENA).step(u[k], 1.0), atol=1e-12)
