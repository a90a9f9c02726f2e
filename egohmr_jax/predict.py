"""Prediction on raw frames: a trained model -> K sampled bodies per frame -> arrays and files.

    predictor = Predictor.from_run("runs/egopw", num_samples=10)   # or bundle.load_predictor
    arrays = predictor.predict(frames)                             # the predictions.npz arrays
    sequences, problems = frames.collect_sequences(["clip.mp4"])
    written = predict_sequence(predictor, sequences[0], "out/", formats=("npz", "amass", "mp4"))

`Predictor.predict` runs frames in batches (one jitted program per batch size, the last batch
padded) and returns per-frame arrays (camera frame, metres): the medoid sample's rotations,
axis-angle, shape and joints, the K samples' joints and their spread. Frame i's sample keys
are fold_in(key(seed), index_i), so a frame's samples do not depend on the batch it ran in.
The network predicts pose, orientation and shape but no translation, so bodies are placed
with their neck at `neck_anchor` (``transl`` is that shift, the SMPL ``transl`` argument);
overlays are drawn through the frame's own fisheye camera (`camera_for`). Joints come from
`body.joints15`, the function evaluation scores. `predict_sequence` streams one input
sequence (`egohmr_jax.frames`) into predictions.npz, an AMASS-layout npz and the per-frame
files of `FORMATS`; docs/outputs.md describes every key.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import export, smpl
from .body import joints15, load_body
from .camera import camera_from_dict, egopw_camera
from .config import override
from .data import make_source, transforms
from .frames import FrameSequence
from .images import IMAGE_EXTENSIONS, list_images
from .nets.egohmr import for_sampling, sample_poses
from .progress import bar
from .runs import restore_for_inference
from .smoothing import OneEuroFilter, OneEuroParams, RotationFilter
from .smpl.skeletons import MO2CAP2_JOINT_NAMES
from .video import VideoWriter

__all__ = [
    "ARRAY_KEYS",
    "DEFAULT_FORMATS",
    "DEFAULT_NECK_IN_CAMERA",
    "FORMATS",
    "NECK_JOINT",
    "Predictor",
    "amass_arrays",
    "camera_for",
    "expand_images",
    "model_camera",
    "neck_anchor",
    "output_stems",
    "parse_formats",
    "predict_sequence",
]

#: Fallback position (metres, camera frame) of the neck joint for a head-mounted,
#: downward-looking fisheye, used to place predicted bodies when the run's data gives no
#: ground truth to measure it from (see `neck_anchor`): the mean over the training split of
#: the synthetic cap-brim rig (`egohmr synth --config synthetic_tiny`, generator 2.0: -0.003,
#: -0.238, 0.193 m, spread 2-4 cm per axis).
DEFAULT_NECK_IN_CAMERA = (0.0, -0.24, 0.19)
#: Mo2Cap2 index of the neck, the joint bodies are placed by.
NECK_JOINT = 0


def neck_anchor(cfg, max_records: int = 64) -> np.ndarray:
    """Mean camera-frame neck position of the run's ground truth, (3,) metres.

    The network predicts pose and orientation but no translation; this is where overlays
    put the neck. Synthetic sets are read from their labels.npz; other datasets from the
    first ``max_records`` test frames with ground truth; else `DEFAULT_NECK_IN_CAMERA`.
    """
    data = cfg.data
    if data.dataset == "synthetic" and data.root:
        for split in (data.train_split, data.test_split):
            labels = Path(data.root) / split / "labels.npz"
            if labels.is_file():
                with np.load(labels) as arrays:
                    if "gt_joints" in arrays and len(arrays["gt_joints"]):
                        return arrays["gt_joints"][:, NECK_JOINT].astype(np.float64).mean(axis=0)
    if data.root:
        try:
            source = make_source(data, "test")
            necks = []
            for index in range(min(len(source), max_records)):
                record = source[index]
                if bool(record.get("has_gt", False)):
                    necks.append(np.asarray(record["gt_joints"], np.float64)[NECK_JOINT])
            if necks:
                return np.mean(necks, axis=0)
        except (OSError, ValueError, KeyError):
            pass  # no readable ground truth: fall back to the typical rig
    return np.asarray(DEFAULT_NECK_IN_CAMERA, np.float64)


def _fit_camera_to_frame(camera, width: int, height: int):
    """The camera for a frame of another resolution (same lens): rescale, or crop a centre square."""
    if (camera.width, camera.height) == (width, height):
        return camera
    if camera.width * height == camera.height * width:
        return camera.resize(width / camera.width)
    if width == height:  # a central square crop of a wider frame, as the transforms make
        side = min(camera.width, camera.height)
        left, top = (camera.width - side) / 2, (camera.height - side) / 2
        return camera.crop(left, top, side, side).resize(width / side)
    raise ValueError(f"camera is {camera.width}x{camera.height} but the frame is {width}x{height}; "
                     f"pass the frame's own calibration with --camera")


def model_camera(cfg, camera_file: str | os.PathLike | None = None):
    """The fisheye camera a run's frames come from, at its own size: ``camera_file`` (EgoPW
    calibration JSON or an egohmr camera dict), else the config's data.calibration, else a
    synthetic set's meta.json, else the real EgoPW rig's calibration (package data)."""
    path = camera_file or getattr(cfg.data, "calibration", None)
    if path:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: camera calibration not found") from None
        except ValueError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc})") from None
        return camera_from_dict(data, source=str(path))
    if cfg.data.dataset == "synthetic" and cfg.data.root:
        meta = Path(cfg.data.root) / "meta.json"
        if meta.is_file():
            data = json.loads(meta.read_text())
            if "camera" in data:
                return camera_from_dict(data["camera"], source=f"{meta}: camera")
    return egopw_camera()


def camera_for(cfg, frame_shape: Sequence[int], camera_file: str | os.PathLike | None = None):
    """The fisheye camera of a frame (`model_camera`), fitted to the frame's size."""
    height, width = int(frame_shape[0]), int(frame_shape[1])
    return _fit_camera_to_frame(model_camera(cfg, camera_file), width, height)


