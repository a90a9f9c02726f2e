import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from egohmr_jax import losses
from egohmr_jax.nets.discriminator import Discriminator
from egohmr_jax.nets.egohmr import (
    LOWER_BODY_JOINTS,
    EgoHMR,
    ModelConfig,
    blend_lower_body,
    for_sampling,
    init_variables,
    sample_poses,
)
from egohmr_jax.smpl.rotations import axis_angle_to_matrix, matrix_to_rot6d

B, S, Z = 2, 32, 16


class StandInEncoder(nn.Module):
    """One strided conv + BatchNorm + mean pool with the ResNet interface and feature width.

    Most tests use it because compiling the real ResNet forward/backward dominates their run
    time; test_jitted_loss_and_grad_decrease_on_a_fixed_batch uses the real ResNet.
    """

    stage_sizes: tuple = (1, 1, 1, 1)
    width: int = 8
    dtype: object = jnp.float32

    @nn.compact
    def __call__(self, x, train):
        features = 4 * self.width * 2 ** (len(self.stage_sizes) - 1)
        y = nn.Conv(features, (3, 3), strides=(4, 4))(x)
        y = nn.relu(nn.BatchNorm(use_running_average=not train)(y))
        return jnp.mean(y, axis=(1, 2))


def _key(seed):
    # RBG keys: compiling threefry bit generation dominates these tests' run time on CPU
    # (about 2.5x the compile time of the whole training forward).
    return jax.random.key(seed, impl="rbg")


def _rngs(seed):
    k = jax.random.split(_key(seed), 3)
    return {"dropout": k[0], "noise": k[1], "sample": k[2]}


def _batch():
    rng = np.random.default_rng(1)  # numpy: no bit-generator programs to compile
    image = jnp.asarray(rng.uniform(size=(B, S, S, 3)), jnp.float32)
    zoom = jnp.asarray(rng.uniform(size=(B, Z, Z, 3)), jnp.float32)
    weak_pose = jax.jit(axis_angle_to_matrix)(jnp.asarray(0.3 * rng.standard_normal((B, 24, 3)), jnp.float32))
    weak_betas = jnp.asarray(0.5 * rng.standard_normal((B, 10)), jnp.float32)
    return image, zoom, weak_pose, weak_betas


@pytest.fixture(scope="module")
def tiny():
    model = EgoHMR(ModelConfig.tiny(), encoder_cls=StandInEncoder)
    variables = init_variables(model, _key(0), S, Z, B)
    return (model, variables) + _batch()


@pytest.fixture(scope="module")
def sample10(tiny):
    """sample_poses(K=10) compiled once, as a function of the variables."""
    model, _, image, zoom, _, _ = tiny
    return jax.jit(lambda v: sample_poses(model, v, image, zoom, _key(0), 10))


def test_config_validation():
    with pytest.raises(ValueError, match="denoiser_width"):
        ModelConfig(denoiser_width=1000)
    with pytest.raises(ValueError, match="reweight"):
        ModelConfig(reweight="none")
    assert ModelConfig().feature_dim == 2048 and ModelConfig.tiny().feature_dim == 256


