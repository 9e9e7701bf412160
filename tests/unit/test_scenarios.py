"""Tests of infogather_env.scenarios: validation, the paper's presets, overrides and starts."""

import dataclasses

import numpy as np
import pytest

from infogather_env import Scenario, scenarios
from infogather_env.scenarios import NAMED_STARTS, parse_overrides, start_positions
from infogather_env.world import Partition

INDOOR_RADII = (2.0, 2.1, 2.2, 2.3, 2.4)
INDOOR_PMAX = (0.95, 0.9, 0.85, 0.8, 0.75)
NAN, INF = float("nan"), float("inf")

# (field, bad value): every field of Scenario, each bad value must raise ValueError naming it
BAD_VALUES = [
    ("partition", "hexagons"),
    ("partition", None),
    ("n_robots", 0),
    ("n_robots", -2),
    ("n_robots", 2.5),
    ("n_robots", True),
    ("n_robots", "5"),
    ("sensor_radii", (2.0, 2.1)),
    ("sensor_radii", ()),
    ("sensor_radii", (2.0, 2.1, 0.0, 2.3, 2.4)),
    ("sensor_radii", (2.0, 2.1, -1.0, 2.3, 2.4)),
    ("sensor_radii", (2.0, NAN, 2.2, 2.3, 2.4)),
    ("sensor_radii", (2.0, INF, 2.2, 2.3, 2.4)),
    ("sensor_radii", "abcde"),
    ("max_accuracy", 1.5),
    ("max_accuracy", (0.95, 0.9, 0.85, 0.8, 1.0)),
    ("max_accuracy", (0.95, 0.9, 0.85, 0.8, 1.5)),
    ("max_accuracy", (0.95, 0.9, 0.85, 0.8, 0.4)),  # below 1/V = 0.5
    ("max_accuracy", (0.95, 0.9, 0.85, 0.8, 0.5)),  # 1/V: a sensor that never informs
    ("max_accuracy", (0.95, 0.9, 0.85, 0.8, NAN)),
    ("max_accuracy", (0.95, 0.9)),
    ("min_accuracy", 0.0),
    ("min_accuracy", 1.0),
    ("min_accuracy", -0.1),
    ("min_accuracy", NAN),
    ("min_accuracy", 0.96),  # above every max_accuracy
    ("min_accuracy", 0.3),  # not 1/V: far sensors would be informative
    ("min_accuracy", 0.7),
    ("min_accuracy", "half"),
    ("n_values", 1),
    ("n_values", 0),
    ("n_values", 2.5),
    ("n_values", 128),  # states are int8 (docs/ARCHITECTURE.md): at most 127 values
    ("n_values", 200),
    ("n_state_samples", 0),
    ("n_state_samples", -5),
    ("n_state_samples", 10.0),
    ("n_obs_samples", 0),
    ("n_obs_samples", 1.5),
    ("n_consensus_rounds", -1),
    ("n_consensus_rounds", 1.5),
    ("n_consensus_rounds", None),
    ("comm_radius", -1.0),
    ("comm_radius", NAN),
    ("comm_radius", "far"),
    ("safety_radius", -0.5),
    ("safety_radius", INF),
    ("safety_radius", NAN),
    ("control_gain", -1.0),
    ("control_gain", INF),
    ("control_gain", NAN),
    ("max_speed", 0.0),
    ("max_speed", -0.1),
    ("max_speed", INF),
    ("max_speed", NAN),
    ("sample_period", 0.0),
    ("sample_period", -2.0),
    ("sample_period", INF),
    ("stay_probability", -0.1),
    ("stay_probability", 1.1),
    ("stay_probability", NAN),
    ("truth_flip_probability", -0.1),
    ("truth_flip_probability", 1.5),
    ("start", "nowhere"),
    ("start", ((0.0, 0.0),)),  # one position for five robots
    ("start", ((0.0, 0.0, 0.0),) * 5),
    ("start", ((NAN, 0.0),) * 5),
    ("start", ((1.0, -1.0),) * 5),  # all on one spot, closer than safety_radius = 1
    ("start", 3),
    ("arena", ((0.0, 0.0), (-1.0, 1.0))),
    ("arena", ((0.0, 0.0), (0.0, 1.0))),
    ("arena", "everywhere"),
    ("arena", ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))),
    ("arena", ((NAN, 0.0), (1.0, 1.0))),
    ("arena", ((-INF, -INF), (INF, INF))),
    ("arena", ((0.0, 0.0), (1.0, 1.0))),  # does not hold the starts
    ("sensor_profile", "cubic"),
    ("sensor_profile", None),
    ("common_random_numbers", "no"),  # bool("no") is True
    ("common_random_numbers", "false"),
    ("common_random_numbers", 2),
    ("resample_threshold", -0.1),
    ("resample_threshold", 1.5),
    ("resample_threshold", NAN),
    ("consensus_rule", "gossip"),
    ("physics_substeps", 0),
    ("dtype", "float16"),
    ("dtype", None),
    ("physics_substeps", 2.5),
    ("release_interval", -1),
    ("release_interval", 1.5),
    ("release_interval", True),
    ("sampled_estimator", "exact"),
    ("resample_sensors", "yes"),
    ("random_partition", "yes"),
    ("random_partition", True),  # the indoor hexagons do not tile their box
]


