import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egohmr_jax import diffusion


def test_paper_schedule_values():
    s = diffusion.make_schedule("paper", 10)
    betas = np.linspace(1e-4, 0.02, 10)
    np.testing.assert_allclose(s.betas, betas, rtol=1e-6)
    np.testing.assert_allclose(s.alphas, 1 - betas, rtol=1e-6)
    np.testing.assert_allclose(s.alpha_bars, np.cumprod(1 - betas), rtol=1e-6)
    np.testing.assert_allclose(s.sigmas, np.sqrt(betas), rtol=1e-6)
    # The paper's schedule keeps most of the signal at step T (docs/model.md).
    assert 0.89 < float(s.alpha_bars[-1]) < 0.92


def test_cosine_schedule_reaches_noise():
    s = diffusion.make_schedule("cosine", 10)
    assert float(s.alpha_bars[-1]) < 1e-3
    assert np.all(np.diff(np.asarray(s.alpha_bars)) < 0)
    assert np.all((np.asarray(s.betas) > 0) & (np.asarray(s.betas) < 1))


def test_variance_options():
    betas = np.linspace(1e-4, 0.02, 10)
    ab = np.cumprod(1 - betas)
    ab_prev = np.concatenate([[1.0], ab[:-1]])
    post = betas * (1 - ab_prev) / (1 - ab)
    s_post = diffusion.make_schedule("paper", 10, variance="posterior")
    np.testing.assert_allclose(s_post.sigmas, np.sqrt(post), rtol=1e-5, atol=1e-7)
    assert float(s_post.sigmas[0]) == 0.0
    s_auth = diffusion.make_schedule("paper", 10, variance="authors")
    np.testing.assert_allclose(s_auth.sigmas[0], np.sqrt(post[1]), rtol=1e-5)
    np.testing.assert_allclose(s_auth.sigmas[1:], np.sqrt(betas[1:]), rtol=1e-6)
    s_nofinal = diffusion.make_schedule("paper", 10, final_noise=False)
    assert float(s_nofinal.sigmas[0]) == 0.0 and float(s_nofinal.sigmas[1]) > 0


def test_bad_schedule_arguments():
    with pytest.raises(ValueError, match="schedule kind"):
        diffusion.make_schedule("quadratic")
    with pytest.raises(ValueError, match="variance"):
        diffusion.make_schedule("paper", variance="large")
    with pytest.raises(ValueError, match="positive int"):
        diffusion.make_schedule("paper", T=0)


def test_reverse_step_matches_hand_computation_of_eq7():
    s = diffusion.make_schedule("paper", 10)
    rng = np.random.default_rng(0)
    z_t, eps, noise = (rng.standard_normal((3, 5)).astype(np.float32) for _ in range(3))
    t = 7
    beta = 1e-4 + (0.02 - 1e-4) * (t - 1) / 9
    prod = math.prod(1 - (1e-4 + (0.02 - 1e-4) * (s_ - 1) / 9) for s_ in range(1, t + 1))
    expected = (z_t - beta / math.sqrt(1 - prod) * eps) / math.sqrt(1 - beta) + math.sqrt(beta) * noise
    got = diffusion.reverse_step(s, jnp.asarray(z_t), t, jnp.asarray(eps), jnp.asarray(noise))
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)
    # Per-example steps broadcast like a scalar step.
    got_vec = diffusion.reverse_step(s, jnp.asarray(z_t), jnp.full((3,), t), jnp.asarray(eps), jnp.asarray(noise))
    np.testing.assert_allclose(got_vec, got, rtol=1e-6)


@pytest.mark.parametrize("kind", ["paper", "cosine"])
def test_clipped_reverse_step_is_eq7_where_nothing_is_clipped_and_bounded_where_it_is(kind):
    s = diffusion.make_schedule(kind, 10, beta_end=0.5)
    rng = np.random.default_rng(1)
    z_t, noise = (jnp.asarray(rng.standard_normal((4, 6)), jnp.float32) for _ in range(2))
    small_eps = 0.1 * jnp.asarray(rng.standard_normal((4, 6)), jnp.float32)
    for t in range(2, 11):  # t = 1 divides by sqrt(alpha_bar_1) ~ 1, where float32 cancels
        plain = diffusion.reverse_step(s, z_t, t, small_eps, noise)
        loose = diffusion.reverse_step(s, z_t, t, small_eps, noise, clip_denoised=1e6)
        np.testing.assert_allclose(loose, plain, rtol=1e-4, atol=1e-5)
    # A wild eps: the clean estimate is clipped to [-1, 1], the result is the posterior mean of
    # that clipped estimate (computed here from the schedule arrays) plus the step's noise.
    t, wild = 10, 1e4 * jnp.ones((4, 6))
    ab, a, b = (float(x[t - 1]) for x in (s.alpha_bars, s.alphas, s.betas))
    ab_prev = ab / a
    z0_hat = np.clip((np.asarray(z_t) - math.sqrt(1 - ab) * 1e4) / math.sqrt(ab), -1, 1)
    expected = (math.sqrt(ab_prev) * b * z0_hat + math.sqrt(a) * (1 - ab_prev) * np.asarray(z_t)) / (1 - ab)
    expected = expected + float(s.sigmas[t - 1]) * np.asarray(noise)
    got = diffusion.reverse_step(s, z_t, t, wild, noise, clip_denoised=1.0)
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)
    assert float(jnp.max(jnp.abs(diffusion.reverse_step(s, z_t, t, wild, noise)))) > 100  # unclipped explodes


