"""Conditional DDPM in latent (pose) space as pure functions (paper Section III.B).

Conventions
-----------
- Steps are integers ``t`` in ``1..T`` as in the paper; schedule arrays are indexed ``t - 1``.
- ``z`` is any array whose last axis is the latent (for EgoHMR the flattened 6D pose, 144 or
  54 numbers); leading axes are batch axes.
- ``eps_fn(z_t, cond, t)`` follows the argument order of the paper's
  ``epsilon_theta(z_t, x, t)``; ``cond`` is an arbitrary pytree (EgoHMR passes a feature
  vector) and ``t`` is a scalar int32 step in ``1..T`` (the denoiser broadcasts it).

Schedules
---------
- ``"paper"``: T steps, betas linear from 1e-4 to 0.02 (paper and authors' code). With T = 10
  this leaves alpha_bar_T ~ 0.90, i.e. a training sample keeps ~95 % of its signal at t = T
  while sampling starts from pure N(0, I) (docs/model.md); offered because it is the paper's.
- ``"linear"``: the same with ``beta_start`` / ``beta_end`` of your choice.
- ``"cosine"``: Nichol & Dhariwal (2021), s = 0.008, betas clipped to ``max_beta``;
  alpha_bar_T ~ 0, so the start distribution N(0, I) matches the forward process.

Sampling variance (``variance=`` of :func:`make_schedule`), stored as the per-step std
``sigmas``:

- ``"beta"`` (default, Eq. 7): sigma_t^2 = beta_t.
- ``"posterior"``: sigma_t^2 = beta_t (1 - alpha_bar_{t-1}) / (1 - alpha_bar_t), which is 0
  at t = 1.
- ``"authors"``: the authors' code: beta_t for t > 1 and the posterior variance of step 2 at
  t = 1 (DDPM's "fixedlarge").

``final_noise=False`` drops the noise of the last step (t = 1), which is what the authors'
code does; Eq. 7 as printed adds it (default True).
"""

from __future__ import annotations

import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

SCHEDULE_KINDS = ("paper", "linear", "cosine")
VARIANCE_KINDS = ("beta", "posterior", "authors")


@struct.dataclass
class Schedule:
    """Noise schedule; every array has shape (T,) and is indexed ``t - 1`` for step t.

    betas: beta_t.  alphas: 1 - beta_t.  alpha_bars: prod_{s<=t} alpha_s.
    sigmas: std of the noise added by the reverse step t (see the module docstring).

    The coefficients :func:`q_sample` and :func:`reverse_step` multiply by are precomputed in
    float64 by :func:`make_schedule` and stored rounded once to the schedule's dtype, so the
    samplers only gather and multiply. Forming ``1 - alpha_bar_t`` in float32 at run time
    cancels: at t = 1 of the paper's schedule sqrt(1 - alpha_bar_1) and beta_1 / sqrt(1 -
    alpha_bar_1) came out 8.3e-5 relative off, against 2.2e-8 stored (within half an ulp).

    sqrt_alpha_bars: sqrt(alpha_bar_t).  sqrt_one_minus_alpha_bars: sqrt(1 - alpha_bar_t).
    eps_coefs: beta_t / sqrt(1 - alpha_bar_t) (Eq. 5's noise coefficient).
    recip_sqrt_alphas: 1 / sqrt(alpha_t).
    recip_sqrt_alpha_bars: 1 / sqrt(alpha_bar_t); recipm1_sqrt_alpha_bars: sqrt(1 / alpha_bar_t - 1)
    (the clean estimate z0_hat = recip_sqrt_alpha_bars z_t - recipm1_sqrt_alpha_bars eps).
    posterior_coefs_z0, posterior_coefs_zt: the posterior mean of q(z_{t-1} | z_t, z0) is
    posterior_coefs_z0 z0 + posterior_coefs_zt z_t, with sqrt(alpha_bar_{t-1}) beta_t /
    (1 - alpha_bar_t) and sqrt(alpha_t) (1 - alpha_bar_{t-1}) / (1 - alpha_bar_t).
    """

    betas: jax.Array
    alphas: jax.Array
    alpha_bars: jax.Array
    sigmas: jax.Array
    sqrt_alpha_bars: jax.Array
    sqrt_one_minus_alpha_bars: jax.Array
    eps_coefs: jax.Array
    recip_sqrt_alphas: jax.Array
    recip_sqrt_alpha_bars: jax.Array
    recipm1_sqrt_alpha_bars: jax.Array
    posterior_coefs_z0: jax.Array
    posterior_coefs_zt: jax.Array

    @property
    def num_steps(self) -> int:
        return self.betas.shape[0]


