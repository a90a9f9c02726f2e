"""Fixtures shared by the test modules (no test module imports another): kept in one file,
as pytest requires for fixtures shared across folders without imports.

The tiny model is ResNet (1,1,1,1) width 8 on 32 px images with T = 10 diffusion steps.
The factories (`tiny_cfg`, `random_batch`, `records`) are fixtures that return functions, so
a test builds as many configs or batches as it needs.
"""

import os
import pickle
import tempfile
import types

import cv2
import jax
import numpy as np
import pytest

import egohmr_jax.data as data_pkg
from egohmr_jax.config import Config, DataConfig, ModelConfig, TrainConfig
from egohmr_jax.data import InMemorySource
from egohmr_jax.smpl.rotations import axis_angle_to_matrix

#: XLA:CPU code generation flags for the tests, each applied unless XLA_FLAGS names it. Most of
#: the suite's time is XLA compiling small programs, and most of that is generating machine code
#: whose run-time speed the tests do not need. LLVM's optimisation level 0: a clean-cache run on
#: 2 cores, 2026-12-17, 857 s -> 558 s. The legacy loop emitters instead of the MLIR fusion
#: emitters: the tiny train step's code generation 12.0-13.1 s -> 5.6-8.9 s, its whole compile
#: 18-21 s -> 11-15 s (three alternating runs each). XLA's graph passes (fusion, layout,
#: simplification) still run, so the tests check the programs a run executes, with plainer code.
TEST_CPU_CODEGEN_FLAGS = {"--xla_backend_optimization_level": "0",
                          "--xla_cpu_use_fusion_emitters": "false"}


def _with_unoptimised_cpu_codegen(xla_flags: str, jax_platforms: str) -> str:
    """XLA_FLAGS for a CPU test run: `TEST_CPU_CODEGEN_FLAGS` added, except the ones XLA_FLAGS
    already names. Device runs (JAX_PLATFORMS naming an accelerator) are left alone."""
    if jax_platforms not in ("", "cpu"):
        return xla_flags
    added = [f"{name}={value}" for name, value in TEST_CPU_CODEGEN_FLAGS.items() if name not in xla_flags]
    return " ".join([*xla_flags.split(), *added])


# XLA reads its flags once, when it starts its first backend (importing starts none).
os.environ["XLA_FLAGS"] = _with_unoptimised_cpu_codegen(os.environ.get("XLA_FLAGS", ""),
                                                        os.environ.get("JAX_PLATFORMS", ""))

XLA_CACHE_DIR = os.environ.get("EGOHMR_TEST_XLA_CACHE",
                               os.path.join(tempfile.gettempdir(), "egohmr_jax_test_xla_cache"))


def make_tiny_cfg(**train_overrides) -> Config:
    train = dict(batch_size=4, num_steps=4, log_every=1, val_every=0, checkpoint_every=100,
                 max_nonfinite=3, async_checkpoint=False)
    train.update(train_overrides)
    return Config(model=ModelConfig.tiny(),
                  data=DataConfig(root="in-memory", image_size=32, zoom_size=8),
                  train=TrainConfig(**train))


def make_random_batch(seed=0, batch_size=4):
    rng = np.random.default_rng(seed)
    pose = axis_angle_to_matrix(0.3 * rng.normal(size=(batch_size, 24, 3)).astype(np.float32))
    return {"image": rng.random((batch_size, 32, 32, 3), dtype=np.float32),
            "zoom": rng.random((batch_size, 8, 8, 3), dtype=np.float32),
            "weak_pose": np.asarray(pose, np.float32),
            "weak_betas": rng.normal(size=(batch_size, 10)).astype(np.float32),
            "has_weak": np.ones(batch_size, bool)}