def test_clipped_chain_stays_bounded_with_a_near_zero_alpha_bar_T():
    s = diffusion.make_schedule("cosine", 10, variance="posterior", final_noise=False)
    huge = lambda z, c, t: 50.0 * jnp.ones_like(z)  # noqa: E731
    z0 = diffusion.sample(s, huge, None, jax.random.key(0), (3, 12), clip_denoised=1.0)
    assert float(jnp.max(jnp.abs(z0))) <= 1.0 + 1e-5
    assert float(jnp.max(jnp.abs(diffusion.sample(s, huge, None, jax.random.key(0), (3, 12))))) > 10


def test_q_sample_moments():
    s = diffusion.make_schedule("cosine", 10)
    n, d = 20000, 4
    z0 = jnp.full((n, d), 2.0)
    t = jnp.full((n,), 6)
    noise = jax.random.normal(jax.random.key(0), (n, d))
    zt = np.asarray(diffusion.q_sample(s, z0, t, noise))
    ab = float(s.alpha_bars[5])
    # 5-sigma bounds on the sample mean and variance.
    assert abs(zt.mean() - 2.0 * math.sqrt(ab)) < 5 * math.sqrt((1 - ab) / (n * d))
    assert abs(zt.var() - (1 - ab)) < 5 * (1 - ab) * math.sqrt(2 / (n * d))


def _linear_eps_fn(w):
    def eps_fn(z_t, cond, t):
        return z_t @ w + cond * t.astype(z_t.dtype) / 10.0

    return eps_fn


def test_sample_determinism_vmap_and_loop():
    s = diffusion.make_schedule("paper", 10)
    w = 0.1 * jax.random.normal(jax.random.key(1), (6, 6))
    cond = jax.random.normal(jax.random.key(2), (2, 6))
    fn = jax.jit(lambda k: diffusion.sample(s, _linear_eps_fn(w), cond, k, (2, 6)))
    a = fn(jax.random.key(3))
    b = fn(jax.random.key(3))
    c = fn(jax.random.key(4))
    np.testing.assert_array_equal(a, b)
    assert float(jnp.max(jnp.abs(a - c))) > 1e-3
    keys = jax.random.split(jax.random.key(5), 10)
    batched = jax.jit(jax.vmap(fn))(keys)
    looped = jnp.stack([fn(k) for k in keys])
    assert batched.shape == (10, 2, 6)
    np.testing.assert_allclose(batched, looped, rtol=1e-5, atol=1e-6)


def test_sample_chain_reproduces_reverse_steps():
    s = diffusion.make_schedule("paper", 4)
    w = 0.1 * jnp.eye(3)
    cond = jnp.ones((1, 3))
    key = jax.random.key(9)
    z0, chain = diffusion.sample(s, _linear_eps_fn(w), cond, key, (1, 3), return_chain=True)
    assert chain.shape == (5, 1, 3)
    np.testing.assert_array_equal(chain[-1], z0)
    # Re-run the chain by hand with the documented key split.
    k_start, k_steps = jax.random.split(key)
    z = jax.random.normal(k_start, (1, 3))
    noises = jax.random.normal(k_steps, (4, 1, 3))
    np.testing.assert_allclose(chain[0], z)
    for i, t in enumerate(range(4, 0, -1)):
        z = diffusion.reverse_step(s, z, t, _linear_eps_fn(w)(z, cond, jnp.int32(t)), noises[i])
    np.testing.assert_allclose(z, z0, rtol=1e-5, atol=1e-6)