def _id(case):
    field, value = case
    return f"{field}={value!r}"[:40]


@pytest.mark.parametrize("field, value", BAD_VALUES, ids=[_id(c) for c in BAD_VALUES])
def test_bad_value_raises_naming_the_field(field, value):
    base = scenarios.get("indoor")
    with pytest.raises(ValueError) as excinfo:
        base.replace(**{field: value})
    assert field in str(excinfo.value), str(excinfo.value)
    # the dataclass's own validation, without replace()'s conveniences
    with pytest.raises(ValueError) as excinfo:
        dataclasses.replace(base, **{field: value})
    assert field in str(excinfo.value), str(excinfo.value)


def test_bad_values_table_covers_every_field():
    fields = {f.name for f in dataclasses.fields(Scenario)}
    assert fields == {field for field, _ in BAD_VALUES}


def test_good_values_are_accepted_and_normalized():
    base = scenarios.get("indoor")
    sc = base.replace(
        n_robots=np.int64(5),
        sensor_radii=np.array(INDOOR_RADII),
        max_accuracy=list(INDOOR_PMAX),
        comm_radius=np.inf,
        safety_radius=0,
        common_random_numbers=np.True_,
        start=[[float(k), -1.0] for k in range(5)],
        arena=[[-5, -5], [20, 20]],
    )
    assert sc.n_robots == 5 and type(sc.n_robots) is int
    assert sc.sensor_radii == INDOOR_RADII and isinstance(sc.sensor_radii, tuple)
    assert sc.max_accuracy == INDOOR_PMAX and isinstance(sc.max_accuracy, tuple)
    assert sc.comm_radius == np.inf
    assert sc.common_random_numbers is True
    assert sc.start == tuple((float(k), -1.0) for k in range(5))
    assert sc.arena == ((-5.0, -5.0), (20.0, 20.0))
    assert sc.bounds == sc.arena
    hash(sc)  # hashable (frozen, tuples only)


def test_scenario_is_frozen():
    sc = scenarios.get("indoor")
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.n_robots = 3


# ------------------------------------------------------------------ presets
def test_preset_names():
    assert scenarios.names() == [
        "indoor", "outdoor", "swarm100", "swarm100_staggered", "swarm100_spread"
    ]
    with pytest.raises(ValueError, match="scenario"):
        scenarios.get("nope")


def test_indoor_preset_is_tables_i_and_ii():
    sc = scenarios.get("indoor")
    assert sc.n_cells == 10
    assert sc.n_robots == 5
    assert sc.sensor_radii == INDOOR_RADII
    assert sc.max_accuracy == INDOOR_PMAX
    assert sc.min_accuracy == 0.5
    assert sc.n_values == 2
    assert sc.n_state_samples == sc.n_obs_samples == 500
    assert sc.n_consensus_rounds == 3
    assert sc.comm_radius == 3.0
    assert sc.safety_radius == 1.0
    assert sc.control_gain == 10.0
    assert sc.max_speed == 0.1
    assert sc.sample_period == 2.0
    assert sc.stay_probability == 0.99
    assert sc.truth_flip_probability == 0.0
    assert sc.max_step == pytest.approx(0.2)
    # hexagons 2 m wide in a strip about 10 m long
    (x0, y0), (x1, y1) = sc.partition.bounds
    assert 9.0 <= x1 - x0 <= 12.0 and y1 - y0 < x1 - x0
    assert np.allclose(sc.partition.areas, sc.partition.areas[0])