def make_records(n=8, seed=0):
    rng = np.random.default_rng(seed)
    pose = np.asarray(axis_angle_to_matrix(0.3 * rng.normal(size=(n, 24, 3)).astype(np.float32)))
    return [{"frame": rng.integers(0, 255, size=(40, 48, 3), dtype=np.uint8),
             "weak_pose": pose[i].astype(np.float32),
             "weak_betas": rng.normal(size=10).astype(np.float32), "has_weak": np.bool_(True),
             "gt_joints": rng.normal(size=(15, 3)).astype(np.float32), "has_gt": np.bool_(True),
             "action": np.int32(i % 3), "subject": np.int32(0), "index": np.int64(i)}
            for i in range(n)]


def pytest_xdist_auto_num_workers(config):
    """`-n auto`: one worker per core, at most 4. Every worker is a JAX process that compiles
    its own programs (with `--dist loadscope` a module's fixtures are built in one worker), so
    past a few workers they cost memory more than they save time."""
    return min(4, len(os.sched_getaffinity(0)))


def pytest_configure(config):
    # `--dist loadscope` queues modules by their number of tests, most first, unless told not
    # to. That puts the slowest modules, a single end-to-end test each, last, where one worker
    # runs them alone while the other has finished; the order below is kept instead.
    if getattr(config.option, "loadscopereorder", False):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    """Modules holding a test marked slow first (in collection order), then the rest, so that
    the long modules start early and the many short ones fill the end of a parallel run."""
    slow = {item.nodeid.split("::", 1)[0] for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.nodeid.split("::", 1)[0] not in slow)


@pytest.fixture(scope="session")
def xla_cache_dir():
    return XLA_CACHE_DIR


@pytest.fixture(scope="module")
def persistent_xla_cache():
    """Compiling the tiny train step takes minutes on a loaded 2-core CPU, so compiled
    programs are kept on disk and reused by later test files, subprocesses and runs."""
    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
             "jax_persistent_cache_min_entry_size_bytes")
    old = {n: getattr(jax.config, n) for n in names}
    jax.config.update("jax_compilation_cache_dir", XLA_CACHE_DIR)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    yield
    for n, v in old.items():
        jax.config.update(n, v)


@pytest.fixture(scope="session")
def tiny_cfg():
    """tiny_cfg(**train_overrides) -> the tiny Config."""
    return make_tiny_cfg


@pytest.fixture(scope="session")
def random_batch():
    """random_batch(seed=0, batch_size=4) -> a train batch of random arrays."""
    return make_random_batch


@pytest.fixture(scope="session")
def records():
    """records(n=8, seed=0) -> n in-memory records with weak labels and ground truth."""
    return make_records


def in_memory_source(data_cfg, split, *, train_frames=8, other_frames=4, weak_labels=True):
    """What `memory_data` puts in place of `egohmr_jax.data.make_source` (whose
    `weak_labels=False`, asked for by evaluation, changes nothing for in-memory records)."""
    is_train = split in ("train", data_cfg.train_split)
    return InMemorySource(make_records(train_frames if is_train else other_frames,
                                       seed=0 if split == "train" else 1))


@pytest.fixture(scope="session")
def memory_source():
    """memory_source(data_cfg, split, *, train_frames=8, other_frames=4) -> InMemorySource."""
    return in_memory_source


@pytest.fixture
def memory_data(monkeypatch):
    """make_source returns in-memory records (train split 8 frames, others 4)."""
    monkeypatch.setattr(data_pkg, "make_source", in_memory_source)
    return in_memory_source


def _trees_equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


@pytest.fixture(scope="session")
def trees_equal():
    """trees_equal(a, b) -> True when every leaf of two pytrees is equal."""
    return _trees_equal


# ---- a GlobalEgoMocap test set in its released layout --------------------------------------


def _jpeg(value):
    return cv2.imencode(".jpg", np.full((8, 8, 3), value, np.uint8))[1].tobytes()


