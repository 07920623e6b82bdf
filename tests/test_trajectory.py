"""Properties of the reference trajectories of sea_trajectory.profiles (numpy only)."""

from __future__ import annotations

import numpy as np
import pytest

from sea_plant.validation import ParameterError
from sea_trajectory import (
    MAX_ORDER,
    PAPER_Q0_RAD,
    PAPER_QF_RAD,
    PROFILE_KINDS,
    NonicProfile,
    Profile,
    QuinticProfile,
    SepticProfile,
    TrapezoidalProfile,
    make_profile,
)

POLYNOMIAL_KINDS = ("quintic", "septic", "nonic")
# Derivatives the definition of each kind promises continuous (0 = position).
CONTINUITY = {"lspb": 1, "quintic": 2, "septic": 3, "nonic": 4}


def random_profile(kind: str, n_joints: int, rng: np.random.Generator, **fixed: float) -> Profile:
    """A profile with random, well-scaled q0, qf (rad) and timing (s); ``fixed`` overrides."""
    q0 = rng.uniform(-2.0, 2.0, n_joints)
    qf = rng.uniform(-2.0, 2.0, n_joints)
    if kind == "lspb":
        timing = {
            "t_accel": rng.uniform(0.5, 2.0),
            "t_cruise": rng.uniform(0.2, 1.5),
            "t_decel": rng.uniform(0.5, 2.0),
        }
    else:
        timing = {"duration": rng.uniform(1.0, 4.0)}
    timing["t_start"] = rng.uniform(-1.0, 1.0)
    timing.update(fixed)
    return make_profile(kind, q0, qf, **timing)


def cases(kinds: list[str]) -> list:
    """Random cases of the given kinds: N = 1, 2, 3, three seeds, triangular LSPB too."""
    return [
        pytest.param(
            (kind, n, seed, fixed), id=f"{kind}-N{n}-seed{seed}{'-triangular' if fixed else ''}"
        )
        for kind in kinds
        for n in (1, 2, 3)
        for seed in range(3)
        for fixed in ([{}, {"t_cruise": 0.0}] if kind == "lspb" else [{}])
    ]


def build_case(param: tuple) -> tuple[str, Profile]:
    kind, n, seed, fixed = param
    rng = np.random.default_rng(1000 * seed + 10 * n + list(CONTINUITY).index(kind))
    return kind, random_profile(kind, n, rng, **fixed)


@pytest.fixture(params=cases(list(CONTINUITY)))
def case(request: pytest.FixtureRequest) -> tuple[str, Profile]:
    return build_case(request.param)


@pytest.fixture(params=cases(["lspb"]))
def lspb(request: pytest.FixtureRequest) -> TrapezoidalProfile:
    return build_case(request.param)[1]


# The first derivative a kind does not make continuous is sampled for all kinds but nonic.
@pytest.fixture(params=cases([k for k, c in CONTINUITY.items() if c < MAX_ORDER]))
def below_c4(request: pytest.FixtureRequest) -> Profile:
    return build_case(request.param)[1]


def row_scales(profile: Profile) -> np.ndarray:
    """Largest magnitude of each derivative row over the whole profile, shape (5,)."""
    grid = np.linspace(profile.t_start - 0.5, profile.t_end + 0.5, 4001)
    return np.abs(profile.sample_many(grid)).max(axis=(0, 2))


def pieces(profile: Profile) -> list[tuple[float, float]]:
    """Every interval of the piecewise definition, holds included."""
    edges = [profile.t_start - 1.0, *profile.breakpoints, profile.t_end + 1.0]
    return list(zip(edges[:-1], edges[1:], strict=True))