def test_outdoor_preset_is_table_iii():
    sc = scenarios.get("outdoor")
    assert sc.n_cells == 58
    assert sc.partition.bounds == ((0.0, 0.0), (150.0, 150.0))
    assert sc.n_robots == 5
    assert sc.sensor_radii == (30.0, 32.5, 35.0, 37.5, 40.0)
    assert sc.max_accuracy == INDOOR_PMAX  # Table I, common to both experiments
    assert sc.min_accuracy == 0.5
    assert sc.n_state_samples == sc.n_obs_samples == 500
    assert sc.n_consensus_rounds == 3
    assert sc.comm_radius == 50.0
    assert sc.safety_radius == 10.0
    assert sc.control_gain == 5.0
    assert sc.max_speed == 3.0
    assert sc.sample_period == 1.0
    assert sc.stay_probability == 0.95
    np.testing.assert_allclose(sc.partition.areas.sum(), 150.0 * 150.0, rtol=1e-9)
    # heterogeneous cells
    assert sc.partition.areas.std() > 0.05 * sc.partition.areas.mean()


@pytest.mark.parametrize("name, start", [("swarm100", "point"), ("swarm100_spread", "spread")])
def test_swarm_presets(name, start):
    sc = scenarios.get(name)
    indoor = scenarios.get("indoor")
    assert sc.n_robots == 100
    assert sc.start == start
    assert sc.comm_radius == 1.5
    assert sc.safety_radius == 0.0
    assert sc.partition == indoor.partition
    # sensors drawn from the indoor set, radius and accuracy paired as in Table I
    pairs = set(zip(sc.sensor_radii, sc.max_accuracy))
    assert pairs <= set(zip(INDOOR_RADII, INDOOR_PMAX))
    assert len(pairs) > 1
    for field in ("n_values", "min_accuracy", "n_state_samples", "n_obs_samples",
                  "n_consensus_rounds", "control_gain", "max_speed", "sample_period",
                  "stay_probability"):
        assert getattr(sc, field) == getattr(indoor, field), field
    # the two swarm presets differ only in their start
    other = scenarios.get("swarm100_spread" if name == "swarm100" else "swarm100")
    assert sc.replace(start=other.start) == other


def test_presets_are_fresh_and_equal():
    assert scenarios.get("outdoor") == scenarios.get("outdoor")
    assert scenarios.get("indoor") is not scenarios.get("indoor")


def test_swarm100_point_start_sees_exactly_one_cell():
    sc = scenarios.get("swarm100")
    pts = start_positions(sc)
    assert pts.shape == (100, 2)
    d = np.linalg.norm(pts[:, None] - sc.partition.centers[None], axis=-1)  # (nr, nw)
    in_reach = d < np.asarray(sc.sensor_radii)[:, None]
    assert np.all(in_reach.sum(axis=1) == 1)
    assert len(set(np.argmax(in_reach, axis=1))) == 1  # the same cell for every robot
    # outside the environment: below the partition
    assert np.all(pts[:, 1] < sc.partition.bounds[0][1])


def test_swarm100_spread_start_is_spread():
    sc = scenarios.get("swarm100_spread")
    pts = start_positions(sc)
    assert len(np.unique(pts, axis=0)) == 100
    (x0, y0), (x1, _) = sc.partition.bounds
    assert np.all((pts[:, 0] >= x0) & (pts[:, 0] <= x1))