def schedule_coefficients_float64(betas, sigmas) -> dict[str, np.ndarray]:
    """Every array of a :class:`Schedule` in float64 numpy from its betas and sigmas (T,).

    What :func:`make_schedule` rounds once to the schedule's dtype and stores.
    """
    betas = np.asarray(betas, np.float64)
    alphas = 1.0 - betas
    alpha_bars = np.cumprod(alphas)
    alpha_bars_prev = np.concatenate([[1.0], alpha_bars[:-1]])
    # 1 - alpha_bar_t without cancellation: -expm1(sum log alpha_s).
    one_minus_ab = -np.expm1(np.cumsum(np.log1p(-betas)))
    one_minus_ab_prev = np.concatenate([[0.0], one_minus_ab[:-1]])
    return {
        "betas": betas,
        "alphas": alphas,
        "alpha_bars": alpha_bars,
        "sigmas": np.asarray(sigmas, np.float64),
        "sqrt_alpha_bars": np.sqrt(alpha_bars),
        "sqrt_one_minus_alpha_bars": np.sqrt(one_minus_ab),
        "eps_coefs": betas / np.sqrt(one_minus_ab),
        "recip_sqrt_alphas": 1.0 / np.sqrt(alphas),
        "recip_sqrt_alpha_bars": 1.0 / np.sqrt(alpha_bars),
        "recipm1_sqrt_alpha_bars": np.sqrt(one_minus_ab / alpha_bars),
        "posterior_coefs_z0": np.sqrt(alpha_bars_prev) * betas / one_minus_ab,
        "posterior_coefs_zt": np.sqrt(alphas) * one_minus_ab_prev / one_minus_ab,
    }


def _cosine_betas(T: int, s: float, max_beta: float) -> list[float]:
    def f(t):
        return math.cos((t / T + s) / (1 + s) * math.pi / 2) ** 2

    return [min(1.0 - f(t + 1) / f(t), max_beta) for t in range(T)]


def make_schedule(
    kind: str = "paper",
    T: int = 10,
    *,
    variance: str = "beta",
    final_noise: bool = True,
    beta_start: float = 1e-4,
    beta_end: float = 0.02,
    cosine_s: float = 0.008,
    max_beta: float = 0.999,
    dtype: Any = jnp.float32,
) -> Schedule:
    """Build a :class:`Schedule` of T steps.

    Args:
      kind: "paper" (linear 1e-4..0.02, the arguments beta_start/beta_end are ignored),
        "linear" (linear beta_start..beta_end) or "cosine".
      T: number of diffusion steps (paper: 10).
      variance: "beta" | "posterior" | "authors"; see the module docstring.
      final_noise: add noise at the last reverse step t = 1 (Eq. 7: yes).
      dtype: float dtype of the arrays (float64 works when x64 is enabled).
    Every coefficient is computed in float64 (numpy) and rounded once to `dtype`, so each
    stored value is within half an ulp of its float64 value.
    """
    if kind not in SCHEDULE_KINDS:
        raise ValueError(f"unknown schedule kind {kind!r}; expected one of {SCHEDULE_KINDS}")
    if variance not in VARIANCE_KINDS:
        raise ValueError(f"unknown variance {variance!r}; expected one of {VARIANCE_KINDS}")
    if not isinstance(T, int) or T < 1:
        raise ValueError(f"the number of diffusion steps T must be a positive int; got {T!r}")
    if kind == "paper":
        beta_start, beta_end = 1e-4, 0.02
    if kind in ("paper", "linear"):
        if not 0.0 < beta_start <= beta_end < 1.0:
            raise ValueError(
                f"linear schedule needs 0 < beta_start <= beta_end < 1; got {beta_start}, {beta_end}"
            )
        betas = [beta_start + (beta_end - beta_start) * i / max(T - 1, 1) for i in range(T)]
    else:
        betas = _cosine_betas(T, cosine_s, max_beta)

    betas = np.asarray(betas, np.float64)
    one_minus_ab = -np.expm1(np.cumsum(np.log1p(-betas)))
    one_minus_ab_prev = np.concatenate([[0.0], one_minus_ab[:-1]])
    posterior = betas * one_minus_ab_prev / one_minus_ab
    if variance == "beta":
        var = betas.copy()
    elif variance == "posterior":
        var = posterior
    else:
        var = np.concatenate([posterior[1:2] if T > 1 else posterior[:1], betas[1:]])
    sigmas = np.sqrt(var)
    if not final_noise:
        sigmas[0] = 0.0
    coefs = schedule_coefficients_float64(betas, sigmas)
    # Rounded by numpy (to nearest) before JAX sees the arrays.
    return Schedule(**{name: jnp.asarray(value.astype(np.dtype(dtype))) for name, value in coefs.items()})