def test_sample_passes_each_step_its_slice_of_step_args_and_stacks_the_auxes():
    s = diffusion.make_schedule("paper", 4)
    w = 0.1 * jnp.eye(3)
    cond = jnp.ones((1, 3))
    key = jax.random.key(9)
    offsets = jnp.arange(12.0).reshape(4, 1, 3) / 100

    def eps_fn(z_t, cond, t, offset):
        return _linear_eps_fn(w)(z_t, cond, t) + offset, (t, z_t)

    z0, chain, (ts, z_ts) = diffusion.sample(s, eps_fn, cond, key, (1, 3), return_chain=True, step_args=offsets)
    np.testing.assert_array_equal(ts, [4, 3, 2, 1])
    np.testing.assert_array_equal(z_ts, chain[:-1])
    # The same chain by hand: step i (t = 4 - i) adds offsets[i] to the noise estimate.
    k_start, k_steps = jax.random.split(key)
    z = jax.random.normal(k_start, (1, 3))
    noises = jax.random.normal(k_steps, (4, 1, 3))
    for i, t in enumerate(range(4, 0, -1)):
        z = diffusion.reverse_step(s, z, t, _linear_eps_fn(w)(z, cond, jnp.int32(t)) + offsets[i], noises[i])
    np.testing.assert_allclose(z, z0, rtol=1e-5, atol=1e-6)
    z0_only, auxes = diffusion.sample(s, eps_fn, cond, key, (1, 3), step_args=offsets)
    np.testing.assert_array_equal(z0_only, z0)
    np.testing.assert_array_equal(auxes[0], ts)


def test_gradients_flow_through_the_chain():
    s = diffusion.make_schedule("paper", 10)
    cond = jax.random.normal(jax.random.key(2), (2, 6))

    def loss(w, cond):
        z0 = diffusion.sample(s, _linear_eps_fn(w), cond, jax.random.key(0), (2, 6))
        return jnp.sum(z0**2)

    gw, gc = jax.jit(jax.grad(loss, argnums=(0, 1)))(0.1 * jnp.eye(6), cond)
    assert np.all(np.isfinite(gw)) and float(jnp.abs(gw).sum()) > 0
    assert float(jnp.abs(gc).sum()) > 0
    # Finite-difference check on one entry.
    e = jnp.zeros((6, 6)).at[1, 2].set(1e-3)
    w0 = 0.1 * jnp.eye(6)
    fd = (loss(w0 + e, cond) - loss(w0 - e, cond)) / 2e-3
    np.testing.assert_allclose(gw[1, 2], fd, rtol=2e-2, atol=1e-3)


def test_diffuse_and_noise_loss():
    s = diffusion.make_schedule("paper", 10)
    z0 = jnp.ones((500, 3))
    z_t, t, eps = diffusion.diffuse(s, z0, jax.random.key(0))
    assert t.shape == (500,) and int(t.min()) >= 1 and int(t.max()) <= 10
    assert len(np.unique(np.asarray(t))) == 10
    np.testing.assert_allclose(z_t, diffusion.q_sample(s, z0, t, eps), rtol=1e-6)
    assert float(diffusion.noise_loss(eps, eps)) == 0.0
    np.testing.assert_allclose(diffusion.noise_loss(eps + 2.0, eps), 4.0, rtol=1e-6)
    mask = jnp.arange(500) < 100
    pred = eps.at[100:].add(5.0)
    np.testing.assert_allclose(diffusion.noise_loss(pred, eps, mask), 0.0, atol=1e-7)


def test_float64_schedule_and_step():
    with jax.enable_x64(True):
        s = diffusion.make_schedule("paper", 10, dtype=jnp.float64)
        z = jnp.ones((2, 3), jnp.float64)
        out = diffusion.reverse_step(s, z, 3, z, z)
        assert out.dtype == jnp.float64
        z0 = diffusion.sample(s, lambda z, c, t: 0 * z, None, jax.random.key(0), (2, 3))
        assert z0.dtype == jnp.float64


@pytest.mark.parametrize("kind,variance", [("paper", "beta"), ("paper", "posterior"), ("cosine", "authors")])
def test_stored_coefficients_are_float64_values_rounded_once(kind, variance):
    """Every array q_sample / reverse_step gather is its float64 value rounded to float32
    (within 1 ulp), including the ones that used to be formed from alpha_bar at run time."""
    s = diffusion.make_schedule(kind, 10, variance=variance)
    # Independent float64 reference straight from the definitions.
    if kind == "paper":
        ref_betas = np.linspace(1e-4, 0.02, 10)
    else:
        f = np.cos((np.arange(11) / 10 + 0.008) / 1.008 * np.pi / 2) ** 2
        ref_betas = np.minimum(1 - f[1:] / f[:-1], 0.999)
    ab = np.cumprod(1.0 - ref_betas)
    ab_prev = np.concatenate([[1.0], ab[:-1]])
    expected = {
        "betas": ref_betas, "alphas": 1 - ref_betas, "alpha_bars": ab,
        "sqrt_alpha_bars": np.sqrt(ab), "sqrt_one_minus_alpha_bars": np.sqrt(1 - ab),
        "eps_coefs": ref_betas / np.sqrt(1 - ab), "recip_sqrt_alphas": 1 / np.sqrt(1 - ref_betas),
        "recip_sqrt_alpha_bars": 1 / np.sqrt(ab), "recipm1_sqrt_alpha_bars": np.sqrt(1 / ab - 1),
        "posterior_coefs_z0": np.sqrt(ab_prev) * ref_betas / (1 - ab),
        "posterior_coefs_zt": np.sqrt(1 - ref_betas) * (1 - ab_prev) / (1 - ab),
    }
    for name, want in expected.items():
        got = np.asarray(getattr(s, name))
        assert got.dtype == np.float32, name
        ulp = np.spacing(np.abs(want).astype(np.float32))
        assert np.all(np.abs(got.astype(np.float64) - want) <= ulp), name