def expand_images(items: Sequence[str | os.PathLike]) -> list[Path]:
    """Image files as given, folders replaced by their images in natural order (img_2 before
    img_10); a missing path or a folder without images is an error naming it."""
    paths: list[Path] = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            found = list_images(path)
            if not found:
                raise FileNotFoundError(f"{path}: no images ({', '.join(IMAGE_EXTENSIONS)}) in this folder")
            paths.extend(found)
        elif path.is_file():
            paths.append(path)
        else:
            raise FileNotFoundError(f"{path}: no such image file or folder")
    return paths


def output_stems(images: Sequence[Path]) -> list[str]:
    """The output file stem of each image: its own stem, or index-prefixed when stems repeat
    (frames of several folders)."""
    if len({p.stem for p in images}) == len(images):
        return [p.stem for p in images]
    return [f"{index:06d}_{p.stem}" for index, p in enumerate(images)]


#: Output formats of `predict_sequence` (see docs/outputs.md): per sequence predictions.npz,
#: the AMASS-layout npz and the overlay video; per frame meshes, joints JSON and overlay PNGs.
FORMATS = ("npz", "amass", "mp4", "png", "obj", "ply", "glb", "json")
DEFAULT_FORMATS = ("npz", "amass", "mp4")
#: The per-frame arrays of `Predictor.predict` (also keys of predictions.npz).
ARRAY_KEYS = ("rotmat", "axis_angle", "betas", "transl", "joints", "sample_joints",
              "joint_spread", "best_sample")
_MESH_FORMATS = export.MESH_SUFFIXES
_PICTURE_FORMATS = ("mp4", "png")


def parse_formats(text: str | Sequence[str]) -> tuple[str, ...]:
    """"npz,amass,mp4" -> ("npz", "amass", "mp4"); an unknown name is an error listing FORMATS."""
    items = text.split(",") if isinstance(text, str) else list(text)
    names = tuple(dict.fromkeys(item.strip().lower() for item in items if item.strip()))
    unknown = [n for n in names if n not in FORMATS]
    if unknown or not names:
        raise ValueError(f"--formats: unknown {', '.join(unknown) or '(empty)'}; choose from {','.join(FORMATS)}")
    return names


