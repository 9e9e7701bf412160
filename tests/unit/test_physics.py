"""Tests of infogather_env.physics: integration, safety radius, arena, failures."""

import copy

import numpy as np
import pytest

from infogather_env import _physics_kernels as kernels
from infogather_env import physics, scenarios
from infogather_env.batched_physics import BatchedPhysics
from infogather_env.physics import RobotPhysics
from tests.oracles import oracle_physics as oracle
from tests.threads import run_with_two_numba_threads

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
    stepped = [RobotPhysics(start[k], 0.3, ARENA, substeps=10) for k in range(2)]
    for u in commands:
        out = batch.step(u, 0.5)
        for k, single in enumerate(singles):
            np.testing.assert_array_equal(out[k], single.step(u[k], 0.5))
            # pymunk itself, stepped body by body through every substep
            np.testing.assert_array_equal(out[k], oracle.oracle_step(stepped[k], u[k], 0.5))
    assert all(space is None for space in batch._spaces)  # no pymunk space was needed
    assert all(single._stale for single in singles)  # nor in RobotPhysics


def crowd_worlds(n_worlds=3, n_robots=9, radius=0.7):
    """Grids of robots per world, shifted so that worlds overlap one another."""
    grid = np.stack(np.meshgrid([3.0, 5.0, 7.0], [3.0, 5.0, 7.0]), -1).reshape(-1, 2)[:n_robots]
    return np.stack([grid + 0.3 * k for k in range(n_worlds)]), radius


@pytest.mark.parametrize("workers", [None, 2], ids=["calling-thread", "two-threads"])
def test_batched_world_equals_its_own_single_world_run_with_contacts(workers):
    from infogather_env.streams import DrawPool

    start, radius = crowd_worlds()
    commands = world_commands(3, 9, 15, seed=2, speed=2.0)
    pool = None if workers is None else DrawPool(workers)
    batch = BatchedPhysics(start, radius, ARENA, pool=pool)
    alone = [BatchedPhysics(start[k : k + 1], radius, ARENA) for k in range(3)]
    used_pymunk = together = 0
    for u in commands:
        before = batch.positions
        out = batch.step(u, 0.5)
        used_pymunk += sum(space is not None for space in batch._spaces)
        contact = physics._contact_worlds(before, u, 0.5, np.ones((3, 9), dtype=bool), radius, batch.arena)
        together += contact.sum() >= 2  # several worlds' spaces stepped in one call
        for k, world in enumerate(alone):
            np.testing.assert_array_equal(out[k], world.step(u[k : k + 1], 0.5)[0])
            assert min_distance(out[k]) >= radius - TOL
            assert inside(out[k])
    assert used_pymunk > 0 and together > 0  # the crowds did collide, several worlds at once
    if pool is not None:
        assert pool.workers == 2  # the worker threads were used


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


# ------------------------------------------------------------------ compiled kernels vs the numpy oracle
def project(points, previous, member, radius, arena=ARENA):
    """The package's projection (``finish_substeps``, bodies in robot order) on fresh copies."""
    moved = points.copy()
    w, n, _ = points.shape
    order = np.tile(np.arange(n, dtype=np.int64), (w, 1))
    records = np.zeros((w, n, 4))
    kernels.finish_substeps(points.copy(), order, moved, previous.copy(), member.copy(), radius,
                            np.asarray(arena, dtype=np.float64), records)
    np.testing.assert_array_equal(records[..., :2], moved)  # the bodies get the projected positions
    return moved