def build_globalegomocap_release(root, table, *, marked=()):
    """Each sequence of `table` as released: imgs/ holds the whole recording (img_XXXXXX.jpg,
    all one grey except the `marked` image indices, whose value is 40 + 10 * position), and
    <seq>/<name>.pkl a plain ndarray of end - start poses: label k is one fixed skeleton
    (a helix, metres) shifted by k mm on every axis."""
    plain = _jpeg(128)
    for seq, (gt_name, start, end) in table.items():
        imgs = root / seq / "imgs"
        imgs.mkdir(parents=True)
        for i in range(end + 3):  # a few frames after the window, as in the recording
            data = _jpeg(40 + 10 * marked.index(i)) if i in marked else plain
            (imgs / f"img_{i:06d}.jpg").write_bytes(data)
        j = np.arange(15)
        skeleton = 0.3 * np.stack([np.cos(j), np.sin(j), 0.3 * j], axis=-1)
        labels = skeleton + np.arange(end - start, dtype=np.float64)[:, None, None] * 1e-3
        with open(root / seq / gt_name, "wb") as f:
            pickle.dump(labels, f)
    return root


@pytest.fixture(scope="session")
def globalegomocap_release():
    """globalegomocap_release(root, table, *, marked=()) -> root, a GlobalEgoMocap copy in the
    released layout holding the sequences of `table` (see build_globalegomocap_release)."""
    return build_globalegomocap_release


# ---- an ECHP tree in the layout the authors' loader reads ---------------------------------

#: Environments of the `echp_vicon_tree` fixture: VICON test envs (Info_vicon/) and training envs
#: (Info/ + shape_info/), each with ECHP_FRAMES_PER_ENV frames.
ECHP_VICON_ENVS = ("S1_walking", "S2_boxing")
ECHP_TRAIN_ENVS = ("S3_dancing", "S4_kicking")
ECHP_FRAMES_PER_ENV = 3
#: The absolute prefix the fixture's `ego_mat` paths carry (the authors' machine, absent here).
ECHP_FOREIGN_PREFIX = "/home/someone/Data/ECHA"


def echp_skeleton_mm():
    """The one 15-joint skeleton (a helix, millimetres) every ECHP fixture label shifts."""
    j = np.arange(15)
    return 300.0 * np.stack([np.cos(j), np.sin(j), 0.3 * j], axis=-1)


def echp_fixture_joints_mm(env_index, frame):
    """`p3d_1_gt` of frame `frame` of VICON env `env_index`: the skeleton + (10 e + k) mm."""
    return echp_skeleton_mm() + float(10 * env_index + frame)


def echp_fixture_pixel(split_index, env_index, frame):
    """The grey value of a fixture image: VICON (split 0) or training (split 1) env, frame."""
    return 20 + 100 * split_index + 30 * env_index + 10 * frame


def echp_fixture_weak_label(env_index, frame):
    """(pose (24, 3, 3), betas (10,)) of training env `env_index` frame `frame`."""
    from scipy.spatial.transform import Rotation  # only the ECHP fixtures need it
    seed = 100 * env_index + frame
    pose = Rotation.random(24, random_state=seed).as_matrix()
    betas = np.full(10, 0.1 * seed)
    return pose, betas