def test_init_variables_is_one_program():
    # Eagerly, flax's init compiles each of its several hundred ops as a program of its own.
    compiles = []

    def listen(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(kwargs.get("fun_name"))

    model = EgoHMR(ModelConfig.tiny(), encoder_cls=StandInEncoder)
    key = _key(0)
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        variables = init_variables(model, key, S, Z, B)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert compiles == ["jit(init)"]
    assert set(variables) == {"params", "batch_stats", "constants"}


def test_paper_size_shapes_with_eval_shape():
    model = EgoHMR(ModelConfig())
    variables = jax.eval_shape(lambda k: init_variables(model, k, 384, 56, 1), jax.random.key(0))
    assert variables["constants"]["mean_betas"].shape == (10,)
    n_params = sum(math.prod(x.shape) for x in jax.tree.leaves(variables["params"]))
    assert 100e6 < n_params < 115e6  # two ResNet-50s (23.5M each) + two 2048-wide denoisers
    image = jax.ShapeDtypeStruct((4, 384, 384, 3), jnp.float32)
    zoom = jax.ShapeDtypeStruct((4, 56, 56, 3), jnp.float32)
    target = jax.ShapeDtypeStruct((4, 24, 6), jnp.float32)

    def train_forward(v, image, zoom, target):
        return model.apply(
            v, image, zoom, train=True, target_pose6d=target, rngs=_rngs(0), mutable=["batch_stats"]
        )

    out, updates = jax.eval_shape(train_forward, variables, image, zoom, target)
    expected = {
        "pose6d_full": (4, 24, 6),
        "pose6d_local": (4, 9, 6),
        "blend_weights": (4, 9),
        "pose6d": (4, 24, 6),
        "rotmat": (4, 24, 3, 3),
        "betas": (4, 10),
        "eps_pred_full": (4, 144),
        "eps_full": (4, 144),
        "eps_pred_local": (4, 54),
        "eps_local": (4, 54),
    }
    for name, shape in expected.items():
        assert getattr(out, name).shape == shape, name
    assert jax.tree.structure(updates["batch_stats"]) == jax.tree.structure(variables["batch_stats"])
    samples = jax.eval_shape(lambda v, i, z: sample_poses(model, v, i, z, jax.random.key(0), 10), variables, image, zoom)
    assert samples.rotmat.shape == (10, 4, 24, 3, 3) and samples.betas.shape == (10, 4, 10)


def test_training_forward_outputs(tiny):
    model, variables, image, zoom, weak_pose, _ = tiny
    target = matrix_to_rot6d(weak_pose)
    fwd = jax.jit(
        lambda v, r: model.apply(v, image, zoom, train=True, target_pose6d=target, rngs=r, mutable=["batch_stats"])
    )
    out, updates = fwd(variables, _rngs(5))
    assert out.eps_pred_full.shape == (B, 144) and out.eps_local.shape == (B, 54)
    np.testing.assert_allclose(np.linalg.det(np.asarray(out.rotmat)), 1.0, atol=1e-4)
    # Eq. 8 on the lower body, the full branch elsewhere.
    idx = np.asarray(LOWER_BODY_JOINTS)
    w = np.asarray(out.blend_weights)[..., None]
    np.testing.assert_allclose(
        out.pose6d[:, idx], (1 - w) * out.pose6d_full[:, idx] + w * out.pose6d_local, rtol=1e-5, atol=1e-6
    )
    others = np.setdiff1d(np.arange(24), idx)
    np.testing.assert_array_equal(out.pose6d[:, others], out.pose6d_full[:, others])
    # BatchNorm statistics moved in training mode.
    before = jax.tree.leaves(variables["batch_stats"])
    after = jax.tree.leaves(updates["batch_stats"])
    assert any(float(jnp.abs(a - b).max()) > 0 for a, b in zip(after, before))
    # Different 'sample' keys give different chains; the same keys the same output.
    out2, _ = fwd(variables, {**_rngs(5), "sample": _key(77)})
    out3, _ = fwd(variables, _rngs(5))
    assert float(jnp.abs(out2.pose6d_full - out.pose6d_full).max()) > 1e-4
    np.testing.assert_array_equal(out3.pose6d, out.pose6d)


def test_without_zoom_the_weight_is_zero(tiny):
    model, variables, image, _, _, _ = tiny
    out = jax.jit(lambda v: model.apply(v, image, None, train=False, rngs=_rngs(1)))(variables)
    assert out.pose6d_local is None and out.eps_pred_full is None
    np.testing.assert_array_equal(out.blend_weights, 0.0)
    np.testing.assert_array_equal(out.pose6d, out.pose6d_full)


def test_mean_betas_constant_is_added(tiny, sample10):
    variables = tiny[1]

    def f(v):
        return sample10(v).betas[0]

    moved = {**variables, "constants": {"mean_betas": jnp.arange(10.0)}}
    np.testing.assert_allclose(f(moved) - f(variables), jnp.broadcast_to(jnp.arange(10.0), (B, 10)), rtol=1e-5)


def test_ablation_switches():
    image = jnp.ones((1, S, S, 3))
    zoom = jnp.ones((1, Z, Z, 3))
    target = jnp.zeros((1, 24, 6))

    def build(cfg, compute):
        model = EgoHMR(cfg, encoder_cls=StandInEncoder)

        def run(k):
            v = init_variables(model, k, S, Z, 1)
            return v, model.apply(v, image, zoom, train=False, target_pose6d=target, rngs=_rngs(2))

        return (jax.jit(run) if compute else lambda k: jax.eval_shape(run, k))(_key(0))

    # Structure from tracing alone (cheap), values from one compiled run.
    v, o = build(ModelConfig.tiny(use_local_branch=False), compute=False)
    assert "encoder_local" not in v["params"] and "denoiser_local" not in v["params"]
    assert o.pose6d_local is None and o.eps_pred_local is None and o.eps_pred_full.shape == (1, 144)
    v, o = build(ModelConfig.tiny(reweight="fixed"), compute=False)
    assert "reweight_head" not in v["params"] and o.blend_weights.shape == (1, 9)
    v, o = build(ModelConfig.tiny(head="regression", reweight="fixed", fixed_weight=0.25), compute=True)
    assert "denoiser_full" not in v["params"] and "regressor_local" in v["params"]
    assert o.eps_pred_full is None and o.pose6d_local.shape == (1, 9, 6)
    np.testing.assert_allclose(o.blend_weights, 0.25)
    idx = np.asarray(LOWER_BODY_JOINTS)
    np.testing.assert_allclose(o.pose6d[:, idx], 0.75 * o.pose6d_full[:, idx] + 0.25 * o.pose6d_local, rtol=1e-5)


def test_sample_poses_runs_the_encoders_once(tiny, sample10):
    model, variables, image, zoom, _, _ = tiny

    def n_convs(fn):
        return str(jax.make_jaxpr(fn)(variables)).count("conv_general_dilated")

    encode_only = n_convs(lambda v: model.apply(v, image, zoom, method=EgoHMR.encode))
    ten = n_convs(lambda v: sample_poses(model, v, image, zoom, _key(0), 10))
    assert encode_only > 0 and ten == encode_only
    samples = sample10(variables)
    assert samples.pose6d.shape == (10, B, 24, 6) and samples.rotmat.shape == (10, B, 24, 3, 3)
    spread = np.asarray(samples.pose6d_full).std(axis=0)
    assert spread.min() > 0  # the K samples differ
    # The deterministic heads agree across samples.
    np.testing.assert_allclose(samples.betas, jnp.broadcast_to(samples.betas[0], samples.betas.shape), rtol=1e-6)


def test_for_sampling_is_the_same_sampler(tiny, sample10):
    model, variables, image, zoom, _, _ = tiny
    served_model, served = for_sampling(model, variables)
    assert served_model.denoiser_layout == "out_in" and model.denoiser_layout == "in_out"
    trained = variables["params"]["denoiser_full"]["stage0"]["dense2"]["kernel"]
    np.testing.assert_array_equal(served["params"]["denoiser_full"]["stage0"]["dense2"]["kernel"], np.asarray(trained).T)
    assert served["params"]["encoder_full"] is variables["params"]["encoder_full"]
    want = sample10(variables)
    got = jax.jit(lambda v: sample_poses(served_model, v, image, zoom, _key(0), 10))(served)
    np.testing.assert_allclose(got.pose6d, want.pose6d, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(got.betas, want.betas)
    # Once is enough: the serving form comes back unchanged, as does a model without denoisers.
    assert for_sampling(served_model, served) == (served_model, served)
    regression = EgoHMR(ModelConfig.tiny(head="regression"), encoder_cls=StandInEncoder)
    assert for_sampling(regression, variables) == (regression, variables)


@pytest.mark.slow
def test_sample_k_equals_decode_with_the_kth_split_key(tiny):
    # Threefry keys (the default): RBG bits are not guaranteed to be the same under vmap.
    model, variables, image, zoom, _, _ = tiny
    key = jax.random.key(0)
    samples = jax.jit(lambda v: sample_poses(model, v, image, zoom, key, 4))(variables)
    feats = jax.jit(lambda v: model.apply(v, image, zoom, method=EgoHMR.encode))(variables)
    key3 = jax.random.split(key, 4)[3]
    one = jax.jit(lambda v, f: model.apply(v, f, method=EgoHMR.decode, rngs={"sample": key3}))(variables, feats)
    np.testing.assert_allclose(samples.pose6d[3], one.pose6d, rtol=1e-4, atol=1e-5)


def test_blend_lower_body_helper():
    full = jnp.zeros((2, 24, 6))
    local = jnp.ones((2, 9, 6))
    out = blend_lower_body(full, local, jnp.full((2, 9), 0.25))
    np.testing.assert_allclose(out[:, jnp.asarray(LOWER_BODY_JOINTS)], 0.25)
    assert float(out[:, 3].max()) == 0.0 and float(out[:, 12:].max()) == 0.0


@pytest.mark.slow
def test_jitted_loss_and_grad_decrease_on_a_fixed_batch():
    # The real tiny ResNet (1, 1, 1, 1) x width 8 on 32 px images.
    model = EgoHMR(ModelConfig.tiny())
    variables = init_variables(model, _key(0), S, Z, B)
    image, zoom, weak_pose, weak_betas = _batch()
    disc = Discriminator()
    disc_vars = jax.jit(disc.init)(_key(9), weak_pose[:, 1:], weak_betas)
    cfg = losses.LossConfig()
    params = variables["params"]
    rest = {k: v for k, v in variables.items() if k != "params"}
    target = losses.diffusion_target(weak_pose, _key(8), cfg.target_noise_std)
    rngs = _rngs(3)

    def loss_fn(params, batch_stats):
        out, updates = model.apply(
            {**rest, "params": params, "batch_stats": batch_stats},
            image,
            zoom,
            train=True,
            target_pose6d=target,
            rngs=rngs,
            mutable=["batch_stats"],
        )
        fake = disc.apply(disc_vars, out.rotmat[:, 1:], out.betas)
        total, terms = losses.generator_loss(out, weak_pose, weak_betas, fake, cfg)
        return total, (terms, updates["batch_stats"])

    opt = optax.adam(3e-3)
    opt_state = opt.init(params)

    @jax.jit
    def step(params, opt_state, batch_stats):
        (loss, (terms, new_stats)), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch_stats)
        upd, opt_state = opt.update(grads, opt_state, params)
        return optax.apply_updates(params, upd), opt_state, new_stats, loss, terms, grads

    batch_stats = rest["batch_stats"]
    first_grads = None
    history = []
    for _ in range(30):
        params, opt_state, batch_stats, loss, terms, grads = step(params, opt_state, batch_stats)
        first_grads = grads if first_grads is None else first_grads
        history.append(float(loss))
    assert set(terms) >= {"noise_full", "noise_local", "orthonormal_full", "orthonormal_local", "global_orient", "body_pose", "betas", "adversarial", "total"}
    assert np.all(np.isfinite(history))
    assert history[-1] < 0.5 * history[0], history
    # The parameter loss reaches the denoisers through the reverse chain, and R gets gradients.
    g = first_grads
    for name in ("denoiser_full", "denoiser_local", "reweight_head", "shape_head", "encoder_full", "encoder_local"):
        assert float(sum(jnp.abs(x).sum() for x in jax.tree.leaves(g[name]))) > 0, name


@pytest.mark.parametrize("compute_dtype", ["float32", "bfloat16"])
def test_stacked_denoiser_weight_grads_equal_the_per_step_ones(compute_dtype):
    # Dropout 0.2 inside the chain, both branches, the noise-loss calls beside the chains.
    image, zoom, weak_pose, _ = _batch()
    target = matrix_to_rot6d(weak_pose)
    grads = {}
    for mode in ("per_step", "stacked"):
        model = EgoHMR(ModelConfig.tiny(denoiser_weight_grads=mode), encoder_cls=StandInEncoder,
                       compute_dtype=compute_dtype)
        variables = init_variables(model, _key(0), S, Z, B)

        def loss(params):
            out, _ = model.apply({**variables, "params": params}, image, zoom, train=True, target_pose6d=target,
                                 rngs=_rngs(3), mutable=["batch_stats"])
            return jnp.sum(jnp.sin(out.pose6d)) + jnp.sum(out.eps_pred_full**2) + jnp.sum(out.eps_pred_local**2)

        grads[mode] = jax.jit(jax.value_and_grad(loss))(variables["params"])
    np.testing.assert_array_equal(grads["stacked"][0], grads["per_step"][0])
    per_step, stacked = grads["per_step"][1], grads["stacked"][1]
    for name in ("denoiser_full", "denoiser_local"):
        for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(per_step[name]), jax.tree.leaves(stacked[name])):
            scale = float(jnp.max(jnp.abs(a)))
            assert scale > 0, (name, path)
            np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-5 * scale, err_msg=f"{name}{jax.tree_util.keystr(path)}")
    for a, b in zip(jax.tree.leaves(per_step["encoder_full"]), jax.tree.leaves(stacked["encoder_full"])):
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-5 * float(jnp.max(jnp.abs(a))))