def test_derivatives_match_central_differences(case: tuple[str, Profile]) -> None:
    _, profile = case
    h = 1e-5  # s
    scales = row_scales(profile)
    for lo, hi in pieces(profile):
        margin = 0.01 * (hi - lo)
        for t in np.linspace(lo + margin, hi - margin, 7):
            plus, minus, here = profile.sample(t + h), profile.sample(t - h), profile.sample(t)
            for k in range(1, MAX_ORDER + 1):
                fd = (plus[k - 1] - minus[k - 1]) / (2.0 * h)
                np.testing.assert_allclose(
                    here[k], fd, rtol=1e-6, atol=1e-6 * max(scales[k], 1.0), err_msg=f"k={k}"
                )


def test_holds_and_end_values(case: tuple[str, Profile]) -> None:
    kind, profile = case
    zeros = np.zeros((MAX_ORDER, profile.n_joints))
    # Far times (u**degree would overflow without the clipping of the local time) included.
    for t in (-1e40, profile.t_start - 10.0, profile.t_start - 1e-9):
        out = profile.sample(t)
        np.testing.assert_array_equal(out[0], profile.q0)
        np.testing.assert_array_equal(out[1:], zeros)
    for t in (profile.t_end, profile.t_end + 1e-9, profile.t_end + 10.0, 1.7e9, 1e40):
        out = profile.sample(t)
        np.testing.assert_allclose(out[0], profile.qf, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(out[1:], zeros)
    start = profile.sample(profile.t_start)
    np.testing.assert_allclose(start[0], profile.q0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(start[1], 0.0, atol=1e-12)
    # The polynomials also start (and end) at rest in every derivative they make continuous.
    if kind in POLYNOMIAL_KINDS:
        np.testing.assert_allclose(start[1 : CONTINUITY[kind] + 1], 0.0, atol=1e-12)
    else:
        np.testing.assert_allclose(start[2], profile.acceleration, rtol=1e-12)


def test_continuity_across_breakpoints(case: tuple[str, Profile]) -> None:
    kind, profile = case
    assert profile.continuity == CONTINUITY[kind]
    eps = 1e-8  # s
    scales = row_scales(profile)
    rows = profile.continuity + 1
    for b in profile.breakpoints:
        left, at, right = profile.sample(b - eps), profile.sample(b), profile.sample(b + eps)
        for k in range(rows):
            tol = 1e-6 * max(scales[k], 1.0)
            np.testing.assert_allclose(left[k], right[k], rtol=0, atol=tol, err_msg=f"k={k}")
            np.testing.assert_allclose(left[k], at[k], rtol=0, atol=tol, err_msg=f"k={k}")


def test_continuity_is_tight(below_c4: Profile) -> None:
    """The first derivative not promised continuous does jump at the ends of the motion."""
    profile = below_c4
    k = profile.continuity + 1
    eps = 1e-8  # s
    scale = row_scales(profile)[k]
    for b in (profile.t_start, profile.t_end):
        jump = np.abs(profile.sample(b + eps)[k] - profile.sample(b - eps)[k]).max()
        assert jump > 0.1 * scale


def test_lspb_peak_velocity_and_accelerations(lspb: TrapezoidalProfile) -> None:
    profile = lspb
    ta, tc, td = profile.t_accel, profile.t_cruise, profile.t_decel
    dq = profile.qf - profile.q0
    v = dq / (ta / 2.0 + tc + td / 2.0)
    np.testing.assert_allclose(profile.peak_velocity, v, rtol=1e-12)
    np.testing.assert_allclose(profile.acceleration, v / ta, rtol=1e-12)
    np.testing.assert_allclose(profile.deceleration, v / td, rtol=1e-12)
    t1 = profile.t_start + ta
    t2 = t1 + tc
    np.testing.assert_allclose(profile.t_end, t2 + td, rtol=1e-12)
    np.testing.assert_allclose(profile.sample(profile.t_start + ta / 2)[2], v / ta, rtol=1e-9)
    np.testing.assert_allclose(profile.sample(t2 + td / 2)[2], -v / td, rtol=1e-9)
    np.testing.assert_allclose(profile.sample(t1)[1], v, rtol=1e-9)
    np.testing.assert_allclose(profile.sample(t2 - 1e-9)[1], v, rtol=1e-6)
    if tc > 0:
        cruise = profile.sample(t1 + tc / 2)
        np.testing.assert_allclose(cruise[1], v, rtol=1e-9)
        np.testing.assert_allclose(cruise[2], 0.0, atol=1e-12)
    # Blend ends: the parabolic blends cover v * t / 2 each.
    np.testing.assert_allclose(profile.sample(t1)[0], profile.q0 + v * ta / 2, atol=1e-12)
    np.testing.assert_allclose(profile.sample(t2)[0], profile.qf - v * td / 2, atol=1e-12)
    # Jerk and snap are Dirac impulses at the breakpoints, zero in every sample.
    times = np.linspace(profile.t_start - 1.0, profile.t_end + 1.0, 501)
    np.testing.assert_array_equal(
        profile.sample_many(np.append(times, profile.breakpoints))[:, 3:], 0
    )


def test_paper_default_is_2_1_2() -> None:
    profile = make_profile("2-1-2", PAPER_Q0_RAD, PAPER_QF_RAD)
    assert isinstance(profile, TrapezoidalProfile)
    assert (profile.t_accel, profile.t_cruise, profile.t_decel, profile.t_start) == (2, 1, 2, 0)
    assert profile.breakpoints == (0.0, 2.0, 3.0, 5.0)
    np.testing.assert_allclose(
        profile.peak_velocity, (np.array(PAPER_QF_RAD) - PAPER_Q0_RAD) / 3.0, rtol=1e-12
    )


def test_motion_is_monotonic(case: tuple[str, Profile]) -> None:
    _, profile = case
    times = np.linspace(profile.t_start - 0.5, profile.t_end + 0.5, 3001)
    out = profile.sample_many(times, order=1)
    # Near the ends of the smooth profiles the velocity is ~0 up to rounding.
    rounding = 1e-12 * row_scales(profile)[1]
    assert np.all(out[:, 1] * np.sign(profile.qf - profile.q0) >= -rounding)
    lo, hi = np.minimum(profile.q0, profile.qf), np.maximum(profile.q0, profile.qf)
    assert np.all((out[:, 0] >= lo - 1e-12) & (out[:, 0] <= hi + 1e-12))


def test_symmetric_profiles_are_point_symmetric(case: tuple[str, Profile]) -> None:
    """q(t_start + u) + q(t_end - u) = q0 + qf when the accel and decel phases mirror."""
    kind, profile = case
    if kind == "lspb":
        profile = TrapezoidalProfile(profile.q0, profile.qf, 1.3, profile.t_cruise, 1.3)
    u = np.linspace(0.0, profile.t_end - profile.t_start, 101)
    ahead = profile.sample_many(profile.t_start + u, order=0)[:, 0]
    behind = profile.sample_many(profile.t_end - u, order=0)[:, 0]
    np.testing.assert_allclose(
        ahead + behind, np.broadcast_to(profile.q0 + profile.qf, ahead.shape)
    )


def test_sample_many_equals_stacked_samples(case: tuple[str, Profile]) -> None:
    _, profile = case
    rng = np.random.default_rng(7)
    times = np.concatenate(
        [
            rng.uniform(profile.t_start - 1.0, profile.t_end + 1.0, 50),
            profile.breakpoints,
            [-1e40, profile.t_start - 1e6, profile.t_end + 1e6, 1e40],
        ]
    )
    # Equal up to the rounding of the polynomial sums, which add up terms in another order;
    # each derivative row is compared relative to its own magnitude.
    scale = np.maximum(row_scales(profile), 1.0)[:, None]
    for order in range(MAX_ORDER + 1):
        many = profile.sample_many(times, order=order)
        assert many.shape == (times.size, order + 1, profile.n_joints)
        stacked = np.stack([profile.sample(t, order=order) for t in times])
        full = profile.sample_many(times)[:, : order + 1]
        rows = scale[: order + 1]
        np.testing.assert_allclose(many / rows, stacked / rows, rtol=0, atol=1e-12)
        np.testing.assert_allclose(full / rows, stacked / rows, rtol=0, atol=1e-12)
    assert profile.sample_many(np.array([])).shape == (0, MAX_ORDER + 1, profile.n_joints)


def test_factory_kinds() -> None:
    q0, qf = [0.1, -0.2], [1.0, 0.5]
    classes = {
        "lspb": TrapezoidalProfile,
        "2-1-2": TrapezoidalProfile,
        "quintic": QuinticProfile,
        "septic": SepticProfile,
        "nonic": NonicProfile,
    }
    assert set(PROFILE_KINDS) == set(classes)
    for kind in PROFILE_KINDS:
        timing = {"duration": 2.0} if kind in POLYNOMIAL_KINDS else {}
        profile = make_profile(kind, q0, qf, **timing)
        assert type(profile) is classes[kind]
        assert profile.n_joints == 2
        np.testing.assert_array_equal(profile.q0, q0)
        np.testing.assert_array_equal(profile.qf, qf)
    with pytest.raises(TypeError):
        make_profile("quintic", q0, qf, duration=1.0, t_accel=1.0)


def test_profile_keeps_its_own_copy_of_the_inputs() -> None:
    q0, qf = np.array([0.0, 1.0]), np.array([1.0, 3.0])
    profile = QuinticProfile(q0, qf, 2.0)
    before = profile.sample(1.0)
    q0[:] = 5.0
    qf[:] = -5.0
    np.testing.assert_array_equal(profile.sample(1.0), before)
    with pytest.raises(ValueError):
        profile.q0[0] = 1.0


GOOD = {"q0": [0.0, 0.0], "qf": [1.0, 2.0]}


@pytest.mark.parametrize(
    ("build", "name"),
    [
        (lambda: TrapezoidalProfile([0.0, np.nan], GOOD["qf"]), "q0[1]"),
        (lambda: TrapezoidalProfile([], []), "q0"),
        (lambda: TrapezoidalProfile(GOOD["q0"], [1.0, 2.0, 3.0]), "qf"),
        (lambda: TrapezoidalProfile(GOOD["q0"], [1.0, np.inf]), "qf[1]"),
        (lambda: TrapezoidalProfile(**GOOD, t_accel=0.0), "t_accel"),
        (lambda: TrapezoidalProfile(**GOOD, t_decel=-1.0), "t_decel"),
        (lambda: TrapezoidalProfile(**GOOD, t_cruise=-0.1), "t_cruise"),
        (lambda: TrapezoidalProfile(**GOOD, t_cruise=np.nan), "t_cruise"),
        (lambda: TrapezoidalProfile(**GOOD, t_start=np.inf), "t_start"),
        (lambda: QuinticProfile(**GOOD, duration=0.0), "duration"),
        (lambda: SepticProfile(**GOOD, duration=np.nan), "duration"),
        (lambda: NonicProfile(**GOOD, duration=-2.0), "duration"),
        (lambda: make_profile("cubic", **GOOD), "kind"),
        (lambda: make_profile(None, **GOOD), "kind"),
        (lambda: QuinticProfile(**GOOD, duration=1.0).sample(np.nan), "t"),
        (lambda: QuinticProfile(**GOOD, duration=1.0).sample(0.5, order=5), "order"),
        (lambda: QuinticProfile(**GOOD, duration=1.0).sample(0.5, order=-1), "order"),
        (lambda: QuinticProfile(**GOOD, duration=1.0).sample(0.5, order=2.0), "order"),
        (lambda: TrapezoidalProfile(**GOOD).sample_many([[0.0, 1.0]]), "times"),
        (lambda: TrapezoidalProfile(**GOOD).sample_many([0.0, np.nan]), "times"),
        (lambda: TrapezoidalProfile(**GOOD).sample_many([0.0], order=7), "order"),
    ],
)
def test_bad_inputs_name_the_parameter(build, name: str) -> None:
    with pytest.raises(ParameterError) as info:
        build()
    assert info.value.name == name
    assert name in str(info.value)