# ------------------------------------------------------------------ starts
@pytest.mark.parametrize("name", ["indoor", "outdoor", "swarm100", "swarm100_spread"])
def test_start_positions_inside_bounds(name):
    sc = scenarios.get(name)
    pts = start_positions(sc)
    assert pts.shape == (sc.n_robots, 2) and pts.dtype == np.float64
    lo, hi = np.asarray(sc.bounds)
    assert np.all(pts >= lo) and np.all(pts <= hi)
    # bounds: the partition's box with a margin (of the largest radius)
    (x0, y0), (x1, y1) = sc.partition.bounds
    margin = max(sc.sensor_radii)
    assert np.all(lo <= np.array([x0, y0]) - margin + 1e-9)
    assert np.all(hi >= np.array([x1, y1]) + margin - 1e-9)


@pytest.mark.parametrize("start", NAMED_STARTS)
@pytest.mark.parametrize("name", ["indoor", "outdoor"])
@pytest.mark.parametrize("n_robots", [1, 2, 8, 12, 20, 40])
def test_named_starts_adapt_to_n_robots(name, start, n_robots):
    sc = scenarios.get(name).replace(n_robots=n_robots, start=start)
    pts = start_positions(sc)
    assert pts.shape == (n_robots, 2)
    assert np.all(np.isfinite(pts))
    lo, hi = np.asarray(sc.bounds)
    assert np.all(pts >= lo) and np.all(pts <= hi)
    if n_robots > 1:
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(n_robots) * 1e9
        assert d.min() >= sc.safety_radius - 1e-9


@pytest.mark.parametrize("start", ["bottom_edge", "spread"])
def test_edge_starts_are_below_or_on_the_bottom_edge(start):
    sc = scenarios.get("indoor").replace(start=start)
    pts = start_positions(sc)
    y0 = sc.partition.bounds[0][1]
    if start == "spread":
        np.testing.assert_allclose(pts[:, 1], y0)
    else:
        assert np.all(pts[:, 1] < y0)
    assert len(np.unique(pts[:, 0])) == sc.n_robots


def test_explicit_start_needs_new_positions_for_new_n_robots():
    sc = scenarios.get("indoor").replace(start=[(float(k), -1.0) for k in range(5)])
    with pytest.raises(ValueError, match="start"):
        sc.replace(n_robots=3)
    sc3 = sc.replace(n_robots=3, start=[(0.0, -1.0), (2.0, -1.0), (4.0, -1.0)])
    assert sc3.n_robots == 3 and len(sc3.sensor_radii) == 3


# ------------------------------------------------------------------ min_accuracy = 1 / V
@pytest.mark.parametrize("n_values", [2, 3, 4])
def test_min_accuracy_defaults_to_one_over_n_values(n_values):
    sc = scenarios.get("indoor", n_values=n_values)
    assert sc.min_accuracy == 1.0 / n_values and type(sc.min_accuracy) is float
    # the explicit allowed value is the same scenario
    assert sc.replace(min_accuracy=1.0 / n_values) == sc
    assert dataclasses.replace(sc, min_accuracy=None) == sc


def test_table_i_min_accuracy_is_unchanged():
    # V = 2: p_min = 0.5 exactly, as in Table I, whether given or defaulted
    sc = scenarios.get("indoor")
    assert sc.min_accuracy == 0.5
    assert sc.replace(min_accuracy=0.5) == sc


@pytest.mark.parametrize("n_values, bad", [(2, 0.3), (2, 0.7), (3, 0.5), (4, 0.3)])
def test_min_accuracy_other_than_one_over_v_is_refused(n_values, bad):
    with pytest.raises(ValueError) as excinfo:
        scenarios.get("indoor", n_values=n_values, min_accuracy=bad)
    msg = str(excinfo.value)
    assert msg.startswith("min_accuracy:"), msg
    assert repr(1.0 / n_values) in msg and repr(bad) in msg, msg


def test_replace_n_values_on_a_preset_adapts_min_accuracy():
    sc = scenarios.get("outdoor").replace(n_values=3)
    assert sc.n_values == 3 and sc.min_accuracy == 1.0 / 3
    assert sc.replace(n_values=2) == scenarios.get("outdoor")
    # the dataclass itself keeps the old p_min and refuses it for the new V
    with pytest.raises(ValueError, match="min_accuracy"):
        dataclasses.replace(scenarios.get("outdoor"), n_values=3)


