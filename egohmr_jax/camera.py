"""Fisheye camera models: Scaramuzza/OCamCalib (EgoPW calibration JSON) and equidistant.

Camera frame (both models, the OpenCV and EgoPW convention): x right, y down, z forward
(along the optical axis), metres. Pixels are (u, v) = (column, row), origin at the centre of
the top-left pixel.

Every projection function takes an ``xp`` namespace (numpy or jax.numpy). With ``xp=None``
the namespace follows the input: a jax array (or tracer) uses jax.numpy, anything else numpy.
The jnp path is jittable: camera parameters are plain Python floats, static under jit.

    cam = OcamCamera.from_json("fisheye.calibration.json")
    cam = load_camera("my_lens.json")   # any of the three JSON kinds (see camera_from_dict)
    uv = cam.project(points)          # (..., 3) metres -> (..., 2) pixels
    rays = cam.unproject(uv)          # (..., 2) pixels -> (..., 3) unit rays
    d = camera_to_dict(cam); cam2 = camera_from_dict(d)

The two models and their (de)serialisation are kept in one file: they share the namespace,
polynomial and validation helpers, and a third model would add one class here.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import json
import math
import os
from typing import Any, Sequence

import numpy as np

__all__ = [
    "CameraError",
    "OcamCamera",
    "EquidistantCamera",
    "CAMERA_MODELS",
    "ROUND_TRIP_TOLERANCE_PX",
    "camera_from_dict",
    "camera_to_dict",
    "default_egocentric_ocam",
    "egopw_camera",
    "load_camera",
]

#: The ``model`` values a camera JSON may carry (a file without one is OCamCalib).
CAMERA_MODELS = ("ocam", "equidistant", "cv2.fisheye")

#: Largest pixel -> ray -> pixel error (inside the image circle) of an OCamCalib file whose
#: polynomialW2C and polynomialC2W are accepted as inverses; the real calibrations shipped by
#: the EgoPW / GlobalEgoMocap authors stay below 0.01 px, a mismatched pair is off by tens.
ROUND_TRIP_TOLERANCE_PX = 1.0


class CameraError(ValueError):
    """A camera description (file or dict) is malformed; the message names source and field."""


def _namespace(x, xp):
    if xp is not None:
        return xp
    if "jax" in type(x).__module__:
        import jax.numpy as jnp

        return jnp
    return np


def _horner(xp, coeffs: Sequence[float], x):
    """sum_i coeffs[i] * x**i (coefficients lowest degree first)."""
    acc = xp.zeros_like(x) + coeffs[-1]
    for c in reversed(coeffs[:-1]):
        acc = acc * x + c
    return acc


def _safe_norm_xy(xp, x, y, eps):
    """|(x, y)| and a denominator that is never zero (gradients stay finite on the axis)."""
    sq = x * x + y * y
    positive = sq > eps * eps
    norm = xp.sqrt(xp.where(positive, sq, 1.0))
    return xp.where(positive, norm, 0.0), xp.where(positive, norm, 1.0), positive


def _check_points(points, last: int, what: str):
    shape = getattr(points, "shape", None)
    if shape is None or len(shape) < 1 or shape[-1] != last:
        raise ValueError(f"{what}: expected an array of shape (..., {last}), got shape {shape}")


# --------------------------------------------------------------------------------------------
# Scaramuzza / OCamCalib
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class OcamCamera:
    """Scaramuzza omnidirectional model, as stored in the EgoPW calibration JSON.

    Attributes:
      width, height: image size in pixels.
      cx, cy: distortion centre in pixels (u, v).
      poly_c2w: camera-to-world polynomial f(rho), lowest degree first, pixels. A pixel at
        radius rho from the centre sees the ray [x, y, -f(rho)] (f is negative near the centre,
        the OCamCalib sign convention).
      poly_w2c: world-to-camera polynomial rho(theta), lowest degree first, where
        theta = atan(-z / |xy|) in radians is the ray's angle from the image plane
        (-pi/2 on the optical axis).
      affine: (c, d, e): sensor-to-pixel affine [[c, d], [e, 1]]; (1, 0, 0) is none.
      image_circle_radius: radius of the valid image circle in pixels.
    """

    width: int
    height: int
    cx: float
    cy: float
    poly_c2w: tuple[float, ...]
    poly_w2c: tuple[float, ...]
    affine: tuple[float, float, float] = (1.0, 0.0, 0.0)
    image_circle_radius: float = 0.0

    model = "ocam"

    # ---- projection ----
    def project(self, points, xp=None):
        """Camera-frame points (..., 3) in metres -> pixels (..., 2) (u, v).

        Valid over the whole sphere except the exact backward axis; points on the optical
        axis map to the centre.
        """
        _check_points(points, 3, "OcamCamera.project")
        xp = _namespace(points, xp)
        x, y, z = points[..., 0], points[..., 1], points[..., 2]
        norm, denom, off_axis = _safe_norm_xy(xp, x, y, 1e-12)
        theta = xp.arctan2(-z, norm)
        rho = _horner(xp, self.poly_w2c, theta)
        xs = xp.where(off_axis, x / denom * rho, 0.0)
        ys = xp.where(off_axis, y / denom * rho, 0.0)
        c, d, e = self.affine
        u = c * xs + d * ys + self.cx
        v = e * xs + ys + self.cy
        return xp.stack([u, v], axis=-1)

    def unproject(self, pixels, xp=None):
        """Pixels (..., 2) -> unit rays (..., 3) in the camera frame."""
        _check_points(pixels, 2, "OcamCamera.unproject")
        xp = _namespace(pixels, xp)
        c, d, e = self.affine
        du = pixels[..., 0] - self.cx
        dv = pixels[..., 1] - self.cy
        det = c - d * e
        xs = (du - d * dv) / det
        ys = (-e * du + c * dv) / det
        rho = xp.sqrt(xs * xs + ys * ys)
        z = -_horner(xp, self.poly_c2w, rho)
        ray = xp.stack([xs, ys, z], axis=-1)
        return ray / xp.linalg.norm(ray, axis=-1, keepdims=True)

    # ---- field of view ----
    @property
    def max_angle(self) -> float:
        """Largest angle from the optical axis (radians) inside the image circle."""
        r = float(self.image_circle_radius)
        ray = self.unproject(np.array([self.cx + r, self.cy]))
        return float(np.arccos(np.clip(ray[2], -1.0, 1.0)))

    def in_image_circle(self, pixels, xp=None):
        """Boolean mask (...) of pixels inside the image circle and the image bounds."""
        xp = _namespace(pixels, xp)
        du = pixels[..., 0] - self.cx
        dv = pixels[..., 1] - self.cy
        inside = du * du + dv * dv <= self.image_circle_radius**2
        return inside & _in_bounds(xp, pixels, self.width, self.height)

    def round_trip_error(self) -> tuple[float, float]:
        """How far polynomialW2C is from inverting polynomialC2W: (degrees, pixels).

        Pixels on 400 radii x 16 directions inside the image circle go pixel -> ray (C2W) ->
        pixel (W2C) -> ray; returns the largest angle between the two rays and the largest
        pixel distance.
        """
        rho = np.linspace(0.0, self.image_circle_radius, 401)[1:]
        phi = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
        pixels = np.stack(
            [self.cx + rho[:, None] * np.cos(phi), self.cy + rho[:, None] * np.sin(phi)], axis=-1
        ).reshape(-1, 2)
        pixels = pixels[self.in_image_circle(pixels)]
        if not len(pixels):
            return 0.0, 0.0
        rays = self.unproject(pixels)
        back = self.project(rays)
        again = self.unproject(back)
        cos = np.clip(np.sum(rays * again, axis=-1), -1.0, 1.0)
        return float(np.degrees(np.arccos(cos)).max()), float(np.linalg.norm(back - pixels, axis=-1).max())

    # ---- image-space edits ----
    def crop(self, left: float, top: float, width: int, height: int) -> "OcamCamera":
        """The same lens seen through a crop whose top-left corner is pixel (left, top)."""
        return dataclasses.replace(
            self, width=int(width), height=int(height), cx=self.cx - left, cy=self.cy - top
        )

    def resize(self, scale: float) -> "OcamCamera":
        """The same lens after resizing the image by ``scale`` (pixel-centre convention)."""
        s = float(scale)
        # Pixel centres map as u' = s (u + 0.5) - 0.5; rho scales by s, so rho(theta) scales by
        # s and f_new(s rho) = s f_old(rho), i.e. a_i -> a_i s^(1 - i).
        return dataclasses.replace(
            self,
            width=int(round(self.width * s)),
            height=int(round(self.height * s)),
            cx=s * (self.cx + 0.5) - 0.5,
            cy=s * (self.cy + 0.5) - 0.5,
            poly_w2c=tuple(a * s for a in self.poly_w2c),
            poly_c2w=tuple(a * s ** (1 - i) for i, a in enumerate(self.poly_c2w)),
            image_circle_radius=self.image_circle_radius * s,
        )

    # ---- I/O ----
    def to_egopw_dict(self) -> dict[str, Any]:
        """The EgoPW calibration JSON layout."""
        return {
            "name": "fisheye",
            "size": [int(self.width), int(self.height)],
            "intrinsic": [[1.0, 0.0, float(self.cx)], [0.0, 1.0, float(self.cy)], [0.0, 0.0, 1.0]],
            "image_center": [float(self.cx), float(self.cy)],
            "imageCircleRadius": float(self.image_circle_radius),
            "polynomialC2W": [float(a) for a in self.poly_c2w],
            "polynomialW2C": [float(a) for a in self.poly_w2c],
            "affine": [float(a) for a in self.affine],
        }

    @classmethod
    def from_egopw_dict(cls, data: Any, source: str = "<dict>") -> "OcamCamera":
        """Parse the EgoPW calibration layout; ``source`` names the file in errors.

        Required: size [w, h], polynomialC2W, polynomialW2C, and the centre, from
        ``intrinsic`` (cx = K[0][2], cy = K[1][2]) or ``image_center`` [cx, cy].
        Optional: affine [c, d, e] (default no affine), imageCircleRadius (default: the
        largest circle inside the image).
        """
        if not isinstance(data, dict):
            raise CameraError(f"{source}: expected a JSON object, got {type(data).__name__}")
        width, height = _int_pair(data, "size", source)
        pol = _float_list(data, "polynomialC2W", source, min_len=2)
        inv = _float_list(data, "polynomialW2C", source, min_len=2)
        if "intrinsic" in data:
            k = data["intrinsic"]
            try:
                cx, cy = float(k[0][2]), float(k[1][2])
            except (TypeError, IndexError, KeyError, ValueError):
                raise CameraError(
                    f"{source}: field 'intrinsic': expected a 3x3 matrix with cx at [0][2] and"
                    f" cy at [1][2], got {k!r}"
                ) from None
            field = "intrinsic"
        elif "image_center" in data:
            cx, cy = _float_list(data, "image_center", source, exact_len=2)
            field = "image_center"
        else:
            raise CameraError(
                f"{source}: missing field 'intrinsic' (or 'image_center'): the distortion centre"
            )
        if not (math.isfinite(cx) and math.isfinite(cy) and 0 <= cx < width and 0 <= cy < height):
            raise CameraError(
                f"{source}: field '{field}': centre ({cx}, {cy}) is outside the {width}x{height}"
                " image"
            )
        affine = (1.0, 0.0, 0.0)
        if "affine" in data:
            affine = tuple(_float_list(data, "affine", source, exact_len=3))
            if abs(affine[0] - affine[1] * affine[2]) < 1e-9:
                raise CameraError(f"{source}: field 'affine': singular matrix {affine}")
        if "imageCircleRadius" in data:
            radius = _float_scalar(data, "imageCircleRadius", source)
            if radius <= 0:
                raise CameraError(
                    f"{source}: field 'imageCircleRadius': must be positive, got {radius}"
                )
        else:
            radius = float(min(cx, cy, width - 1 - cx, height - 1 - cy))
        if pol[0] >= 0:
            raise CameraError(
                f"{source}: field 'polynomialC2W': the constant term must be negative (OCamCalib"
                f" convention: the optical axis is [0, 0, -f(0)]), got {pol[0]}"
            )
        camera = cls(
            width=width,
            height=height,
            cx=cx,
            cy=cy,
            poly_c2w=tuple(pol),
            poly_w2c=tuple(inv),
            affine=affine,  # type: ignore[arg-type]
            image_circle_radius=radius,
        )
        degrees, pixels = camera.round_trip_error()
        if not pixels <= ROUND_TRIP_TOLERANCE_PX:
            raise CameraError(
                f"{source}: fields 'polynomialW2C' and 'polynomialC2W' do not invert each other:"
                f" pixel -> ray -> pixel is off by up to {pixels:.1f} px ({degrees:.1f} deg) inside"
                f" the image circle (tolerance {ROUND_TRIP_TOLERANCE_PX} px); refit polynomialW2C"
                " from polynomialC2W or use the calibration's matching pair"
            )
        return camera

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> "OcamCamera":
        """Read an EgoPW calibration JSON file (fields as in :meth:`from_egopw_dict`)."""
        path = os.fspath(path)
        return cls.from_egopw_dict(_read_calibration_json(path), source=path)

    def to_json(self, path: str | os.PathLike) -> None:
        with open(path, "w", encoding="utf-8") as f:
            json.dump(self.to_egopw_dict(), f, indent=2)

    # ---- construction from a lens law ----
    @classmethod
    def fit(
        cls,
        width: int,
        height: int,
        cx: float,
        cy: float,
        rho_of_angle,
        max_angle: float,
        image_circle_radius: float | None = None,
        degree_w2c: int = 12,
        degree_c2w: int = 6,
    ) -> "OcamCamera":
        """Fit both OCamCalib polynomials to a radial lens law, as OCamCalib itself does.

        Args:
          rho_of_angle: callable, angle from the optical axis (radians, array) -> image radius
            (pixels), increasing on [0, max_angle].
          max_angle: half field of view in radians (may exceed pi/2).
          image_circle_radius: defaults to rho_of_angle(max_angle).
        """
        alpha = np.linspace(0.0, max_angle * 1.04, 4000)
        rho = rho_of_angle(alpha)
        if np.any(np.diff(rho) <= 0):
            raise ValueError("OcamCamera.fit: rho_of_angle must increase over the field of view")
        theta = alpha - np.pi / 2
        inv = np.polynomial.polynomial.polyfit(theta, rho, degree_w2c)
        # f(rho) = -rho / tan(alpha) is even around 0; fit in rho with a zero linear term, as
        # OCamCalib constrains it, so the centre stays smooth.
        f = np.empty_like(rho)
        small = alpha < 1e-6
        slope0 = (rho[1] - rho[0]) / (alpha[1] - alpha[0])
        f[small] = -slope0
        f[~small] = -rho[~small] * np.cos(alpha[~small]) / np.sin(alpha[~small])
        powers = [0] + list(range(2, degree_c2w + 1))
        scale = float(rho.max())  # conditioning: fit in rho / scale, then undo
        design = np.stack([(rho / scale) ** p for p in powers], axis=1)
        sol, *_ = np.linalg.lstsq(design, f, rcond=None)
        pol = np.zeros(degree_c2w + 1)
        pol[powers] = sol / scale ** np.asarray(powers, dtype=np.float64)
        radius = float(rho_of_angle(np.array(max_angle))) if image_circle_radius is None else image_circle_radius
        return cls(
            width=int(width),
            height=int(height),
            cx=float(cx),
            cy=float(cy),
            poly_c2w=tuple(float(a) for a in pol),
            poly_w2c=tuple(float(a) for a in inv),
            image_circle_radius=radius,
        )


def default_egocentric_ocam() -> OcamCamera:
    """A realistic EgoPW-like head-mounted fisheye: 1280x1024, about 190 degrees FOV.

    Not a real device's calibration (those are not redistributable): a mildly
    non-equidistant lens law fitted with OCamCalib-style polynomials, image circle of radius
    ~510 px, centre slightly off the image centre, as EgoPW's cameras have.
    """
    focal = 315.0  # px per radian near the axis
    k = -0.022  # slight compression towards the rim, typical of real fisheye lenses

    def rho_of_angle(a):
        a = np.asarray(a, dtype=np.float64)
        return focal * a * (1.0 + k * a * a)

    max_angle = math.radians(95.0)
    return OcamCamera.fit(1280, 1024, 646.3, 508.9, rho_of_angle, max_angle)


#: The packaged real calibration: the EgoPW rig's OCamCalib file (its source is in
#: docs/references.md; docs/calibrations/ocam_egopw.json is the same file).
EGOPW_CALIBRATION = "calibrations/ocam_egopw.json"


def egopw_camera() -> OcamCamera:
    """The real EgoPW head-mounted fisheye (1280x1024, about 225 degrees inside its image
    circle), read from the package data ``egohmr_jax/calibrations/ocam_egopw.json``."""
    resource = importlib.resources.files("egohmr_jax").joinpath(EGOPW_CALIBRATION)
    source = f"egohmr_jax/{EGOPW_CALIBRATION}"
    try:
        data = json.loads(resource.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:  # a broken install: the file is package data
        raise CameraError(f"{source}: cannot read the packaged calibration ({err})") from None
    return OcamCamera.from_egopw_dict(data, source)


# --------------------------------------------------------------------------------------------
# Equidistant (cv2.fisheye / Kannala-Brandt)
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class EquidistantCamera:
    """Equidistant fisheye with cv2.fisheye's distortion polynomial.

    r_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8), theta the angle from
    the optical axis; u = fx r_d x/|xy| + cx, v = fy r_d y/|xy| + cy. Identical to
    cv2.fisheye.projectPoints (zero skew) for points in front of the camera, and unlike it also
    defined for points behind the image plane (theta > 90 degrees), which a >180 degree lens
    sees.

    Attributes: width, height (pixels); f (fx, pixels per radian); cx, cy; k (k1..k4);
    fy (defaults to f); fov_deg: full field of view (the image circle).
    """

    width: int
    height: int
    f: float
    cx: float
    cy: float
    k: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    fy: float | None = None
    fov_deg: float = 190.0

    model = "equidistant"

    def __post_init__(self):
        if len(self.k) != 4:
            raise CameraError(f"EquidistantCamera: k must have 4 entries (k1..k4), got {self.k}")
        if not self.f > 0 or (self.fy is not None and not self.fy > 0):
            raise CameraError(f"EquidistantCamera: focal lengths must be positive, got {self.f}, {self.fy}")

    @property
    def _fy(self) -> float:
        return self.f if self.fy is None else self.fy

    def _distort(self, xp, theta):
        t2 = theta * theta
        k1, k2, k3, k4 = self.k
        return theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    def project(self, points, xp=None):
        """Camera-frame points (..., 3) in metres -> pixels (..., 2)."""
        _check_points(points, 3, "EquidistantCamera.project")
        xp = _namespace(points, xp)
        x, y, z = points[..., 0], points[..., 1], points[..., 2]
        norm, denom, off_axis = _safe_norm_xy(xp, x, y, 1e-12)
        theta = xp.arctan2(norm, z)
        rd = self._distort(xp, theta)
        u = xp.where(off_axis, self.f * rd * x / denom, 0.0) + self.cx
        v = xp.where(off_axis, self._fy * rd * y / denom, 0.0) + self.cy
        return xp.stack([u, v], axis=-1)

    def unproject(self, pixels, xp=None, iterations: int = 12):
        """Pixels (..., 2) -> unit rays (..., 3); Newton inversion of the distortion."""
        _check_points(pixels, 2, "EquidistantCamera.unproject")
        xp = _namespace(pixels, xp)
        a = (pixels[..., 0] - self.cx) / self.f
        b = (pixels[..., 1] - self.cy) / self._fy
        rd, denom, off_axis = _safe_norm_xy(xp, a, b, 1e-15)
        theta = rd
        k1, k2, k3, k4 = self.k
        if any(self.k):
            for _ in range(iterations):
                t2 = theta * theta
                g = self._distort(xp, theta) - rd
                dg = 1.0 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
                theta = theta - g / dg
        s = xp.sin(theta)
        rx = xp.where(off_axis, s * a / denom, 0.0)
        ry = xp.where(off_axis, s * b / denom, 0.0)
        return xp.stack([rx, ry, xp.cos(theta)], axis=-1)

    @property
    def max_angle(self) -> float:
        return math.radians(self.fov_deg) / 2

    @property
    def image_circle_radius(self) -> float:
        return float(self.f * self._distort(np, np.float64(self.max_angle)))

    def in_image_circle(self, pixels, xp=None):
        xp = _namespace(pixels, xp)
        a = (pixels[..., 0] - self.cx) / self.f
        b = (pixels[..., 1] - self.cy) / self._fy
        rd_max = float(self._distort(np, np.float64(self.max_angle)))
        inside = a * a + b * b <= rd_max * rd_max
        return inside & _in_bounds(xp, pixels, self.width, self.height)

    def crop(self, left: float, top: float, width: int, height: int) -> "EquidistantCamera":
        return dataclasses.replace(
            self, width=int(width), height=int(height), cx=self.cx - left, cy=self.cy - top
        )

    def resize(self, scale: float) -> "EquidistantCamera":
        s = float(scale)
        return dataclasses.replace(
            self,
            width=int(round(self.width * s)),
            height=int(round(self.height * s)),
            f=self.f * s,
            fy=None if self.fy is None else self.fy * s,
            cx=s * (self.cx + 0.5) - 0.5,
            cy=s * (self.cy + 0.5) - 0.5,
        )

    def cv2_params(self):
        """(K (3, 3), D (4,)) for cv2.fisheye."""
        K = np.array([[self.f, 0, self.cx], [0, self._fy, self.cy], [0, 0, 1]], dtype=np.float64)
        return K, np.array(self.k, dtype=np.float64)


def _in_bounds(xp, pixels, width, height):
    u, v = pixels[..., 0], pixels[..., 1]
    return (u >= -0.5) & (u <= width - 0.5) & (v >= -0.5) & (v <= height - 0.5)


# --------------------------------------------------------------------------------------------
# dict round trip (meta.json)
# --------------------------------------------------------------------------------------------


def camera_to_dict(camera) -> dict[str, Any]:
    """A JSON-ready dict with a ``model`` key; :func:`camera_from_dict` inverts it."""
    if isinstance(camera, OcamCamera):
        return {"model": "ocam", **camera.to_egopw_dict()}
    if isinstance(camera, EquidistantCamera):
        return {
            "model": "equidistant",
            "size": [int(camera.width), int(camera.height)],
            "f": float(camera.f),
            "fy": None if camera.fy is None else float(camera.fy),
            "cx": float(camera.cx),
            "cy": float(camera.cy),
            "k": [float(v) for v in camera.k],
            "fov_deg": float(camera.fov_deg),
        }
    raise TypeError(f"camera_to_dict: unsupported camera type {type(camera).__name__}")


def camera_from_dict(data: Any, source: str = "<dict>"):
    """Inverse of :func:`camera_to_dict`, and the reader of the three calibration kinds.

    ``model`` (default ``"ocam"``) picks the kind:

    - ``"ocam"``: OCamCalib / EgoPW fields (:meth:`OcamCamera.from_egopw_dict`);
    - ``"equidistant"``: ``size``, ``f``, ``cx``, ``cy``, optional ``fy``, ``k`` (k1..k4),
      ``fov_deg``;
    - ``"cv2.fisheye"``: ``size``, ``K`` (3x3 camera matrix, zero skew), ``D`` (k1..k4, as
      cv2.fisheye.calibrate returns them), optional ``fov_deg`` (default 190).
    """
    if not isinstance(data, dict):
        raise CameraError(f"{source}: camera: expected an object, got {type(data).__name__}")
    model = data.get("model", "ocam")
    if model == "ocam":
        return OcamCamera.from_egopw_dict({k: v for k, v in data.items() if k != "model"}, source)
    if model == "equidistant":
        width, height = _int_pair(data, "size", source)
        vals = {key: _float_scalar(data, key, source) for key in ("f", "cx", "cy")}
        k = tuple(_float_list(data, "k", source, exact_len=4)) if "k" in data else (0.0,) * 4
        fy = data.get("fy")
        if fy is not None:
            fy = _float_scalar(data, "fy", source)
        fov = _float_scalar(data, "fov_deg", source) if "fov_deg" in data else 190.0
        try:
            return EquidistantCamera(width, height, vals["f"], vals["cx"], vals["cy"], k, fy, fov)
        except CameraError as err:
            raise CameraError(f"{source}: {err}") from None
    if model == "cv2.fisheye":
        return _cv2_fisheye_from_dict(data, source)
    raise CameraError(f"{source}: field 'model': unknown camera model {model!r} (expected one of {CAMERA_MODELS})")


def _cv2_fisheye_from_dict(data: dict, source: str) -> EquidistantCamera:
    width, height = _int_pair(data, "size", source)
    if "K" not in data:
        raise CameraError(f"{source}: missing field 'K' (the 3x3 camera matrix of cv2.fisheye)")
    try:
        matrix = np.asarray(data["K"], dtype=np.float64)
    except (TypeError, ValueError):
        raise CameraError(f"{source}: field 'K': expected a 3x3 matrix of numbers, got {data['K']!r}") from None
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        raise CameraError(f"{source}: field 'K': expected a finite 3x3 matrix, got shape {matrix.shape}")
    if abs(matrix[0, 1]) > 1e-9 * abs(matrix[0, 0]):
        raise CameraError(f"{source}: field 'K': skew K[0][1] = {matrix[0, 1]} is not supported (must be 0)")
    distortion = tuple(_float_list(data, "D", source, exact_len=4))
    fov = _float_scalar(data, "fov_deg", source) if "fov_deg" in data else 190.0
    try:
        return EquidistantCamera(width, height, float(matrix[0, 0]), float(matrix[0, 2]), float(matrix[1, 2]),
                                 distortion, float(matrix[1, 1]), fov)  # type: ignore[arg-type]
    except CameraError as err:
        raise CameraError(f"{source}: field 'K': {err}") from None


def load_camera(path: str | os.PathLike):
    """Read a calibration JSON file of any kind of :func:`camera_from_dict`; errors name the file."""
    path = os.fspath(path)
    return camera_from_dict(_read_calibration_json(path), source=path)


def _read_calibration_json(path: str) -> Any:
    try:
        with open(path, "r", encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise CameraError(f"{path}: calibration file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CameraError(f"{path}: not valid JSON ({err})") from None


def _float_list(data, key, source, min_len=1, exact_len=None) -> list[float]:
    if key not in data:
        raise CameraError(f"{source}: missing field '{key}'")
    value = data[key]
    if not isinstance(value, (list, tuple)):
        raise CameraError(f"{source}: field '{key}': expected a list of numbers, got {value!r}")
    try:
        out = [float(v) for v in value]
    except (TypeError, ValueError):
        raise CameraError(f"{source}: field '{key}': expected numbers, got {value!r}") from None
    if isinstance(value, (list, tuple)) and any(isinstance(v, bool) for v in value):
        raise CameraError(f"{source}: field '{key}': expected numbers, got booleans in {value!r}")
    if exact_len is not None and len(out) != exact_len:
        raise CameraError(f"{source}: field '{key}': expected {exact_len} numbers, got {len(out)}")
    if len(out) < min_len:
        raise CameraError(f"{source}: field '{key}': expected at least {min_len} numbers, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise CameraError(f"{source}: field '{key}': non-finite value in {value!r}")
    return out


def _float_scalar(data, key, source) -> float:
    if key not in data:
        raise CameraError(f"{source}: missing field '{key}'")
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CameraError(f"{source}: field '{key}': expected a number, got {value!r}")
    if not math.isfinite(value):
        raise CameraError(f"{source}: field '{key}': non-finite value {value!r}")
    return float(value)


def _int_pair(data, key, source) -> tuple[int, int]:
    vals = _float_list(data, key, source, exact_len=2)
    if any(v != int(v) or v <= 0 for v in vals):
        raise CameraError(f"{source}: field '{key}': expected two positive integers [width, height], got {data[key]!r}")
    return int(vals[0]), int(vals[1])