def build_echp_vicon_tree(root):
    """Write an ECHP tree as the authors' loader (Lrnyux/EgoHMR dataset.py) reads it:

      Info_vicon/<env>/<k:05d>.mat  p3d_1_gt (15, 3) mm (echp_fixture_joints_mm), ego_mat: the
                                    image path as the authors' machine stored it
                                    (ECHP_FOREIGN_PREFIX/imgs_vicon/<env>/<k:05d>.jpg)
      imgs_vicon/<env>/<k:05d>.jpg  the images (echp_fixture_pixel(0, e, k) grey, 24 x 32)
      Info/<env>/<k:05d>.mat        training frames: ego_mat only (-> imgs/<env>/...)
      imgs/<env>/<k:05d>.jpg        (echp_fixture_pixel(1, e, k) grey)
      shape_info/<env>/<1500+j:05d>.mat  weak labels: pose (1, 216), betas (1, 10), name, env,
                                    frame_ids; file j holds frame k = (j + 1) % 3, so a reader
                                    that pairs by file stem or file order gets them wrong.
    """
    import scipy.io  # only the ECHP fixtures need it
    for split_index, (info, imgs, envs) in enumerate(
            (("Info_vicon", "imgs_vicon", ECHP_VICON_ENVS), ("Info", "imgs", ECHP_TRAIN_ENVS))):
        for e, env in enumerate(envs):
            (root / info / env).mkdir(parents=True)
            (root / imgs / env).mkdir(parents=True)
            for k in range(ECHP_FRAMES_PER_ENV):
                image = np.full((24, 32, 3), echp_fixture_pixel(split_index, e, k), np.uint8)
                cv2.imwrite(str(root / imgs / env / f"{k:05d}.jpg"), image)
                fields = {"ego_mat": f"{ECHP_FOREIGN_PREFIX}/{imgs}/{env}/{k:05d}.jpg"}
                if split_index == 0:
                    fields["p3d_1_gt"] = echp_fixture_joints_mm(e, k)
                scipy.io.savemat(str(root / info / env / f"{k:05d}.mat"), fields)
            if split_index == 1:
                (root / "shape_info" / env).mkdir(parents=True)
                for j in range(ECHP_FRAMES_PER_ENV):
                    k = (j + 1) % ECHP_FRAMES_PER_ENV
                    pose, betas = echp_fixture_weak_label(e, k)
                    scipy.io.savemat(str(root / "shape_info" / env / f"{1500 + j:05d}.mat"),
                                     {"pose": pose.reshape(1, 216), "betas": betas[None],
                                      "name": f"subject{e}", "env": env, "frame_ids": k})
    return root


@pytest.fixture(scope="session")
def echp_vicon_tree(tmp_path_factory):
    """Root of a tiny ECHP tree in the authors' layout (see build_echp_vicon_tree): 2 VICON
    test envs and 2 training envs with shape_info weak labels, 3 frames each. Read-only: a
    test that edits it copies it first."""
    return build_echp_vicon_tree(tmp_path_factory.mktemp("echp_vicon"))


# ---- the README's real-data recipe: stand-ins in the released layouts -----------------------
#
# Each builder writes a tiny tree in exactly the layout a licensed release has (file names,
# pickle / .mat keys, windows, units, frames), filled with synthetic renders, so that the
# README's commands run on it unchanged. The facts behind each layout: docs/references.md.

#: EgoPW sequences of the stand-in: (identity, sequence), each RECIPE_EGOPW_FRAMES frames.
RECIPE_EGOPW_SEQUENCES = (("jian", "jian_walking"), ("lingjie", "lingjie_dancing"))
RECIPE_EGOPW_FRAMES = 6
#: The GlobalEgoMocap sequence the stand-in holds: its released window [557, 1857) needs the
#: whole recording's 1,857 images; only the first RECIPE_EVAL_FRAMES are scored in the tests.
RECIPE_GLOBALEGOMOCAP_SEQUENCE = "jian3"
RECIPE_MO2CAP2_SEQUENCES = {"weipeng_studio": (4, 4), "olek_outdoor": (3, 5)}  # images, poses


def make_synthetic_renders(out_dir, frames=16, size=64):
    """Render a tiny synthetic set once -> dict of numpy arrays: frame (N, S, S, 3) uint8 RGB,
    gt_joints (N, 15, 3) metres camera frame, weak_pose (N, 24, 3, 3), weak_betas (N, 10)."""
    from egohmr_jax.data.synthetic import SynthConfig, SyntheticSource, generate  # renders only

    cfg = SynthConfig(frames_train=frames, frames_val=0, frames_test=0, subjects_train=2,
                      subjects_val=0, subjects_test=1, frame_size=size, seq_len=4)
    generate(cfg, out_dir, progress=False, workers=1, contact_sheet=False)
    source = SyntheticSource(out_dir, "train")
    records = [source[i] for i in range(len(source))]
    return {key: np.stack([r[key] for r in records])
            for key in ("frame", "gt_joints", "weak_pose", "weak_betas")}