@pytest.mark.parametrize("n_values, pmax", [(3, 0.3), (3, 1.0 / 3), (4, 0.25), (2, 1.0)])
def test_max_accuracy_must_exceed_one_over_v(n_values, pmax):
    with pytest.raises(ValueError, match="max_accuracy") as excinfo:
        scenarios.get("indoor", n_values=n_values, max_accuracy=(0.9, 0.9, 0.9, 0.9, pmax))
    assert "1/n_values" in str(excinfo.value)
    # just above 1/V is fine
    sc = scenarios.get("indoor", n_values=n_values, max_accuracy=(0.9,) * 4 + (1.0 / n_values + 1e-3,))
    assert sc.max_accuracy[-1] > sc.min_accuracy


# ------------------------------------------------------------------ replace / get / parse
def test_replace_unknown_field():
    with pytest.raises(ValueError, match="bogus"):
        scenarios.get("indoor").replace(bogus=1)
    with pytest.raises(ValueError, match="bogus"):
        scenarios.get("indoor", bogus=1)


def test_replace_returns_a_validated_copy():
    base = scenarios.get("indoor")
    sc = base.replace(n_consensus_rounds=10)
    assert sc.n_consensus_rounds == 10 and base.n_consensus_rounds == 3
    assert sc == dataclasses.replace(base, n_consensus_rounds=10)
    assert base.replace() == base
    assert scenarios.get("indoor", n_consensus_rounds=10) == sc
    assert scenarios.get(sc) is sc


@pytest.mark.parametrize("n", [1, 3, 7, 8, 11])
def test_n_robots_repeats_tuples_cyclically(n):
    sc = scenarios.get("outdoor").replace(n_robots=n)
    radii = (30.0, 32.5, 35.0, 37.5, 40.0)
    assert sc.sensor_radii == tuple(radii[i % 5] for i in range(n))
    assert sc.max_accuracy == tuple(INDOOR_PMAX[i % 5] for i in range(n))
    # explicit tuples are kept
    sc2 = scenarios.get("outdoor").replace(n_robots=2, sensor_radii=(31.0, 33.0))
    assert sc2.sensor_radii == (31.0, 33.0) and sc2.max_accuracy == INDOOR_PMAX[:2]


def test_parse_overrides():
    parsed = parse_overrides(
        [
            "n_consensus_rounds=10",
            "comm_radius=2.5",
            "start=point",
            "sensor_radii=(1.0, 2.0, 3.0, 4.0, 5.0)",
            "common_random_numbers=True",
            " safety_radius = 0",
        ]
    )
    assert parsed == {
        "n_consensus_rounds": 10,
        "comm_radius": 2.5,
        "start": "point",
        "sensor_radii": (1.0, 2.0, 3.0, 4.0, 5.0),
        "common_random_numbers": True,
        "safety_radius": 0,
    }
    assert type(parsed["n_consensus_rounds"]) is int
    sc = scenarios.get("indoor", **parsed)
    assert sc.n_consensus_rounds == 10 and sc.start == "point" and sc.safety_radius == 0.0
    assert parse_overrides([]) == {}
    assert parse_overrides(["start=[(0, 0), (1, 1)]"]) == {"start": [(0, 0), (1, 1)]}


@pytest.mark.parametrize("pair, word", [("n_robots", "FIELD=VALUE"), ("bogus=1", "bogus"),
                                        ("=3", "field")])
def test_parse_overrides_errors(pair, word):
    with pytest.raises(ValueError, match=word):
        parse_overrides([pair])


@pytest.mark.parametrize("text", ["false", "False", "0", "no"])
def test_parse_overrides_false_is_not_true(text):
    """``--set common_random_numbers=false`` must not switch the option on."""
    try:
        sc = scenarios.get("indoor", **parse_overrides([f"common_random_numbers={text}"]))
    except ValueError as exc:  # rejecting the spelling is acceptable
        assert "common_random_numbers" in str(exc)
    else:
        assert sc.common_random_numbers is False