class Predictor:
    """Runs a trained model on raw frames.

    ``num_samples`` K poses are sampled per frame (keys: fold_in(key(seed), frame_index)).
    The frame's body is the medoid sample (the one whose joints lie closest to the per-joint
    mean of the K samples): a real sample rather than an average of rotations. Bodies are
    placed with their neck at `neck_anchor` (the network predicts no translation).
    ``camera``: the lens the model was trained with (a bundle carries it), else `camera_for`
    finds it from the config.
    """

    def __init__(self, cfg, model, variables, *, num_samples: int = 1, seed: int = 0,
                 body=None, anchor: Any = None, camera=None):
        if num_samples < 1:
            raise ValueError(f"num_samples must be at least 1, got {num_samples}")
        self.cfg = cfg
        self.num_samples = int(num_samples)
        self.seed = int(seed)
        self.body = load_body(cfg.body) if body is None else body
        self.anchor = neck_anchor(cfg) if anchor is None else np.asarray(anchor, np.float64)
        self.camera = camera
        self.faces = np.asarray(self.body.faces)
        feet = cfg.eval.feet
        body_model, k = self.body, self.num_samples
        if variables is not None:  # (None: a Predictor used for its body and camera only)
            # The serving form: one frame 1.2x faster on a CPU (docs/benchmarks.md, "Predict latency").
            model, variables = for_sampling(model, variables)
        anchor32 = jnp.asarray(self.anchor, jnp.float32)

        def infer(variables, images, zooms, keys):
            def one(image, zoom, key):
                out = sample_poses(model, variables, image[None], zoom[None], key, k)
                rotmat, betas = out.rotmat[:, 0], out.betas[:, 0]        # (K, 24, 3, 3), (K, B)
                joints = joints15(body_model, rotmat, betas, feet=feet)   # (K, 15, 3)
                shift = anchor32 - joints[:, NECK_JOINT]
                joints = joints + shift[:, None]
                mean = joints.mean(axis=0)
                best = jnp.argmin(jnp.linalg.norm(joints - mean, axis=-1).mean(axis=-1))
                spread = jnp.sqrt(jnp.mean(jnp.sum((joints - mean) ** 2, axis=-1), axis=0))
                return {"rotmat": rotmat[best], "betas": betas[best], "transl": shift[best],
                        "joints": joints[best], "sample_joints": joints, "joint_spread": spread,
                        "best_sample": best}
            return jax.vmap(one)(images, zooms, keys)

        def meshes(rotmat, betas):
            vertices = smpl.forward(body_model, betas, rotmat[:, 1:], rotmat[:, 0]).vertices
            shift = anchor32 - joints15(body_model, rotmat, betas, feet=feet)[:, NECK_JOINT]
            return vertices + shift[:, None], shift

        self._infer = jax.jit(infer)
        self._meshes = jax.jit(meshes)
        self._variables = variables
        self._key = jax.random.key(self.seed)

    @classmethod
    def from_run(cls, workdir: str | os.PathLike, *, overrides: Sequence[str] = (),
                 step: int | None = None, **kwargs) -> Predictor:
        """The predictor of a run's newest readable checkpoint (or ``step``). ``overrides``
        (``a.b=value``) change the run's config for prediction only, e.g. body.smpl_path;
        ``kwargs`` go to `Predictor` (num_samples, seed, ...)."""
        cfg, model, variables = restore_for_inference(workdir, step)
        if overrides:
            cfg = override(cfg, overrides, check=False)
        return cls(cfg, model, variables, **kwargs)

    def camera_for(self, frame_shape: Sequence[int], camera_file: str | os.PathLike | None = None):
        """The fisheye camera of a frame of ``frame_shape``: ``camera_file``, else the
        predictor's own camera, else the config's (`camera_for`), fitted to the frame."""
        if camera_file is None and self.camera is not None:
            return _fit_camera_to_frame(self.camera, int(frame_shape[1]), int(frame_shape[0]))
        return camera_for(self.cfg, frame_shape, camera_file)

    # -------------------------------------------------------------------- arrays

    def _preprocess(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        data = self.cfg.data
        return transforms.preprocess_frame(frame, image_size=data.image_size, zoom_size=data.zoom_size,
                                           zoom_fraction=data.zoom_fraction, normalize=data.normalize)

    def _run_batch(self, frames: Sequence[np.ndarray], indices: Sequence[int], size: int) -> dict[str, np.ndarray]:
        """One padded batch of ``size`` through the network; arrays of len(frames) rows."""
        pairs = [self._preprocess(f) for f in frames]
        pairs += [pairs[-1]] * (size - len(pairs))   # one compiled shape per batch size
        images = np.stack([p[0] for p in pairs])
        zooms = np.stack([p[1] for p in pairs])
        padded = list(indices) + [indices[-1]] * (size - len(indices))
        keys = jax.vmap(lambda i: jax.random.fold_in(self._key, i))(jnp.asarray(padded, jnp.uint32))
        out = jax.device_get(self._infer(self._variables, images, zooms, keys))
        return {name: np.array(value[: len(frames)]) for name, value in out.items()}  # writable copies

    def meshes(self, rotmat, betas) -> tuple[np.ndarray, np.ndarray]:
        """Vertices (N, V, 3) placed at the neck anchor and the shift applied (N, 3), metres,
        for rotations (N, 24, 3, 3) and shapes (N, 10)."""
        vertices, shift = jax.device_get(self._meshes(jnp.asarray(rotmat, jnp.float32),
                                                      jnp.asarray(betas, jnp.float32)))
        return np.asarray(vertices), np.asarray(shift)

    def stream(self, frames: Iterable[tuple[int, np.ndarray]], *, batch_size: int = 8,
               times: Callable[[int], float] | None = None, smooth: OneEuroParams | None = None,
               with_vertices: bool = False) -> Iterator[tuple[int, np.ndarray, dict[str, Any]]]:
        """(index, frame, arrays of that frame) for (index, RGB frame) pairs, ``batch_size``
        frames per network call. ``smooth``: one-euro filter the joints and the rotations and
        shapes (in that order of frames; ``times(index)`` gives seconds, default index / 30)
        and recompute transl (and vertices) from the smoothed body. ``with_vertices`` adds
        the mesh "vertices" (V, 3)."""
        if batch_size < 1:
            raise ValueError(f"batch size must be at least 1, got {batch_size}")
        filters = None
        if smooth is not None:
            filters = (OneEuroFilter(smooth), RotationFilter(smooth), OneEuroFilter(smooth))
        seconds = times or (lambda index: index / 30.0)
        pending: list[tuple[int, np.ndarray]] = []

        def flush():
            out = self._run_batch([f for _, f in pending], [i for i, _ in pending], batch_size)
            if filters is not None:
                for row, (index, _) in enumerate(pending):
                    t = seconds(index)
                    out["joints"][row] = filters[0](out["joints"][row], t)
                    out["rotmat"][row] = filters[1](out["rotmat"][row], t)
                    out["betas"][row] = filters[2](out["betas"][row], t)
            if filters is not None or with_vertices:
                vertices, out["transl"] = self.meshes(out["rotmat"], out["betas"])
                if with_vertices:
                    out["vertices"] = vertices
            out["axis_angle"] = np.asarray(smpl.rotations.matrix_to_axis_angle(out["rotmat"]))
            for row, (index, frame) in enumerate(pending):
                yield index, frame, {name: value[row] for name, value in out.items()}
            pending.clear()

        for index, frame in frames:
            pending.append((int(index), frame))
            if len(pending) == batch_size:
                yield from flush()
        if pending:
            yield from flush()

    def predict(self, frames, *, frame_indices: Sequence[int] | None = None, batch_size: int = 8,
                smooth: OneEuroParams | None = None) -> dict[str, np.ndarray]:
        """RGB uint8 frames (N, H, W, 3), a list of them, or one (H, W, 3) -> the arrays of
        predictions.npz (`ARRAY_KEYS`): rotmat (N, 24, 3, 3), axis_angle (N, 24, 3), betas
        (N, 10), transl (N, 3), joints (N, 15, 3), sample_joints (N, K, 15, 3), joint_spread
        (N, 15), best_sample (N,). ``frame_indices`` (default 0..N-1) pick the sample keys."""
        if isinstance(frames, np.ndarray) and frames.ndim == 3:
            frames = frames[None]
        frames = list(frames)
        if not frames:
            raise ValueError("predict: no frames given")
        indices = list(range(len(frames))) if frame_indices is None else [int(i) for i in frame_indices]
        if len(indices) != len(frames):
            raise ValueError(f"predict: {len(indices)} frame indices for {len(frames)} frames")
        rows = [arrays for _, _, arrays in self.stream(zip(indices, frames), batch_size=batch_size,
                                                        smooth=smooth)]
        return {name: np.stack([row[name] for row in rows]) for name in ARRAY_KEYS}

    # -------------------------------------------------------------------- files

    def export(self, out_dir: str | os.PathLike, stem: str, frame: np.ndarray, *, camera,
               gt_joints: Any = None, frame_index: int = 0) -> dict[str, Path]:
        """Predict one frame and write its mesh, joints JSON and overlays (see
        `export.export_prediction`)."""
        _, _, arrays = next(self.stream([(frame_index, frame)], batch_size=1, with_vertices=True))
        extra = {
            "sample_index": int(arrays["best_sample"]),
            "global_orient": arrays["rotmat"][0],
            "body_pose": arrays["rotmat"][1:],
            "betas": arrays["betas"],
            "neck_anchor": np.asarray(self.anchor),
        }
        return export.export_prediction(
            out_dir, stem, frame=frame, camera=camera, vertices=arrays["vertices"], faces=self.faces,
            joints=arrays["joints"], sample_joints=arrays["sample_joints"] if self.num_samples > 1 else None,
            gt_joints=gt_joints, extra=extra)


def amass_arrays(arrays: dict[str, np.ndarray], fps: float, gender: str = "neutral") -> dict[str, np.ndarray]:
    """The AMASS layout of a sequence's arrays: poses (N, 72) axis-angle [global orient |
    23 body joints], betas (10,) (the frames' mean: AMASS keeps one shape per sequence), trans
    (N, 3) metres, gender, mocap_framerate. Camera frame (x right, y down, z forward)."""
    axis_angle = np.asarray(arrays["axis_angle"], np.float64)
    return {
        "poses": axis_angle.reshape(len(axis_angle), -1),
        "betas": np.asarray(arrays["betas"], np.float64).mean(axis=0),
        "trans": np.asarray(arrays["transl"], np.float64),
        "gender": np.asarray(gender),
        "mocap_framerate": np.asarray(float(fps), np.float64),
    }


def _picture(predictor: Predictor, frame: np.ndarray, camera, arrays: dict[str, Any],
             side_axes: tuple[Any, Any] | None) -> np.ndarray:
    samples = arrays["sample_joints"] if predictor.num_samples > 1 else None
    return export.render_panel(frame, camera, arrays["vertices"], predictor.faces, arrays["joints"],
                               samples=samples, side_axes=side_axes)


def predict_sequence(predictor: Predictor, sequence: FrameSequence, out_dir: str | os.PathLike, *,
                     formats: Sequence[str] = DEFAULT_FORMATS, batch_size: int = 8,
                     smooth: OneEuroParams | None = None, camera_file: str | os.PathLike | None = None,
                     frame_filter: Callable[[np.ndarray], np.ndarray] | None = None,
                     progress: bool = True) -> dict[str, Any]:
    """Predict every frame of ``sequence`` and write ``formats`` into out_dir/<sequence name>/.

    Returns {"frames": count, "skipped": [(name, reason)], "paths": {format: path or folder}}.
    ``frame_filter`` (e.g. a `remap.FrameRemap.apply`) turns each decoded frame into the
    frame the model sees (and that overlays are drawn on). A sequence without any decodable
    frame is an error naming it.
    """
    formats = parse_formats(formats)
    folder = Path(out_dir) / sequence.name
    folder.mkdir(parents=True, exist_ok=True)
    fps = sequence.fps or 0.0
    rate = fps or 30.0  # image folders: assume 30 frames/s for smoothing and the video
    want_vertices = any(f in formats for f in (*_MESH_FORMATS, *_PICTURE_FORMATS))
    names: dict[int, str] = {}
    times: dict[int, float] = {}

    def decoded():
        for frame in sequence.frames():
            names[frame.index] = frame.name
            times[frame.index] = frame.time if frame.time is not None else float("nan")
            rgb = frame.rgb if frame_filter is None else frame_filter(frame.rgb)
            yield frame.index, rgb

    rows: list[dict[str, Any]] = []
    indices: list[int] = []
    paths: dict[str, Path] = {}
    video = None
    camera = None
    side_axes = None
    total = sequence.expected_frames()
    try:
        stream = predictor.stream(decoded(), batch_size=batch_size, smooth=smooth,
                                  times=lambda i: i / rate, with_vertices=want_vertices)
        for index, frame, arrays in bar(stream, total=total, desc=sequence.name, unit="frame",
                                        disable=not progress):
            name = names[index]
            if want_vertices and (camera is None or (camera.height, camera.width) != frame.shape[:2]):
                camera = predictor.camera_for(frame.shape, camera_file)  # images may differ in size
            for kind in _MESH_FORMATS:
                if kind in formats:
                    target = folder / "meshes" / f"{name}.{kind}"
                    export.save_mesh(target, arrays["vertices"], predictor.faces)
                    paths[kind] = target.parent
            if "json" in formats:
                record = export.joints_record(
                    arrays["joints"], MO2CAP2_JOINT_NAMES,
                    sample_joints=arrays["sample_joints"] if predictor.num_samples > 1 else None,
                    extra={"frame": name, "sample_index": int(arrays["best_sample"])})
                paths["json"] = export.save_joints_json(folder / "joints" / f"{name}.json", record).parent
            if "png" in formats or "mp4" in formats:
                if side_axes is None:  # one side-view direction for the whole sequence: no flicker
                    side_axes = export.side_view_axes(arrays["vertices"])
                picture = _picture(predictor, frame, camera, arrays, side_axes)
                if "png" in formats:
                    paths["png"] = export.write_png(folder / "overlays" / f"{name}.png", picture).parent
                if "mp4" in formats:
                    if video is None:
                        video = VideoWriter(folder / "overlay.mp4", fps=min(rate / sequence.every, 240.0))
                    video.write(picture)
                    paths["mp4"] = video.path
            arrays.pop("vertices", None)
            rows.append(arrays)
            indices.append(index)
    finally:
        if video is not None:
            video.close()
    if not rows:
        reasons = "; ".join(f"{n}: {r}" for n, r in sequence.skipped[:3])
        raise ValueError(f"{sequence.source}: no frame could be read" + (f" ({reasons})" if reasons else ""))
    stacked = {name: np.stack([row[name] for row in rows]) for name in ARRAY_KEYS}
    if "npz" in formats:
        paths["npz"] = folder / "predictions.npz"
        np.savez(paths["npz"], **stacked,
                 frame_names=np.asarray([names[i] for i in indices]),
                 frame_indices=np.asarray(indices, np.int64),
                 timestamps=np.asarray([times[i] for i in indices], np.float64),
                 joint_names=np.asarray(MO2CAP2_JOINT_NAMES), neck_anchor=np.asarray(predictor.anchor),
                 fps=np.asarray(fps / sequence.every if fps else 0.0), num_samples=np.asarray(predictor.num_samples),
                 smoothed=np.asarray(smooth is not None), source=np.asarray(str(sequence.source)))
    if "amass" in formats:
        paths["amass"] = folder / "amass.npz"
        gender = predictor.cfg.body.gender if predictor.cfg.body.smpl_path else "neutral"
        np.savez(paths["amass"], **amass_arrays(stacked, rate / sequence.every, gender))
    return {"frames": len(rows), "skipped": list(sequence.skipped), "paths": paths}
