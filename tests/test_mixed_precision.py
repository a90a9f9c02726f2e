"""train.compute_dtype=bfloat16: mixed precision on the tiny model (see nets.precision)."""

import dataclasses
import typing

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

from egohmr_jax import train as train_mod
from egohmr_jax.config import ConfigError, load_config, sections
from egohmr_jax.nets.discriminator import Discriminator
from egohmr_jax.nets.egohmr import TRAIN_COMPUTE_DTYPES, EgoHMR, build_model, resolve_compute_dtype
from egohmr_jax.nets.precision import mixed_matmul

pytestmark = pytest.mark.usefixtures("persistent_xla_cache")

# |loss_bf16 - loss_f32| / loss_f32 on the tiny model's first step from the same state and
# batch: measured 1.1e-3 (`pytest -s` prints it). bf16 keeps 8 significant bits (2**-9 = 2e-3
# relative rounding per operand) and the loss sums many such products, so 3 % leaves room for
# other batches and seeds while a wrong path (a bf16 loss, a lost cast, a broken gradient of
# the first step's forward) moves it by far more.
LOSS_RTOL = 0.03


def _with_dtype(cfg, dtype, **model):
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, compute_dtype=dtype),
                               model=dataclasses.replace(cfg.model, **model))


def _dtypes(tree):
    return {str(x.dtype) for x in jax.tree.leaves(tree)}


def _eqns(jaxpr):
    """Every equation of a jaxpr, sub-jaxprs (scan, pjit, custom_vjp, cond) included."""
    for eqn in jaxpr.eqns:
        yield eqn
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    yield from _eqns(inner)


def test_train_compute_dtype_literal_equals_the_implementation_tuple():
    assert typing.get_args(sections.TrainComputeDtype) == TRAIN_COMPUTE_DTYPES


def test_inconsistent_encoder_dtype_is_refused_naming_both_keys(tiny_cfg):
    cfg = _with_dtype(tiny_cfg(), "bfloat16", encoder_dtype="float64")
    with pytest.raises(ConfigError, match=r"model\.encoder_dtype=float64 .*train\.compute_dtype=bfloat16"):
        resolve_compute_dtype(cfg)
    with pytest.raises(ConfigError, match="model.encoder_dtype=bfloat16 .*train.compute_dtype=float32"):
        train_mod.create_train_state(_with_dtype(tiny_cfg(), "float32", encoder_dtype="bfloat16"),
                                     EgoHMR(tiny_cfg().model), Discriminator(), jax.random.key(0))
    assert resolve_compute_dtype(_with_dtype(tiny_cfg(), "bfloat16", encoder_dtype="bfloat16")) == "bfloat16"
    assert build_model(_with_dtype(tiny_cfg(), "bfloat16")).compute_dtype == "bfloat16"


def test_the_config_key_is_read_from_yaml_overrides():
    cfg = load_config("synthetic_tiny", ["train.compute_dtype=bfloat16"])
    assert cfg.train.compute_dtype == "bfloat16"
    with pytest.raises(ConfigError, match="train.compute_dtype"):
        load_config("synthetic_tiny", ["train.compute_dtype=float16"])


def test_mixed_matmul_accumulates_in_float32_and_returns_float32_gradients():
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.standard_normal((3, 5, 256)), jnp.float32)
    w = jnp.asarray(rng.standard_normal((256, 7)), jnp.float32)

    def loss(fn):
        return lambda x, w: jnp.sum(jnp.sin(fn(x, w)))

    ref = jax.grad(loss(lambda x, w: x @ w), (0, 1))(x, w)
    got = jax.grad(loss(mixed_matmul), (0, 1))(x, w)
    assert [g.dtype for g in got] == [jnp.float32, jnp.float32]
    for r, g in zip(ref, got):
        # bf16 operands: ~2**-9 relative per element, sqrt(256) terms partly cancelling.
        np.testing.assert_allclose(g, r, rtol=0, atol=0.05 * float(jnp.max(jnp.abs(r))))
    # Exact on values bf16 represents: the accumulation is float32, not bf16.
    xb, wb = x.astype(jnp.bfloat16).astype(jnp.float32), w.astype(jnp.bfloat16).astype(jnp.float32)
    np.testing.assert_allclose(mixed_matmul(xb, wb), xb @ wb, rtol=1e-5, atol=1e-4)