def _write_rgb(path, rgb):
    cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]))


def build_egopw_release(root, renders, *, nan_frame=(0, 2)):
    """root/<identity>/<seq>/imgs/img_XXXXX.jpg + pseudo_gt.pkl: a list of per-frame dicts with
    the release's keys (image_name, optimized_local_pose (15, 3) metres camera frame, plus
    the other fields readers ignore); the pseudo label of `nan_frame` (sequence, frame) is NaN,
    as some released frames are. Returns root."""
    n = 0
    for s, (identity, seq) in enumerate(RECIPE_EGOPW_SEQUENCES):
        seq_dir = root / identity / seq
        (seq_dir / "imgs").mkdir(parents=True)
        entries = []
        for k in range(RECIPE_EGOPW_FRAMES):
            i = n % len(renders["frame"])
            name = f"img_{k:05d}.jpg"
            _write_rgb(seq_dir / "imgs" / name, renders["frame"][i])
            label = renders["gt_joints"][i].astype(np.float64)
            if (s, k) == tuple(nan_frame):
                label = np.full((15, 3), np.nan)
            entries.append({"image_name": name, "optimized_local_pose": label,
                            "global_pose": np.eye(4), "joints_2d": np.zeros((15, 2)),
                            "depth": np.ones(15)})
            n += 1
        with open(seq_dir / "pseudo_gt.pkl", "wb") as f:
            pickle.dump(entries, f)
    return root


def build_pare_image_outputs(folder, renders):
    """PARE image-mode output for the EgoPW stand-in: one pickle per frame,
    <identity>/<seq>/img_XXXXX.pkl with pred_pose (1, 24, 3, 3) and pred_shape (1, 10) (the
    renders' noisy weak labels). Returns folder."""
    n = 0
    for identity, seq in RECIPE_EGOPW_SEQUENCES:
        (folder / identity / seq).mkdir(parents=True)
        for k in range(RECIPE_EGOPW_FRAMES):
            i = n % len(renders["frame"])
            with open(folder / identity / seq / f"img_{k:05d}.pkl", "wb") as f:
                pickle.dump({"pred_pose": renders["weak_pose"][i][None].astype(np.float32),
                             "pred_shape": renders["weak_betas"][i][None].astype(np.float32),
                             "pred_cam": np.array([[0.9, 0.0, 0.1]], np.float32)}, f)
            n += 1
    return folder


def build_pare_video_outputs(folder, renders):
    """PARE video-mode output for the EgoPW stand-in, one joblib pickle per sequence
    (<seq>.pkl) keyed by track id, as PARE's demo writes it: the wearer's track with `pose`
    (n, 72) axis-angle, `betas` (n, 10), `frame_ids` (n,) and the fields readers ignore; a
    second, shorter track of a passer-by. Returns folder."""
    import joblib  # PARE's writer
    from scipy.spatial.transform import Rotation  # PARE's (n, 72) axis-angle layout

    folder.mkdir(parents=True)
    n = 0
    for identity, seq in RECIPE_EGOPW_SEQUENCES:
        i = (n + np.arange(RECIPE_EGOPW_FRAMES)) % len(renders["frame"])
        axis_angle = Rotation.from_matrix(renders["weak_pose"][i].reshape(-1, 3, 3)).as_rotvec()
        wearer = {"pose": axis_angle.reshape(-1, 72),
                  "betas": renders["weak_betas"][i], "frame_ids": np.arange(RECIPE_EGOPW_FRAMES),
                  "pred_cam": np.tile([0.9, 0.0, 0.1], (len(i), 1)),
                  "bboxes": np.tile([32.0, 32.0, 60.0, 60.0], (len(i), 1))}
        passer_by = {key: value[:2] for key, value in wearer.items()}
        joblib.dump({1: wearer, 2: passer_by}, folder / f"{seq}.pkl")
        n += RECIPE_EGOPW_FRAMES
    return folder