# ------------------------------------------------------------------ custom partitions
def test_custom_partition_scenario():
    squares = [
        np.array([[i, j], [i + 1, j], [i + 1, j + 1], [i, j + 1]], float)
        for i in range(3)
        for j in range(2)
    ]
    part = Partition.from_polygons(squares)
    sc = Scenario(partition=part, n_robots=2, sensor_radii=(1.0, 1.5), max_accuracy=(0.9, 0.8))
    assert sc.n_cells == 6
    pts = start_positions(sc)
    lo, hi = np.asarray(sc.bounds)
    assert np.all(pts >= lo) and np.all(pts <= hi)


def test_unknown_keyword_is_a_type_error_in_pythons_words():
    """Callers that probe a keyword (TorchRL's GymEnv and ``frameskip``) catch Python's TypeError;
    the package's own callers catch ValueError: the error is both."""
    with pytest.raises(scenarios.UnknownOption) as excinfo:
        scenarios.get("indoor", frameskip=4)
    err = excinfo.value
    assert isinstance(err, TypeError) and isinstance(err, ValueError)
    assert str(err).startswith("Scenario.replace() got an unexpected keyword argument 'frameskip' (")
    assert "n_consensus_rounds" in str(err)  # the fields are listed
    # several: the first in call order is named in Python's words, the others after it
    with pytest.raises(TypeError) as excinfo:
        scenarios.get("indoor").replace(zeta=1, n_robots=3, alpha=2)
    assert "unexpected keyword argument 'zeta'" in str(excinfo.value)
    assert "unexpected keyword argument 'alpha'" not in str(excinfo.value)
    assert "also unknown: 'alpha'" in str(excinfo.value)


# ------------------------------------------------------------------ kinds refused, never coerced
FLOAT_FIELDS = ["min_accuracy", "comm_radius", "safety_radius", "control_gain", "max_speed",
                "sample_period", "stay_probability", "truth_flip_probability", "resample_threshold"]
INT_FIELDS = ["n_robots", "n_values", "n_state_samples", "n_obs_samples", "n_consensus_rounds",
              "physics_substeps", "release_interval"]
NOT_A_FLOAT = [True, np.True_, False, "3.5", "0.5", 0.5 + 0j, 1j, 10**400, -(10**400), 2**63 + 1,
               np.longdouble("0.1"), [0.5], (0.5,), np.array([0.5]), object()]
NOT_AN_INT = [True, np.False_, 1.7, 5.0, np.float64(3.0), "3", 3 + 0j, None, 2**63, 10**400,
              [3], np.array(3.0)]


def test_the_kind_tables_cover_every_numeric_field():
    numeric = {f.name for f in dataclasses.fields(Scenario) if f.type in ("float", "int", "float | None")}
    assert numeric == set(FLOAT_FIELDS) | set(INT_FIELDS)


@pytest.mark.parametrize("value", NOT_A_FLOAT, ids=lambda v: type(v).__name__ + ":" + str(v)[:20]
                         if type(v).__module__ != "tests.test_scenarios" else "opaque")
@pytest.mark.parametrize("field", FLOAT_FIELDS)
def test_float_fields_refuse_other_kinds_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        scenarios.get("indoor", **{field: value})


@pytest.mark.parametrize("value", NOT_AN_INT, ids=repr)
@pytest.mark.parametrize("field", INT_FIELDS)
def test_int_fields_refuse_other_kinds_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        scenarios.get("indoor", **{field: value})


@pytest.mark.parametrize("field", ["sensor_radii", "max_accuracy"])
@pytest.mark.parametrize("element", [True, np.True_, "0.9", 0.9 + 0j, None, 10**400, 2**53 + 1, [0.9]],
                         ids=repr)
def test_per_robot_tuples_refuse_elements_of_other_kinds(field, element):
    values = list(getattr(scenarios.get("indoor"), field))
    values[3] = element
    with pytest.raises(ValueError, match=field):
        scenarios.get("indoor", **{field: tuple(values)})
    with pytest.raises(ValueError, match=field):
        scenarios.get("indoor", **{field: np.array(values, dtype=object)})


@pytest.mark.parametrize("element", [True, "1.0", 1j, None, 10**400], ids=repr)
def test_start_and_arena_refuse_coordinates_of_other_kinds(element):
    start = [[float(k), -1.0] for k in range(5)]
    start[2][1] = element
    with pytest.raises(ValueError, match="start"):
        scenarios.get("indoor", start=start)
    with pytest.raises(ValueError, match="arena"):
        scenarios.get("indoor", arena=[[-5.0, element], [20.0, 20.0]])