def jammed_crowds(n_worlds=4, n_robots=40, radius=0.7, seed=0):
    """Feasible grids pushed by one substep far into each other: around their middle (even
    worlds) or into the arena's corner (odd worlds, too tight for the sweeps)."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n_robots)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n_robots]
    previous = np.stack([2.0 + 1.05 * radius * grid + rng.uniform(0, 0.02, grid.shape)
                         for _ in range(n_worlds)])
    centre = previous.mean(axis=1, keepdims=True)
    points = centre + rng.uniform(0.15, 0.35, (n_worlds, 1, 1)) * (previous - centre)
    points[1::2] = 0.25 * previous[1::2]
    return np.clip(points, 0.0, 10.0), previous


def one_point_release(n_worlds=3, n_robots=12):
    """Every robot of a world at one point (start and substep alike), one world in a corner."""
    spot = np.array([[5.0, 5.0], [2.0, 7.0], [0.0, 10.0]])[:n_worlds]
    points = np.repeat(spot[:, None, :], n_robots, axis=1)
    return points, points.copy()


def wall_crowds(n_worlds=5, n_robots=13, seed=1):
    """A feasible row along the bottom wall, pushed into it and towards the left corner, unevenly."""
    rng = np.random.default_rng(seed)
    x = 0.2 + 0.75 * np.arange(n_robots)
    previous = np.stack([np.c_[x, rng.uniform(0.1, 0.15, n_robots)] for _ in range(n_worlds)])
    push = np.stack([-rng.uniform(0.1, 1.5, previous.shape[:2]), -np.ones(previous.shape[:2])], -1)
    return np.clip(previous + push, 0.0, 10.0), previous


def violations(points, member, radius):
    """Member pairs closer than the guarantee allows, per world: (n_worlds,) int."""
    d = np.linalg.norm(points[:, :, None] - points[:, None], axis=-1)
    pair = member[:, :, None] & member[:, None, :] & ~np.eye(points.shape[1], dtype=bool)
    return ((d < radius - 1e-9) & pair).sum(axis=(1, 2)) // 2


@pytest.mark.parametrize("case", ["jammed", "one_point", "walls", "members"])
def test_projection_kernel_matches_the_numpy_oracle(case):
    radius = 0.7
    points, previous = {"jammed": jammed_crowds, "one_point": one_point_release, "walls": wall_crowds,
                        "members": jammed_crowds}[case]()
    member = np.ones(points.shape[:2], dtype=bool)
    if case == "members":  # a third of the robots out of the space: they neither move nor block
        member = np.random.default_rng(2).random(member.shape) > 0.33
    expected = oracle.enforce_radius(points, previous, member, radius, np.asarray(ARENA))
    got = project(points, previous, member, radius)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    assert violations(points, member, radius).min() > 0  # every world needed the projection
    assert inside(got)
    np.testing.assert_array_equal(got[~member], points[~member])
    if case == "one_point":  # infeasible at the start: pushed apart, without the guarantee yet
        assert np.all(violations(got, member, radius) < violations(points, member, radius))
    else:  # feasible starts: the guarantee holds, by the projection or by going back
        assert not violations(got, member, radius).any()
    if case == "jammed":  # the crowd too tight for the sweeps: the fallback put robots back
        assert np.any(np.all(got == previous, axis=-1) & np.any(points != previous, axis=-1))


def test_projection_of_one_world_is_the_batched_one():
    points, previous = jammed_crowds(n_worlds=3, seed=4)
    member = np.ones(points.shape[:2], dtype=bool)
    batched = project(points, previous, member, 0.7)
    for k in range(3):
        moved, records = points[k].copy(), np.zeros((points.shape[1], 4))
        order = np.arange(points.shape[1], dtype=np.int64)
        kernels.finish_substep(points[k], order, moved, previous[k], member[k], 0.7,
                               np.asarray(ARENA, dtype=np.float64), records)
        np.testing.assert_array_equal(moved, batched[k])


def test_finish_substep_reads_the_native_body_order():
    # bodies stored 2, 0, 1 (as after a removal); robot 3 is not in the space and keeps its place
    raw = np.array([[12.0, 3.0], [1.0, 1.0], [5.0, -2.0], [0.0, 0.0]])
    order = np.array([2, 0, 1, -1])
    moved = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [7.0, 7.0]])
    records = np.zeros((4, 4))
    kernels.finish_substep(raw, order, moved, moved.copy(), np.array([1, 1, 1, 0], bool), 0.0,
                           np.asarray(ARENA, dtype=np.float64), records)
    np.testing.assert_array_equal(moved, [[1.0, 1.0], [5.0, 0.0], [10.0, 3.0], [7.0, 7.0]])
    np.testing.assert_array_equal(records[:3, :2], [[10.0, 3.0], [1.0, 1.0], [5.0, 0.0]])


def test_contact_kernel_matches_the_numpy_oracle():
    rng = np.random.default_rng(6)
    pos = rng.uniform(0.0, 10.0, (400, 4, 2))
    pos[::4, :, 0] = rng.uniform(0.0, 0.5, (100, 4))  # by the left wall
    vel = rng.uniform(-1.0, 1.0, pos.shape)
    vel[::5, 1] = vel[::5, 0]  # equal velocities: no relative motion
    act = rng.random((400, 4)) > 0.1
    out = np.zeros(400, dtype=bool)
    for radius in (0.5, 2.0):
        kernels.contact_worlds(pos, vel, 1.5, act, np.asarray(ARENA, dtype=np.float64), radius, out)
        expected = oracle.contact_worlds(pos, vel, 1.5, act, radius, np.asarray(ARENA))
        np.testing.assert_array_equal(out, expected)
        assert 0 < expected.sum() < len(expected)


def test_step_follows_the_body_by_body_oracle():
    # today's model written out with pymunk's per-body API and the numpy projection
    start, radius = feasible_start(25, 0.8, seed=3), 0.8
    fast = RobotPhysics(start, radius, ARENA, substeps=10)
    slow = RobotPhysics(start, radius, ARENA, substeps=10)
    centre = np.array([5.0, 5.0])
    for t in range(12):
        if t == 6:  # a failure in the crowd: the space's native body order is no longer the robots'
            fast.remove(3)
            slow.remove(3)
            assert fast._order.tolist() != sorted(fast._order.tolist())
        towards = centre - fast.positions
        u = 3.0 * towards / np.maximum(np.linalg.norm(towards, axis=1, keepdims=True), 1e-12)
        np.testing.assert_allclose(fast.step(u, 0.5), oracle.oracle_step(slow, u, 0.5),
                                   rtol=1e-12, atol=1e-12)
        assert fast._stale is False  # every step had contacts: the oracle's case
    assert min_distance(fast.positions) < radius + 1e-3  # they did collide


def test_many_worlds_in_contact_move_as_batches_of_one():
    # sixteen jammed worlds in one call: each is bit for bit its own batch of one and RobotPhysics
    radius, n_worlds = 0.6, 16
    start = np.stack([feasible_start(12, radius, seed=s) for s in range(n_worlds)])
    batch = BatchedPhysics(start, radius, ARENA)
    alone = [BatchedPhysics(start[k : k + 1], radius, ARENA) for k in range(n_worlds)]
    singles = [RobotPhysics(start[k], radius, ARENA) for k in range(n_worlds)]
    rng = np.random.default_rng(9)
    in_contact = []
    for _ in range(10):
        towards = np.array([5.0, 5.0]) - batch.positions
        u = 3.0 * towards / np.maximum(np.linalg.norm(towards, axis=-1, keepdims=True), 1e-12)
        u += rng.uniform(-0.5, 0.5, u.shape)
        out = batch.step(u, 0.5)
        in_contact.append(sum(space is not None for space in batch._spaces))
        for k in range(n_worlds):
            np.testing.assert_array_equal(out[k], alone[k].step(u[k : k + 1], 0.5)[0])
            np.testing.assert_array_equal(out[k], singles[k].step(u[k], 0.5))
    assert in_contact[-1] == n_worlds  # every world's crowd in contact, all in one call


def test_deepcopy_mid_contact_continues_identically():
    # pymunk rebuilds a copied space's index, so two copies (as InfoGatherEnv keeps) agree bit for bit
    start, radius = crowd_worlds()
    batch = BatchedPhysics(start, radius, ARENA)
    commands = world_commands(3, 9, 12, seed=8, speed=2.0)
    for u in commands[:4]:
        batch.step(u, 0.5)
    clone, twin = copy.deepcopy(batch), copy.deepcopy(batch)
    assert all(space is not None for space in clone._spaces)
    assert clone._spaces[0].space is not batch._spaces[0].space
    for u in commands[4:]:
        out = clone.step(u, 0.5)
        np.testing.assert_array_equal(out, twin.step(u, 0.5))
        assert all(min_distance(world) >= radius - TOL for world in out)


_THREADS_SCRIPT = r"""
import numba
import numpy as np
from tests.oracles import oracle_physics as oracle
from tests.unit.test_physics import ARENA, jammed_crowds, one_point_release, project, wall_crowds
from infogather_env import _physics_kernels as kernels
from infogather_env.batched_physics import BatchedPhysics