def build_globalegomocap_recipe(root, renders):
    """GlobalEgoMocap as released, one sequence (RECIPE_GLOBALEGOMOCAP_SEQUENCE): imgs/ holds
    the whole recording, the evaluated window [start, end) the renders (cycled), and
    <seq>/<name>.pkl a plain ndarray of end - start poses in a studio world frame (the renders'
    camera-frame joints moved by a rotation about y and a translation, metres). Returns root."""
    from egohmr_jax.data.readers.globalegomocap import RELEASE_SEQUENCES  # the released windows

    seq = RECIPE_GLOBALEGOMOCAP_SEQUENCE
    gt_name, start, end = RELEASE_SEQUENCES[seq]
    imgs = root / seq / "imgs"
    imgs.mkdir(parents=True)
    encoded = [cv2.imencode(".jpg", np.ascontiguousarray(f[..., ::-1]))[1].tobytes()
               for f in renders["frame"]]
    outside = _jpeg(128)
    for i in range(end + 3):  # a few frames after the window, as in the recording
        data = encoded[(i - start) % len(encoded)] if start <= i < end else outside
        (imgs / f"img_{i:06d}.jpg").write_bytes(data)
    angle = 0.7
    world = np.array([[np.cos(angle), 0.0, np.sin(angle)], [0.0, 1.0, 0.0],
                      [-np.sin(angle), 0.0, np.cos(angle)]])
    camera_joints = renders["gt_joints"][np.arange(end - start) % len(encoded)].astype(np.float64)
    labels = camera_joints @ world.T + np.array([1.5, 1.6, -0.4])
    with open(root / seq / gt_name, "wb") as f:
        pickle.dump(labels, f)
    return root


def build_mo2cap2_recipe(root, renders):
    """Mo2Cap2 test set as distributed: <seq>_gt.mat (pose_gt (M, 15, 3) millimetres, camera
    frame; olek_outdoor with more poses than images) and <seq>/frame_<i>.jpg. Returns root."""
    import scipy.io  # only the Mo2Cap2 stand-in writes .mat

    root.mkdir(parents=True, exist_ok=True)
    n = 0
    for seq, (n_images, n_poses) in RECIPE_MO2CAP2_SEQUENCES.items():
        (root / seq).mkdir()
        index = (n + np.arange(n_poses)) % len(renders["frame"])
        for k in range(n_images):
            _write_rgb(root / seq / f"frame_{k + 1}.jpg", renders["frame"][index[k]])
        scipy.io.savemat(root / f"{seq}_gt.mat",
                         {"pose_gt": 1000.0 * renders["gt_joints"][index].astype(np.float64)})
        n += n_images
    return root


def fake_chumpy_modules():
    """Stand-in modules named like chumpy's (chumpy.ch.Ch, chumpy.reordering.Select), whose
    objects pickle the way chumpy's do; installed only while an official-style pickle is
    written."""
    import types  # only the SMPL stand-in needs module objects

    ch_mod = types.ModuleType("chumpy.ch")
    reordering = types.ModuleType("chumpy.reordering")

    class Ch:
        def __init__(self, x):
            self.x = np.asarray(x)

        def __getstate__(self):
            return {"x": self.x, "_dirty_vars": set(), "_depends_on_deps": {}}

        def __setstate__(self, state):
            self.__dict__.update(state)

    class Select:
        def __init__(self, a, idxs, preferred_shape):
            self.a, self.idxs, self.preferred_shape = a, idxs, preferred_shape

        def __getstate__(self):
            return {"a": self.a, "idxs": self.idxs, "preferred_shape": self.preferred_shape}

        def __setstate__(self, state):
            self.__dict__.update(state)

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    Select.__module__, Select.__qualname__ = "chumpy.reordering", "Select"
    ch_mod.Ch, reordering.Select = Ch, Select
    package = types.ModuleType("chumpy")
    package.ch, package.reordering = ch_mod, reordering
    return {"chumpy": package, "chumpy.ch": ch_mod, "chumpy.reordering": reordering}


