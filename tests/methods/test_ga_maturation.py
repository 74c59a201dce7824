"""The maturers of the hybrid GA reach KKT points (8.11)-(8.13) of problems with known solutions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rrbench.ga.alag import AugmentedLagrangian, alag, levenberg_marquardt
from rrbench.ga.maturation import NonlinearProgram, batched_cholesky
from rrbench.ga.msqp import damped_bfgs, golden_section, msqp, qp_active_set

INF = math.inf


def _program(objective, gradient, equality=None, jacobian=None, lower=None, upper=None, n=2):
    if equality is None:

        def equality(x):
            return np.zeros(x.shape[:-1] + (0,))

        def jacobian(x):
            return np.zeros(x.shape[:-1] + (0, n))

    return NonlinearProgram(
        objective=objective,
        gradient=gradient,
        equality=equality,
        equality_jacobian=jacobian,
        lower=np.full(n, -INF) if lower is None else np.asarray(lower, float),
        upper=np.full(n, INF) if upper is None else np.asarray(upper, float),
    )


def circle(lower=(-INF, -INF)):
    """min x + y s.t. x^2 + y^2 = 2: optimum (-1, -1), v = 1/2."""
    return _program(
        lambda x: x[..., 0] + x[..., 1],
        lambda x: np.ones_like(x),
        lambda x: (x[..., 0] ** 2 + x[..., 1] ** 2 - 2.0)[..., None],
        lambda x: (2.0 * x)[..., None, :],
        lower=lower,
    )


def assert_kkt(program, result, tol=1e-6, viol=1e-9):
    """Stationarity (8.11), complementarity (8.12), dual feasibility (8.13), feasibility."""
    x = result.x
    n = x.shape[-1]
    jac = np.broadcast_to(
        program.equality_jacobian(x), x.shape[:-1] + (result.equality_multipliers.shape[-1], n)
    )
    u_up, u_lo = result.bound_multipliers[:, :n], result.bound_multipliers[:, n:]
    stationarity = (
        program.gradient(x)
        + np.einsum("bln,bl->bn", jac, result.equality_multipliers)
        + u_up
        - u_lo
    )
    assert np.all(result.converged)
    assert np.max(np.abs(stationarity)) <= tol
    assert np.max(result.violation) <= viol
    assert np.all(result.bound_multipliers >= 0.0)
    with np.errstate(invalid="ignore"):
        slack_up = np.where(
            np.isfinite(program_upper(program, n)), program_upper(program, n) - x, 0
        )
        slack_lo = np.where(
            np.isfinite(program_lower(program, n)), x - program_lower(program, n), 0
        )
    assert np.max(np.abs(u_up * slack_up)) <= tol
    assert np.max(np.abs(u_lo * slack_lo)) <= tol


def program_upper(program, n):
    out = np.full(n, INF)
    out[program.upper_index] = program.upper_bound
    return out


def program_lower(program, n):
    out = np.full(n, -INF)
    out[program.lower_index] = program.lower_bound
    return out


@pytest.fixture
def starts():
    return np.random.default_rng(0).normal(size=(6, 2)) * 2.0


def test_alag_equality_constrained_quadratic():
    centre = np.array([1.0, 2.0, 3.0, 4.0])
    program = _program(
        lambda x: np.sum((x - centre) ** 2, axis=-1),
        lambda x: 2.0 * (x - centre),
        lambda x: (np.sum(x, axis=-1) - 1.0)[..., None],
        lambda x: np.ones(x.shape[:-1] + (1, 4)),
        n=4,
    )
    x0 = np.random.default_rng(1).normal(size=(5, 4)) * 3.0
    out = alag(program, x0)
    np.testing.assert_allclose(out.x, np.broadcast_to(centre - 2.25, (5, 4)), atol=1e-8)
    np.testing.assert_allclose(out.equality_multipliers, 4.5, atol=1e-7)
    assert_kkt(program, out)


def test_alag_nonlinear_equality(starts):
    program = circle()
    out = alag(program, starts)
    np.testing.assert_allclose(out.x, -1.0, atol=1e-8)
    np.testing.assert_allclose(out.equality_multipliers, 0.5, atol=1e-7)
    assert_kkt(program, out)


def test_alag_active_bound_and_its_multiplier():
    program = _program(
        lambda x: (x[..., 0] - 2.0) ** 2 + (x[..., 1] + 1.0) ** 2,
        lambda x: np.stack([2.0 * (x[..., 0] - 2.0), 2.0 * (x[..., 1] + 1.0)], axis=-1),
        upper=[1.0, INF],
    )
    out = alag(program, np.array([[0.0, 0.0], [5.0, 3.0], [-4.0, -4.0]]))
    np.testing.assert_allclose(out.x, [[1.0, -1.0]] * 3, atol=1e-9)
    np.testing.assert_allclose(out.bound_multipliers[:, 0], 2.0, atol=1e-6)  # u of x0 <= 1
    np.testing.assert_allclose(out.bound_multipliers[:, 1:], 0.0)
    assert_kkt(program, out)


def test_alag_nonlinear_equality_with_a_bound_reaches_both_local_optima(starts):
    # On the arc x >= -0.5 of the circle, x + y has two local minima at its ends.
    program = circle(lower=(-0.5, -INF))
    out = alag(program, starts)
    y = math.sqrt(1.75)
    np.testing.assert_allclose(out.x[:, 0], -0.5, atol=1e-9)
    np.testing.assert_allclose(np.abs(out.x[:, 1]), y, atol=1e-9)
    assert set(np.sign(out.x[:, 1])) == {-1.0, 1.0}
    v = out.equality_multipliers[:, 0]
    np.testing.assert_allclose(v, -np.sign(out.x[:, 1]) / (2 * y), atol=1e-7)
    np.testing.assert_allclose(out.bound_multipliers[:, 2], 1.0 - 2 * v * 0.5, atol=1e-6)
    assert_kkt(program, out)


def test_batch_members_do_not_interact(starts):
    program = circle(lower=(-0.5, -INF))
    batch = alag(program, starts)
    for i in range(len(starts)):
        alone = alag(program, starts[i : i + 1])
        np.testing.assert_allclose(alone.x[0], batch.x[i], atol=1e-12)
        assert alone.iterations[0] == batch.iterations[i]


def test_levenberg_marquardt_minimises_rosenbrock_and_escapes_a_saddle():
    def rosen(x):
        return (1 - x[..., 0]) ** 2 + 100 * (x[..., 1] - x[..., 0] ** 2) ** 2

    def rosen_grad(x):
        a, b = x[..., 0], x[..., 1]
        return np.stack([-2 * (1 - a) - 400 * a * (b - a**2), 200 * (b - a**2)], axis=-1)

    program = _program(rosen, rosen_grad)
    merit = AugmentedLagrangian(
        program, np.zeros((2, 0)), np.zeros((2, 0)), np.ones((2, 0)), np.ones((2, 0))
    )
    out = levenberg_marquardt(
        merit, np.array([[-1.2, 1.0], [2.0, -1.0]]), np.full(2, 1e-3), max_iter=200
    )
    assert out.converged.all()
    np.testing.assert_allclose(out.x, 1.0, atol=1e-7)

    # Double well x^4/4 - x^2/2 + y^2: Newton from near x = 0 would stop at the saddle;
    # the Cholesky test (kappa x4 until kappa I + H > 0) makes every step a descent.
    well = _program(
        lambda x: x[..., 0] ** 4 / 4 - x[..., 0] ** 2 / 2 + x[..., 1] ** 2,
        lambda x: np.stack([x[..., 0] ** 3 - x[..., 0], 2 * x[..., 1]], axis=-1),
    )
    merit = AugmentedLagrangian(
        well, np.zeros((2, 0)), np.zeros((2, 0)), np.ones((2, 0)), np.ones((2, 0))
    )
    out = levenberg_marquardt(merit, np.array([[1e-3, 0.5], [-1e-3, -0.5]]), np.full(2, 1e-3))
    np.testing.assert_allclose(out.x, [[1.0, 0.0], [-1.0, 0.0]], atol=1e-7)


def test_batched_cholesky_tests_each_matrix():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(7, 4, 4))
    stack = a @ np.swapaxes(a, -1, -2) + np.linspace(-3.0, 3.0, 7)[:, None, None] * np.eye(4)
    low, ok = batched_cholesky(stack)
    np.testing.assert_array_equal(ok, np.linalg.eigvalsh(stack)[:, 0] > 0)
    assert 0 < ok.sum() < 7
    np.testing.assert_allclose(low[ok] @ np.swapaxes(low[ok], -1, -2), stack[ok], atol=1e-10)
    _, all_ok = batched_cholesky(stack[ok])  # the fast path
    assert all_ok.all()


def test_golden_section_brackets_each_minimum():
    targets = np.array([0.3, 0.0, 0.9, 0.618])
    calls = []

    def theta(lam):
        calls.append(1)
        return (lam - targets) ** 2

    a, b = golden_section(theta, np.zeros(4), np.ones(4), length=1e-4)
    assert np.all(b - a < 1e-4)
    assert np.all((a <= targets + 1e-12) & (targets <= b + 1e-12))
    # two first evaluations, then one per step: the interval shrinks by 0.618 a step
    assert len(calls) == 2 + math.ceil(math.log(1e-4) / math.log((math.sqrt(5) - 1) / 2))


def test_damped_bfgs_keeps_positive_definite_and_its_secant_condition():
    b_k = np.array([np.eye(3), np.diag([1.0, 2.0, 3.0])])
    p = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    q = np.array([[2.0, 0.5, 0.0], [0.0, -1.0, 0.5]])  # the second has p.q < 0.2 p.B.p
    b_new = damped_bfgs(b_k, p, q)
    assert np.all(np.linalg.eigvalsh(b_new) > 0)
    np.testing.assert_allclose(b_new[0] @ p[0], q[0])  # theta = 1: B_{k+1} p = q
    pbp = p[1] @ b_k[1] @ p[1]
    theta = 0.8 * pbp / (pbp - p[1] @ q[1])
    nvec = theta * q[1] + (1 - theta) * b_k[1] @ p[1]
    np.testing.assert_allclose(b_new[1] @ p[1], nvec)  # B_{k+1} p = N
    np.testing.assert_allclose(b_new, np.swapaxes(b_new, -1, -2))


def test_qp_active_set_solves_a_bound_constrained_qp():
    grad = np.array([[-1.0, -2.0, -3.0]])
    d, v, bounds, ok = qp_active_set(
        grad,
        np.eye(3)[None],
        np.array([[-3.0]]),
        np.ones((1, 1, 3)),
        np.full((1, 3), -INF),
        np.array([[INF, INF, 1.0]]),
    )
    assert ok.all()
    np.testing.assert_allclose(d, [[0.5, 1.5, 1.0]], atol=1e-12)
    np.testing.assert_allclose(v, [[0.5]], atol=1e-12)
    np.testing.assert_allclose(bounds[0, :3], [0.0, 0.0, 1.5], atol=1e-12)


@pytest.mark.parametrize("lower", [(-INF, -INF), (-0.5, -INF)])
def test_msqp_reaches_the_kkt_points_too(starts, lower):
    program = circle(lower=lower)
    out = msqp(program, starts)
    assert_kkt(program, out, tol=1e-6)
    if lower[0] == -INF:
        np.testing.assert_allclose(out.x, -1.0, atol=1e-8)
    else:
        np.testing.assert_allclose(out.x[:, 0], -0.5, atol=1e-9)