@pytest.fixture(scope="module")
def steps(tiny_cfg, random_batch):
    """(start state, batch, {dtype: (new state, metrics)}) of one step from the same state."""
    mesh = train_mod.make_mesh(1)
    cfg = tiny_cfg()
    disc = Discriminator()
    start = jax.device_get(train_mod.create_train_state(cfg, EgoHMR(cfg.model), disc, jax.random.key(0)))
    batch = train_mod.shard_batch(random_batch(), mesh)
    out = {}
    for dtype in ("float32", "bfloat16"):
        c = _with_dtype(cfg, dtype)
        step = train_mod.make_train_step(c, EgoHMR(c.model), disc, mesh=mesh)
        out[dtype] = jax.device_get(step(train_mod.replicate(start, mesh), batch))
    return start, batch, out


@pytest.mark.slow
def test_bf16_step_keeps_float32_state_and_its_loss_is_close(steps):
    start, _, out = steps
    state, metrics = out["bfloat16"]
    for part in ("params", "batch_stats", "opt_state", "disc_params", "disc_opt_state", "constants"):
        floats = {d for d in _dtypes(getattr(state, part)) if "int" not in d}
        assert floats <= {"float32"}, (part, floats)
    assert jax.tree.structure(state) == jax.tree.structure(start)
    assert bool(metrics["finite"]) and np.isfinite(metrics["loss"])
    ref = float(out["float32"][1]["loss"])
    rel = abs(float(metrics["loss"]) - ref) / abs(ref)
    print(f"bf16 vs float32 loss: {float(metrics['loss']):.6f} vs {ref:.6f} (relative {rel:.2e})")
    assert rel < LOSS_RTOL
    # The step trains what the float32 step trains (no update lost to rounding; the blocks
    # behind a zero-initialised BatchNorm scale get no gradient in either precision).
    def moved(params):
        return jax.tree.map(lambda a, b: bool(np.any(a != b)), params, start.params)

    assert moved(state.params) == moved(out["float32"][0].params)
    assert sum(jax.tree.leaves(moved(state.params))) > len(jax.tree.leaves(state.params)) // 2


@pytest.mark.parametrize("conv", ["matmul1x1", "matmul"])
def test_bf16_step_runs_its_matmuls_and_convolutions_in_bf16(tiny_cfg, random_batch, conv):
    cfg = _with_dtype(tiny_cfg(), "bfloat16", encoder_conv=conv)
    model, disc = EgoHMR(cfg.model), Discriminator()
    state = train_mod.create_train_state(cfg, model, disc, jax.random.key(0))
    batch = {k: jnp.asarray(v) for k, v in random_batch().items()}
    jaxpr = jax.make_jaxpr(train_mod.train_step_fn(cfg, model, disc))(state, batch).jaxpr

    def operand_dtypes(name):
        return [tuple(str(v.aval.dtype) for v in e.invars[:2]) for e in _eqns(jaxpr) if e.primitive.name == name]

    dots = operand_dtypes("dot_general")
    bf16_dots = [d for d in dots if d == ("bfloat16", "bfloat16")]
    # Encoder matmul convolutions and denoiser layers, forward and both gradients.
    assert len(bf16_dots) >= 30, dots
    # What stays float32 is small: heads, discriminator, output layers, SMPL-free losses.
    assert all("bfloat16" not in d or d == ("bfloat16", "bfloat16") for d in dots), "mixed-dtype dot"
    convs = operand_dtypes("conv_general_dilated")
    if conv == "matmul":
        assert convs == []
    else:  # the 3x3 and stem convolutions stay lax convolutions, in bf16
        assert convs and all(d == ("bfloat16", "bfloat16") for d in convs), convs
    f32_jaxpr = jax.make_jaxpr(train_mod.train_step_fn(_with_dtype(cfg, "float32"), model, disc))(state, batch).jaxpr
    assert not any("bfloat16" in str(v.aval.dtype) for e in _eqns(f32_jaxpr) for v in e.outvars)