@pytest.mark.parametrize("field, value", [
    ("comm_radius", np.float32(2.5)), ("safety_radius", np.int64(0)), ("control_gain", 7),
    ("n_robots", np.uint8(5)), ("release_interval", np.int32(3)), ("comm_radius", 2**62),
    ("stay_probability", np.float16(0.5)), ("n_state_samples", 2**40),
])
def test_real_numpy_and_python_numbers_are_kept_exactly(field, value):
    sc = scenarios.get("indoor", **{field: value})
    stored = getattr(sc, field)
    assert stored == value and type(stored) is (int if field in INT_FIELDS else float)


# ------------------------------------------------------------------ extreme counts
def test_release_step_must_fit_the_int64_step_count():
    top = (2**63 - 1) // 4  # five robots: robot 4 is released at step 4 k
    assert scenarios.get("indoor", release_interval=top).release_interval == top
    with pytest.raises(ValueError, match="release_interval"):
        scenarios.get("indoor", release_interval=top + 1)


@pytest.mark.parametrize("field, top", [
    ("n_robots", scenarios.MAX_ROBOTS), ("n_consensus_rounds", scenarios.MAX_CONSENSUS_ROUNDS),
    ("physics_substeps", scenarios.MAX_PHYSICS_SUBSTEPS),
])
def test_counts_whose_cost_grows_with_them_have_a_stated_top(field, top):
    over = {"n_robots": {"safety_radius": 0.0, "start": "point"}}.get(field, {})
    with pytest.raises(ValueError, match=f"{field}: must be an integer >= . and <= {top}"):
        scenarios.get("swarm100", **{field: top + 1}, **over)


def test_a_step_longer_than_any_float_is_refused_by_both_names():
    with pytest.raises(ValueError, match="max_speed, sample_period"):
        scenarios.get("indoor", max_speed=1e300, sample_period=1e10)


def test_parse_overrides_reads_inf_and_nan_as_floats():
    assert parse_overrides(["comm_radius=inf"]) == {"comm_radius": float("inf")}
    assert parse_overrides(["comm_radius=-Infinity"]) == {"comm_radius": -float("inf")}
    assert np.isnan(parse_overrides(["stay_probability=nan"])["stay_probability"])
    assert scenarios.get("indoor", **parse_overrides(["comm_radius=inf"])).comm_radius == np.inf


# ------------------------------------------------------------------ the start separation check
@pytest.mark.parametrize("seed", range(6))
def test_separation_check_agrees_with_all_pairs(seed):
    """Nearest neighbours (O(n_r) memory) against every pair's distance, on random starts."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 40))
    start = rng.uniform([0.0, -3.0], [11.0, 0.0], size=(n, 2))
    pairs = np.linalg.norm(start[:, None] - start[None], axis=-1) + np.diag(np.full(n, np.inf))
    base = scenarios.get("indoor", n_robots=n)
    for radius in np.quantile(pairs[np.isfinite(pairs)], [0.0, 0.01, 0.5]) + [-1e-6, 1e-3, 0.0]:
        ok = pairs.min() >= radius - 1e-9
        try:
            base.replace(start=start, safety_radius=float(radius))
        except ValueError as err:
            assert not ok and "safety_radius" in str(err)
        else:
            assert ok


def test_many_robots_are_validated_without_pairwise_arrays():
    import tracemalloc

    n = 30_000  # their (n_r, n_r, 2) float64 distances would be 13 GiB
    start = np.stack([np.arange(n) * 1e-3, np.full(n, -1.0)], axis=1)  # 1 mm apart, in a row
    tracemalloc.start()
    sc = scenarios.get("swarm100", n_robots=n, start=start, safety_radius=1e-3,
                       sensor_radii=np.full(n, 2.0), max_accuracy=np.full(n, 0.9))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert sc.n_robots == n
    assert peak < 2**27
    with pytest.raises(ValueError, match="closer than safety_radius"):
        sc.replace(safety_radius=1.1e-3)