def write_official_smpl_pickle(path, arrays):
    """An SMPL model pickle laid out as the official SMPL_NEUTRAL.pkl: chumpy arrays for
    v_template / posedirs / weights, shapedirs as a chumpy Select of a flat array, a scipy
    sparse J_regressor, protocol 2, latin1-era extras (bs_style, vert_sym_idxs)."""
    import sys  # the fake chumpy modules are installed for the dump only

    import scipy.sparse  # official files store J_regressor sparse

    modules = fake_chumpy_modules()
    saved = {name: sys.modules.get(name) for name in modules}
    sys.modules.update(modules)
    try:
        Ch, Select = modules["chumpy.ch"].Ch, modules["chumpy.reordering"].Select
        content = {key: np.asarray(value) for key, value in arrays.items()}
        for key in ("v_template", "posedirs", "weights"):
            content[key] = Ch(arrays[key])
        flat = Ch(np.asarray(arrays["shapedirs"]).reshape(-1)[::-1].copy())
        content["shapedirs"] = Select(flat, np.arange(flat.x.size)[::-1],
                                      np.asarray(arrays["shapedirs"]).shape)
        content["J_regressor"] = scipy.sparse.csc_matrix(np.asarray(arrays["J_regressor"]))
        content["bs_style"], content["bs_type"] = "lbs", "lrotmin"
        content["vert_sym_idxs"] = np.arange(len(np.asarray(arrays["v_template"])))
        data = pickle.dumps(content, protocol=2)
    finally:
        for name, module in saved.items():
            if module is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module
    with open(path, "wb") as f:
        f.write(data)
    return path


def torchvision_resnet_state_dict(stage_sizes=(3, 4, 6, 3), width=64, seed=0, num_classes=1000):
    """A random state dict with torchvision's ResNet key names, shapes and dtypes (fc and
    num_batches_tracked included), as `torch.save(model.state_dict())` holds them."""
    rng = np.random.default_rng(seed)
    state = {}

    def conv(name, out_ch, in_ch, k):
        std = np.sqrt(2.0 / (in_ch * k * k))
        state[f"{name}.weight"] = rng.normal(0, std, (out_ch, in_ch, k, k)).astype(np.float32)

    def bn(name, ch, scale=(0.5, 1.5)):
        state[f"{name}.weight"] = rng.uniform(*scale, ch).astype(np.float32)
        state[f"{name}.bias"] = rng.normal(0, 0.1, ch).astype(np.float32)
        state[f"{name}.running_mean"] = rng.normal(0, 0.1, ch).astype(np.float32)
        state[f"{name}.running_var"] = rng.uniform(0.5, 1.5, ch).astype(np.float32)
        state[f"{name}.num_batches_tracked"] = np.asarray(7, dtype=np.int64)

    conv("conv1", width, 3, 7)
    bn("bn1", width)
    in_ch = width
    for stage, blocks in enumerate(stage_sizes):
        inner = width * 2**stage
        for block in range(blocks):
            prefix = f"layer{stage + 1}.{block}"
            conv(f"{prefix}.conv1", inner, in_ch, 1)
            bn(f"{prefix}.bn1", inner)
            conv(f"{prefix}.conv2", inner, inner, 3)
            bn(f"{prefix}.bn2", inner)
            conv(f"{prefix}.conv3", 4 * inner, inner, 1)
            # Damped residual branches keep activations O(1) through the blocks.
            bn(f"{prefix}.bn3", 4 * inner, scale=(0.1, 0.3))
            if block == 0:
                conv(f"{prefix}.downsample.0", 4 * inner, in_ch, 1)
                bn(f"{prefix}.downsample.1", 4 * inner)
            in_ch = 4 * inner
    state["fc.weight"] = rng.normal(0, 0.01, (num_classes, in_ch)).astype(np.float32)
    state["fc.bias"] = np.zeros(num_classes, np.float32)
    return state