def test_noise_coefficient_at_t1_is_exact_where_run_time_float32_cancels():
    s = diffusion.make_schedule("paper", 10)
    exact = math.sqrt(1 - (1 - 1e-4))
    stored = float(s.sqrt_one_minus_alpha_bars[0])
    run_time = float(jnp.sqrt(1.0 - s.alpha_bars[0]))  # what q_sample computed before
    assert abs(stored - exact) / exact < 1e-7
    assert abs(run_time - exact) / exact > 1e-5  # the cancellation this replaces
    z0, noise = jnp.zeros((1, 1)), jnp.ones((1, 1))
    np.testing.assert_allclose(float(diffusion.q_sample(s, z0, 1, noise)[0, 0]), exact, rtol=1e-7)


def _chain_by_hand(step, s, z, noises, w):
    for i, t in enumerate(range(s.num_steps, 0, -1)):
        z = step(s, z, t, z * w + 0.1, noises[i])
    return z


def _run_time_reverse_step(s, z_t, t, eps, noise):
    """reverse_step as it was before the coefficients were stored: 1 - alpha_bar in float32."""
    beta, alpha, ab, sigma = (x[t - 1] for x in (s.betas, s.alphas, s.alpha_bars, s.sigmas))
    return (z_t - beta / jnp.sqrt(1.0 - ab) * eps) / jnp.sqrt(alpha) + sigma * noise


def test_float32_chain_is_closer_to_a_float64_chain_than_with_run_time_coefficients():
    rng = np.random.default_rng(0)
    z_T = rng.standard_normal((4096, 8)).astype(np.float32)
    noises = rng.standard_normal((10, 4096, 8)).astype(np.float32)
    w = np.float32(0.5)
    s32 = diffusion.make_schedule("paper", 10)
    new = np.asarray(_chain_by_hand(diffusion.reverse_step, s32, jnp.asarray(z_T), jnp.asarray(noises), w))
    old = np.asarray(_chain_by_hand(_run_time_reverse_step, s32, jnp.asarray(z_T), jnp.asarray(noises), w))
    with jax.enable_x64(True):
        s64 = diffusion.make_schedule("paper", 10, dtype=jnp.float64)
        ref = np.asarray(_chain_by_hand(diffusion.reverse_step, s64, jnp.asarray(z_T, jnp.float64),
                                        jnp.asarray(noises, jnp.float64), np.float64(w)))
        # The step at t = 1 alone, where the run-time 1 - alpha_bar_1 cancels worst.
        z, eps = (rng.standard_normal((4096, 8)).astype(np.float32) for _ in range(2))
        step_ref = np.asarray(diffusion.reverse_step(s64, jnp.asarray(z, jnp.float64), 1,
                                                     jnp.asarray(eps, jnp.float64), jnp.asarray(z, jnp.float64)))
    z32, eps32 = jnp.asarray(z), jnp.asarray(eps)
    step_new = np.asarray(diffusion.reverse_step(s32, z32, 1, eps32, z32))
    step_old = np.asarray(_run_time_reverse_step(s32, z32, 1, eps32, z32))
    # Measured 2026-12-16: step 4.7e-8 vs 6.6e-7 mean abs error; chain 1.6e-7 vs 2.4e-7 (the rest
    # is the float32 arithmetic of the chain itself).
    assert np.abs(step_new - step_ref).mean() < 0.2 * np.abs(step_old - step_ref).mean()
    err_new, err_old = np.abs(new - ref).mean(), np.abs(old - ref).mean()
    assert err_new < 0.8 * err_old, (err_new, err_old)


def test_eps_from_x0_inverts_q_sample_with_the_stored_coefficients():
    s = diffusion.make_schedule("paper", 10)
    rng = np.random.default_rng(4)
    z0, noise = (jnp.asarray(rng.standard_normal((10, 6)), jnp.float32) for _ in range(2))
    t = jnp.arange(1, 11)
    z_t = diffusion.q_sample(s, z0, t, noise)
    np.testing.assert_allclose(diffusion.eps_from_x0(s, z_t, t, z0), noise, rtol=1e-4, atol=1e-4)