assert numba.config.NUMBA_NUM_THREADS == 2, numba.config.NUMBA_NUM_THREADS
results = {}
for n in (1, 2):
    numba.set_num_threads(n)
    rng = np.random.default_rng(0)
    parts = []
    for make in (jammed_crowds, one_point_release, wall_crowds):
        points, previous = make()
        parts.append(project(points, previous, np.ones(points.shape[:2], bool), 0.7))
    pos, vel = rng.uniform(0, 10, (200, 5, 2)), rng.uniform(-1, 1, (200, 5, 2))
    out = np.zeros(200, bool)
    kernels.contact_worlds(pos, vel, 1.0, np.ones((200, 5), bool), np.asarray(ARENA, float), 1.0, out)
    parts.append(out)
    start = np.stack([np.random.default_rng(s).uniform(3, 7, (10, 2)) for s in range(8)])
    batch = BatchedPhysics(start, 0.6, ARENA)
    commands = np.random.default_rng(1).uniform(-2, 2, (6, 8, 10, 2))
    parts += [batch.step(u, 0.5) for u in commands]
    results[n] = parts
for a, b in zip(results[1], results[2]):
    assert np.array_equal(a, b), "physics results depend on the threads"
print("same")
"""


def test_kernels_are_bit_identical_on_one_and_two_threads():
    """NUMBA_NUM_THREADS=2 in a fresh process: projection, contact test and steps at 1 and 2 threads."""
    assert run_with_two_numba_threads(_THREADS_SCRIPT).strip().endswith("same")


def test_physics_substeps_is_bounded():
    base = scenarios.get("indoor")
    assert base.replace(physics_substeps=10_000).physics_substeps == 10_000
    with pytest.raises(ValueError, match="physics_substeps"):
        base.replace(physics_substeps=10**9)  # would hang every step


@pytest.mark.parametrize("start", ["center", "point"])
def test_vector_env_worlds_in_contact_follow_the_reference_env(start):
    # robots packed at the radius (center) or released at one point: contacts from the first step,
    # each world of vector_env against ReferenceEnv (a RobotPhysics) with its seed
    from tests.configs import SMALL
    from tests.oracles.reference_env import ReferenceEnv
    from tests.unit.test_vector_env import check_against_singles

    venv, singles = check_against_singles(3, 15, single=ReferenceEnv, scenario="indoor", start=start,
                                          failures={"robot_2": 6}, **SMALL)
    assert all(space is not None for space in venv._state.physics._spaces)  # pymunk was needed
    for k, env in enumerate(singles):
        np.testing.assert_array_equal(venv._state.positions[k], env.positions)