#: The README recipe's ImageNet stand-in: a ResNet-50 in everything but depth and width (its
#: train step compiles in about half a ResNet-50's time; the ResNet-50 conversion itself is
#: checked against torch in tests/test_weights.py).
RECIPE_ENCODER = dict(stage_sizes=(1, 1, 1, 1), width=16)


@pytest.fixture(scope="session")
def recipe_stand_ins(tmp_path_factory):
    """The README recipe's inputs, built once per session (read-only; copy before editing):
    {"egopw", "pare", "pare_video", "globalegomocap", "mo2cap2", "smpl", "imagenet", "frames"}
    -> Path (pare: PARE's image-mode output, pare_video: its video mode).

    smpl: an official-layout SMPL_NEUTRAL.pkl of the procedural body; imagenet: a torchvision
    bottleneck-ResNet state dict as .safetensors (what `egohmr convert-weights` reads without
    torch) of RECIPE_ENCODER's depth and width, which the recipe's size overrides name;
    frames: a folder of renders to predict on, 320 x 256 (the EgoPW calibration's aspect)."""
    from safetensors.numpy import save_file  # the ImageNet stand-in's file format

    from egohmr_jax import smpl  # the stand-in SMPL file holds the procedural body

    root = tmp_path_factory.mktemp("recipe")
    renders = make_synthetic_renders(root / "renders")
    frames = root / "frames"
    frames.mkdir()
    for k in range(3):  # footage at a quarter of the EgoPW sensor (1280 x 1024)
        _write_rgb(frames / f"{k:04d}.png", cv2.resize(renders["frame"][k], (320, 256)))
    smpl_path = write_official_smpl_pickle(root / "SMPL_NEUTRAL.pkl",
                                           smpl.io.model_to_arrays(smpl.load_default()))
    imagenet = root / "resnet50-0676ba61.safetensors"
    save_file(torchvision_resnet_state_dict(**RECIPE_ENCODER), str(imagenet))
    return {"egopw": build_egopw_release(root / "EgoPW", renders),
            "pare": build_pare_image_outputs(root / "pare_output", renders),
            "pare_video": build_pare_video_outputs(root / "pare_video", renders),
            "globalegomocap": build_globalegomocap_recipe(root / "GlobalEgoMocap", renders),
            "mo2cap2": build_mo2cap2_recipe(root / "Mo2Cap2" / "TestSet", renders),
            "smpl": smpl_path, "imagenet": imagenet, "frames": frames}


@pytest.fixture(scope="session")
def echp_vicon_expected():
    """What `echp_vicon_tree` holds, for assertions: vicon_envs, train_envs, frames (per env),
    joints_mm(e, k), pixel(split_index, e, k), weak_label(e, k) -> (pose, betas)."""
    return types.SimpleNamespace(
        vicon_envs=ECHP_VICON_ENVS, train_envs=ECHP_TRAIN_ENVS, frames=ECHP_FRAMES_PER_ENV,
        foreign_prefix=ECHP_FOREIGN_PREFIX, joints_mm=echp_fixture_joints_mm,
        pixel=echp_fixture_pixel, weak_label=echp_fixture_weak_label)


@pytest.fixture(scope="session")
def chumpy_stand_ins():
    """chumpy_stand_ins() -> {module name: module}: see fake_chumpy_modules."""
    return fake_chumpy_modules


@pytest.fixture(scope="session")
def torchvision_resnet():
    """torchvision_resnet(stage_sizes=(3, 4, 6, 3), width=64, seed=0, num_classes=1000) -> a random state dict
    with torchvision's ResNet key names (see torchvision_resnet_state_dict)."""
    return torchvision_resnet_state_dict