@pytest.mark.slow
def test_batchnorm_denoiser_option_trains_through_the_chain():
    model = EgoHMR(ModelConfig.tiny(norm="batch", use_local_branch=False), encoder_cls=StandInEncoder)
    variables = init_variables(model, _key(0), S, Z, B)
    assert "denoiser_full" in variables["batch_stats"]
    image, _, weak_pose, _ = _batch()
    target = matrix_to_rot6d(weak_pose)

    def loss(params):
        out, upd = model.apply(
            {**variables, "params": params}, image, None, train=True, target_pose6d=target, rngs=_rngs(1),
            mutable=["batch_stats"],
        )
        return jnp.sum(out.pose6d**2), upd

    grads, upd = jax.jit(jax.grad(loss, has_aux=True))(variables["params"])
    assert float(sum(jnp.abs(g).sum() for g in jax.tree.leaves(grads["denoiser_full"]))) > 0
    moved = jax.tree.map(lambda a, b: float(jnp.abs(a - b).max()), upd["batch_stats"]["denoiser_full"],
                         variables["batch_stats"]["denoiser_full"])
    assert max(jax.tree.leaves(moved)) > 0


def test_x0_prediction_turns_the_denoiser_output_into_the_chain_result():
    # A denoiser whose output layer ignores its input and predicts the clean latent c: with
    # the posterior variance (no noise at t = 1) every sample must come out exactly c, which
    # only holds if the x0 -> eps conversion inverts the reverse step's clean estimate (to
    # float32 round-off amplified by 1 / sqrt(1 - alpha_bar_1) = 100: about 1e-4).
    cfg = ModelConfig.tiny(schedule="linear", beta_end=0.5, variance="posterior", clip_denoised=1.0, prediction="x0")
    model = EgoHMR(cfg, encoder_cls=StandInEncoder)
    variables = init_variables(model, _key(0), S, Z, B)
    image, zoom, weak_pose, _ = _batch()
    rng = np.random.default_rng(3)
    targets = {}
    params = jax.tree.map(lambda x: x, variables["params"])
    for name, width in (("denoiser_full", 144), ("denoiser_local", 54)):
        c = jnp.asarray(rng.uniform(-0.9, 0.9, width), jnp.float32)
        out = params[name]["output"]
        params[name]["output"] = {"kernel": jnp.zeros_like(out["kernel"]), "bias": c}
        targets[name] = c
    variables = {**variables, "params": params}
    samples = jax.jit(lambda v: sample_poses(model, v, image, zoom, _key(1), 3))(variables)
    want_full = jnp.broadcast_to(targets["denoiser_full"].reshape(24, 6), samples.pose6d_full.shape)
    np.testing.assert_allclose(samples.pose6d_full, want_full, atol=5e-4)
    want_local = jnp.broadcast_to(targets["denoiser_local"].reshape(9, 6), samples.pose6d_local.shape)
    np.testing.assert_allclose(samples.pose6d_local, want_local, atol=5e-4)
    # Training pairs: the denoiser output against the clean target latent.
    target6d = matrix_to_rot6d(weak_pose)
    out = model.apply(variables, image, zoom, train=True, target_pose6d=target6d, rngs=_rngs(2), mutable=["batch_stats"])[0]
    np.testing.assert_allclose(out.eps_full, target6d.reshape(B, 144), atol=1e-6)
    np.testing.assert_allclose(out.eps_pred_full, jnp.broadcast_to(targets["denoiser_full"], (B, 144)), atol=1e-6)
    np.testing.assert_allclose(out.eps_local, target6d[:, jnp.asarray(LOWER_BODY_JOINTS)].reshape(B, 54), atol=1e-6)
    with pytest.raises(ValueError, match="prediction"):
        ModelConfig(prediction="v")