def _at(values: jax.Array, t, like: jax.Array) -> jax.Array:
    """values[t - 1] shaped to broadcast against ``like`` (..., D); t is () or like.shape[:-1]."""
    t = jnp.asarray(t)
    picked = values[t - 1].astype(like.dtype)
    return picked[..., None]


def q_sample(schedule: Schedule, z0: jax.Array, t, noise: jax.Array) -> jax.Array:
    """Closed form of the forward process (Eq. 3 composed t times).

    z_t = sqrt(alpha_bar_t) z0 + sqrt(1 - alpha_bar_t) noise.

    Args:
      z0: (..., D) clean latents.  t: int step(s) in 1..T, shape () or z0.shape[:-1].
      noise: (..., D) standard normal.
    Returns: (..., D).
    """
    return _at(schedule.sqrt_alpha_bars, t, z0) * z0 + _at(schedule.sqrt_one_minus_alpha_bars, t, z0) * noise


def eps_from_x0(schedule: Schedule, z_t: jax.Array, t, x0: jax.Array) -> jax.Array:
    """The noise that takes the clean latent x0 to z_t under q(z_t | z_0):
    (z_t - sqrt(alpha_bar_t) x0) / sqrt(1 - alpha_bar_t), with the stored coefficients.

    Args: z_t, x0: (..., D).  t: int step(s) in 1..T, shape () or z_t.shape[:-1].
    """
    return (z_t - _at(schedule.sqrt_alpha_bars, t, z_t) * x0) / _at(schedule.sqrt_one_minus_alpha_bars, t, z_t)


def reverse_step(
    schedule: Schedule, z_t: jax.Array, t, eps: jax.Array, noise: jax.Array, *, clip_denoised: float | None = None
) -> jax.Array:
    """One reverse step, Eq. 7: z_{t-1} = mu_theta(z_t, t) + sigma_t * noise.

    mu_theta = (z_t - beta_t / sqrt(1 - alpha_bar_t) * eps) / sqrt(1 - beta_t)   (Eq. 5)
    and sigma_t = schedule.sigmas[t - 1] (sqrt(beta_t) for the paper's variance). Every
    coefficient is gathered from the schedule (precomputed in float64), none formed here.

    ``clip_denoised=c`` computes the same mean the way DDPM's reference code does, through
    the clean estimate z0_hat = (z_t - sqrt(1 - alpha_bar_t) eps) / sqrt(alpha_bar_t) and the
    posterior mean of q(z_{t-1} | z_t, z0_hat), with z0_hat clipped to [-c, c] first. Where
    nothing is clipped the two forms are equal (in exact arithmetic); with alpha_bar_t near 0
    the clip stops the 1 / sqrt(alpha_bar_t) amplification of eps errors that makes an unclipped chain explode.
    6D rotation entries lie in [-1, 1], so c = 1 is the natural bound for EgoHMR's latents.

    Args:
      z_t: (..., D).  t: int step in 1..T, shape () or z_t.shape[:-1].
      eps: (..., D) predicted noise.  noise: (..., D) standard normal.
      clip_denoised: None (Eq. 7 as printed) or the bound c > 0.
    Returns: z_{t-1}, (..., D).
    """
    sigma = _at(schedule.sigmas, t, z_t)
    if clip_denoised is None:
        mean = (z_t - _at(schedule.eps_coefs, t, z_t) * eps) * _at(schedule.recip_sqrt_alphas, t, z_t)
    else:
        z0_hat = _at(schedule.recip_sqrt_alpha_bars, t, z_t) * z_t - _at(schedule.recipm1_sqrt_alpha_bars, t, z_t) * eps
        z0_hat = jnp.clip(z0_hat, -clip_denoised, clip_denoised)
        mean = _at(schedule.posterior_coefs_z0, t, z_t) * z0_hat + _at(schedule.posterior_coefs_zt, t, z_t) * z_t
    return mean + sigma * noise


