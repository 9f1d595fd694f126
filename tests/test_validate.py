"""Invalid states, actions and params: one-line errors on the host, checkify checks on request."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.sim.env import EnvConfig, TrafficEnv
from jaxplan.sim.types import EnvParams
from jaxplan.sim.validate import check_action, check_params, check_state

ENV = TrafficEnv(EnvConfig(reward_split="paper", lane_change_check=False))
P = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), EnvParams())
CHECKED = jax.jit(ENV.checked_step)


@pytest.fixture(scope="module")
def state():
    return ENV.reset(jax.random.key(0), P)[1]


@pytest.mark.parametrize(
    "field, value, words",
    [
        (
            "lambda_e",
            float("nan"),
            "EnvParams.lambda_e=nan is invalid: must be a finite number >= 0",
        ),
        ("lambda_c", -0.1, "EnvParams.lambda_c=-0.1"),
        ("v_ref", 0.0, "EnvParams.v_ref=0.0 is invalid: must be a finite number > 0"),
        ("num_lanes", 2.5, "EnvParams.num_lanes=2.5 is invalid: must be an integer >= 1"),
        ("decel", 1.0, "must be a finite number < 0"),
        ("ped_prob", 1.5, "must be a number in [0, 1]"),
        ("ring_length", float("inf"), "EnvParams.ring_length=inf"),
    ],
)
def test_bad_params_name_the_field(field, value, words):
    with pytest.raises(ValueError) as e:
        check_params(P.replace(**{field: jnp.float32(value)}))
    assert words in str(e.value) and "\n" not in str(e.value)


def test_batched_params_and_good_params_pass():
    check_params(P)
    batched = jax.tree.map(lambda x: jnp.broadcast_to(x, (3,) + x.shape), P)
    check_params(batched)
    bad = batched.replace(lambda_e=jnp.asarray([0.5, jnp.nan, 0.5], jnp.float32))
    with pytest.raises(ValueError, match=r"lambda_e=nan \(an element of a \(3,\) array\)"):
        check_params(bad)


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("v", float("nan"), "ego.v=nan is invalid: must be a finite speed >= 0 m/s"),
        ("v", float("inf"), "ego.v=inf"),
        ("v", -1.0, "ego.v=-1.0"),
        ("yaw", 1.5, "ego.yaw=1.5 is invalid: must be finite, |yaw| <= 1.2 rad"),
        ("s", float("nan"), "ego.s=nan"),
    ],
)
def test_bad_states_name_the_field(state, field, value, words):
    bad = state.replace(ego=state.ego.replace(**{field: jnp.float32(value)}))
    with pytest.raises(ValueError) as e:
        check_state(bad, P)
    assert words in str(e.value)
    check_state(state, P)


def test_a_free_walker_crossing_must_start_within_its_turn_around_points(state):
    """A free walker with a lateral speed 1 m outside [l_lo, l_hi] is refused, naming its l and
    the bounds; the same walker at a bound, a walker along the road (vl = 0) outside its bounds,
    and a crossing pedestrian (it waits on a kerb) pass."""
    m = state.peds.s.shape[0]
    one = jnp.arange(m) == 0

    def walker(l, vl, crossing=False):
        p = state.peds
        return state.replace(
            peds=p.replace(
                l=jnp.where(one, l, p.l),
                vl=jnp.where(one, vl, p.vl),
                l_lo=jnp.where(one, -4.5, p.l_lo),
                l_hi=jnp.where(one, 4.5, p.l_hi),
                active=p.active | one,
                crossing=jnp.where(one, crossing, p.crossing),
            )
        )

    with pytest.raises(ValueError) as e:
        check_state(walker(-5.5, 1.2), P)
    assert "peds.l=-5.5 is invalid" in str(e.value) and "[-4.5, 4.5]" in str(e.value)
    check_state(walker(-4.5, 1.2), P)
    check_state(walker(-5.5, 0.0), P)
    check_state(walker(-5.5, 1.2, crossing=True), P)


@pytest.mark.parametrize(
    "action, words",
    [
        ([1], "must have shape (..., 2)"),
        ([1.5, 2], "must be integers"),
        ([float("nan"), 2], "must be integers"),
        ([3, 0], "path i must be in [0, 3) and speed j in [0, 4)"),
        ([0, -1], "speed j in [0, 4)"),
    ],
)
def test_bad_host_actions(action, words):
    with pytest.raises(ValueError) as e:
        check_action(action, ENV.num_actions)
    assert words in str(e.value)
    np.testing.assert_array_equal(check_action([2.0, 3.0], ENV.num_actions), [2, 3])


def test_jitted_step_refuses_wrong_action_shapes_and_dtypes(state):
    """At trace time: a 1-element action is not read as (1, 1), a float one is not truncated."""
    key = jax.random.key(1)
    with pytest.raises(ValueError, match=r"shape \(1,\).*must be an integer array of shape \(2,\)"):
        ENV.step(key, state, jnp.asarray([1], jnp.int32), P)
    with pytest.raises(ValueError, match="dtype float32 is invalid"):
        ENV.step(key, state, jnp.asarray([1.0, 2.0]), P)


def test_checkify_step_raises_on_nan_speed_and_out_of_range_action(state):
    key = jax.random.key(1)
    err, out = CHECKED(key, state, jnp.asarray([1, 2], jnp.int32), P)
    assert err.get() is None
    ref = ENV.step(key, state, jnp.asarray([1, 2], jnp.int32), P)
    np.testing.assert_allclose(out[2], ref[2], rtol=1e-6)  # the same step when nothing fails
    nan = state.replace(ego=state.ego.replace(v=jnp.float32(jnp.nan)))
    err, out = CHECKED(key, nan, jnp.asarray([1, 2], jnp.int32), P)
    with pytest.raises(Exception, match=r"ego.v=nan is invalid"):
        err.throw()
    assert bool(out[-1]["invalid_state"])  # the unchecked flag says so too
    err, out = CHECKED(key, state, jnp.asarray([1, 7], jnp.int32), P)
    with pytest.raises(Exception, match=r"action=\(1, 7\) is invalid"):
        err.throw()
    assert bool(out[-1]["invalid_action"])
    yaw = state.replace(ego=state.ego.replace(yaw=jnp.float32(1.5)))
    err, _ = CHECKED(key, yaw, jnp.asarray([1, 2], jnp.int32), P)
    with pytest.raises(Exception, match=r"ego.yaw=1.5"):
        err.throw()
    style = P.replace(lambda_e=jnp.float32(jnp.nan))
    err, _ = CHECKED(key, state, jnp.asarray([1, 2], jnp.int32), style)
    with pytest.raises(Exception, match=r"style weights"):
        err.throw()


def _edit(state, part, **fields):
    """``state`` with the first element of ``part``'s ``fields`` (ego: the field) replaced."""
    node = getattr(state, part)
    new = {}
    for name, value in fields.items():
        x = getattr(node, name)
        new[name] = jnp.float32(value) if x.ndim == 0 else x.at[0].set(value)
    return state.replace(**{part: node.replace(**new)})