def sample(
    schedule: Schedule,
    eps_fn: Callable[[jax.Array, Any, jax.Array], jax.Array],
    cond: Any,
    key: jax.Array,
    shape: tuple[int, ...],
    *,
    return_chain: bool = False,
    clip_denoised: float | None = None,
    step_args: Any = None,
):
    """Ancestral sampling z_T ~ N(0, I) -> z_0 with ``lax.scan`` over t = T..1.

    Differentiable end to end (gradients reach whatever ``eps_fn`` closes over and ``cond``)
    and vmappable over ``key``. ``key`` is split into one key for z_T and one noise draw per
    step, so the same key always gives the same sample.

    Args:
      eps_fn: ``eps_fn(z_t (shape), cond, t () int32) -> (shape)``.
      cond: conditioning pytree passed through unchanged.
      key: PRNG key.  shape: latent shape, e.g. (B, 144).
      return_chain: also return the chain [z_T, ..., z_0] of shape (T + 1,) + shape.
      clip_denoised: see :func:`reverse_step` (None: Eq. 7 as printed).
      step_args: optional pytree with a leading axis of T, one slice per step in the order the
        steps run (t = T first). eps_fn is then called as ``eps_fn(z_t, cond, t, step_arg)`` and
        returns ``(eps, aux)``; the auxes come back stacked the same way.
    Returns: z_0 of ``shape`` (and the chain if asked), then the stacked auxes if step_args.
    """
    T = schedule.num_steps
    dtype = schedule.betas.dtype
    key_start, key_steps = jax.random.split(key)
    z_T = jax.random.normal(key_start, shape, dtype)
    noises = jax.random.normal(key_steps, (T,) + tuple(shape), dtype)
    steps = jnp.arange(T, 0, -1, dtype=jnp.int32)

    def body(z_t, step_inputs):
        t, noise, step_arg = step_inputs
        if step_args is None:
            eps, aux = eps_fn(z_t, cond, t), None
        else:
            eps, aux = eps_fn(z_t, cond, t, step_arg)
        z_prev = reverse_step(schedule, z_t, t, eps, noise, clip_denoised=clip_denoised)
        return z_prev, (z_prev, aux)

    z_0, (chain, auxes) = jax.lax.scan(body, z_T, (steps, noises, step_args))
    result = (z_0, jnp.concatenate([z_T[None], chain], axis=0)) if return_chain else (z_0,)
    if step_args is not None:
        result += (auxes,)
    return result if len(result) > 1 else z_0


def diffuse(schedule: Schedule, z0: jax.Array, key: jax.Array):
    """Draw the training inputs of the noise loss for clean latents z0 (..., D).

    Returns (z_t, t, eps): t uniform in 1..T with shape z0.shape[:-1] (int32), eps ~ N(0, I)
    like z0, and z_t = q_sample(schedule, z0, t, eps).
    """
    key_t, key_eps = jax.random.split(key)
    t = jax.random.randint(key_t, z0.shape[:-1], 1, schedule.num_steps + 1, dtype=jnp.int32)
    eps = jax.random.normal(key_eps, z0.shape, z0.dtype)
    return q_sample(schedule, z0, t, eps), t, eps


def noise_loss(eps_pred: jax.Array, eps: jax.Array, mask: jax.Array | None = None) -> jax.Array:
    """Noise-prediction loss of Eq. 6 / Eq. 9 as a mean squared error.

    The paper writes an L2 norm; like the authors' code (``F.mse_loss``) we average the
    squared error over the latent and batch axes.
    Args: eps_pred, eps: (..., D).  mask: optional (...) weights per example (e.g. has_weak).
    Returns: scalar.
    """
    per_example = jnp.mean(jnp.square(eps_pred - eps), axis=-1)
    if mask is None:
        return jnp.mean(per_example)
    mask = jnp.broadcast_to(jnp.asarray(mask, per_example.dtype), per_example.shape)
    return jnp.sum(mask * per_example) / jnp.maximum(jnp.sum(mask), 1.0)