AGREE_CASES = [
    ("yaw at the float32 bound", "ego", {"yaw": 1.2}, None),
    ("yaw at minus the bound", "ego", {"yaw": -1.2}, None),
    (
        "yaw one float32 step over",
        "ego",
        {"yaw": float(np.nextafter(np.float32(1.2), 2))},
        "ego.yaw",
    ),
    ("ego l nan", "ego", {"l": float("nan")}, "ego.l=nan"),
    ("ego s inf", "ego", {"s": float("inf")}, "ego.s=inf"),
    ("ego a_tau nan", "ego", {"a_tau": float("nan")}, "ego.a_tau=nan"),
    ("ego a_n inf", "ego", {"a_n": float("-inf")}, "ego.a_n=-inf"),
    ("others v < 0", "others", {"v": -1.0}, "others.v=-1.0"),
    ("others s nan", "others", {"s": float("nan")}, "others.s=nan"),
    ("others l nan", "others", {"l": float("nan")}, "others.l=nan"),
    ("others yaw inf", "others", {"yaw": float("inf")}, "others.yaw=inf"),
]


@pytest.mark.parametrize("case, part, fields, words", AGREE_CASES, ids=[c[0] for c in AGREE_CASES])
def test_checkify_and_host_checks_agree_on_every_field(state, case, part, fields, words):
    """yaw = 1.2 (float32 1.2000000477) passed jax.jit(checked_step) and failed check_state,
    and ego.l = NaN passed checked_step, on d9ea749. Now both take their rules from one list
    (validate.STATE_RULES) and compare in float32: both accept the same states, and both
    refuse the same ones naming the field."""
    s = _edit(state, part, **fields)
    err, _ = CHECKED(jax.random.key(1), s, jnp.asarray([1, 2], jnp.int32), P)
    if words is None:
        check_state(s, P)
        assert err.get() is None
        return
    with pytest.raises(ValueError) as host:
        check_state(s, P)
    assert words in str(host.value) and "\n" not in str(host.value)
    assert err.get() is not None and words in err.get(), err.get()


def test_checkify_refuses_a_walker_outside_its_turn_around_points(state):
    """The walker rule of check_state, inside jit as well (missing on d9ea749)."""
    m = state.peds.s.shape[0]
    one = jnp.arange(m) == 0
    p = state.peds
    bad = state.replace(
        peds=p.replace(
            l=jnp.where(one, -5.5, p.l),
            vl=jnp.where(one, 1.2, p.vl),
            l_lo=jnp.where(one, -4.5, p.l_lo),
            l_hi=jnp.where(one, 4.5, p.l_hi),
            active=p.active | one,
            crossing=jnp.where(one, False, p.crossing),
        )
    )
    with pytest.raises(ValueError, match=r"peds.l=-5.5 is invalid"):
        check_state(bad, P)
    err, _ = CHECKED(jax.random.key(1), bad, jnp.asarray([1, 2], jnp.int32), P)
    assert "peds.l=-5.5 is invalid" in err.get() and "[-4.5, 4.5]" in err.get()
