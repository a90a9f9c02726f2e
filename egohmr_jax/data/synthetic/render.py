"""Z-buffered, shaded rasterisation of a triangle mesh through a fisheye camera (numpy/OpenCV).

No GPU and no jax: this module runs in the generator's worker processes. Vertices are
projected through the (non-linear) camera model; each triangle is then filled in pixel space
with barycentric interpolation, which is accurate because the body's triangles cover a few
pixels each. Visibility is a true z-buffer over fragments (nearest camera distance wins).

    frag = rasterize(camera, vertices_cam, faces)          # face id / barycentrics / depth
    rgb = shade(frag, vertices_cam, faces, vertex_colors, light, background)
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import scipy.sparse

# Buckets of triangle bounding-box sizes (pixels). Each bucket is rasterised as one
# vectorised block of (faces, size * size) candidate pixels.
_BUCKETS = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512)


@dataclasses.dataclass
class Fragments:
    """Per-pixel visibility of a rasterised mesh.

    face: (H, W) int32, the visible face, -1 for background.
    bary: (H, W, 3) float32 barycentric weights of that face's vertices.
    depth: (H, W) float32 distance from the camera centre in metres (inf for background).
    """

    face: np.ndarray
    bary: np.ndarray
    depth: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        return self.face >= 0


def pixel_rays(camera) -> np.ndarray:
    """Unit rays (H, W, 3) through every pixel centre; computed once per camera."""
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    return camera.unproject(np.stack([u, v], -1))


def image_circle_mask(camera) -> np.ndarray:
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
    return camera.in_image_circle(np.stack([u, v], -1))


def rasterize(camera, vertices: np.ndarray, faces: np.ndarray, near: float = 0.03, cull_backfaces: bool = True) -> Fragments:
    """Rasterise a mesh given in the camera frame.

    Args:
      camera: a camera of egohmr_jax.camera (project, max_angle, width, height).
      vertices: (V, 3) metres, camera frame.
      faces: (F, 3) int vertex indices, counter-clockwise seen from outside.
      near: faces with a vertex closer than this (metres) are dropped.
      cull_backfaces: drop faces whose outward normal points away from the camera.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"rasterize: vertices must be (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"rasterize: faces must be (F, 3), got {faces.shape}")
    H, W = camera.height, camera.width
    uv = camera.project(vertices)
    dist = np.linalg.norm(vertices, axis=-1)
    cos_max = np.cos(min(camera.max_angle * 1.02, np.pi))
    ok_vertex = (dist > near) & (vertices[:, 2] >= cos_max * dist)
    keep = ok_vertex[faces].all(axis=1)
    if cull_backfaces:
        a, b, c = (vertices[faces[:, i]] for i in range(3))
        normal = np.cross(b - a, c - a)
        keep &= np.einsum("fi,fi->f", normal, a + b + c) < 0
    face_ids = np.nonzero(keep)[0]
    tri = uv[faces[face_ids]]  # (F, 3, 2)
    tri_d = dist[faces[face_ids]]  # (F, 3)

    x0 = np.ceil(tri[..., 0].min(1)).astype(np.int64)
    x1 = np.floor(tri[..., 0].max(1)).astype(np.int64)
    y0 = np.ceil(tri[..., 1].min(1)).astype(np.int64)
    y1 = np.floor(tri[..., 1].max(1)).astype(np.int64)
    x0, y0 = np.maximum(x0, 0), np.maximum(y0, 0)
    x1, y1 = np.minimum(x1, W - 1), np.minimum(y1, H - 1)
    size = np.maximum(x1 - x0, y1 - y0) + 1
    # Edge-function denominators; degenerate (zero-area) triangles cover nothing.
    p0, p1, p2 = tri[:, 0], tri[:, 1], tri[:, 2]
    area = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])
    valid = (size >= 1) & (x1 >= x0) & (y1 >= y0) & (np.abs(area) > 1e-12)

    pix_all, key_all, frag_face, frag_bary = [], [], [], []
    lo = 0
    for s in _BUCKETS + (max(H, W),):
        sel = np.nonzero(valid & (size > lo) & (size <= s))[0]
        lo = s
        if len(sel) == 0:
            continue
        dy, dx = np.divmod(np.arange(s * s), s)
        px = x0[sel, None] + dx[None, :]
        py = y0[sel, None] + dy[None, :]
        inside_box = (px <= x1[sel, None]) & (py <= y1[sel, None])
        q0, q1, q2 = p0[sel], p1[sel], p2[sel]
        inv_area = 1.0 / area[sel]
        # Barycentric weights from signed sub-areas.
        w0 = ((q1[:, 0, None] - px) * (q2[:, 1, None] - py) - (q1[:, 1, None] - py) * (q2[:, 0, None] - px)) * inv_area[:, None]
        w1 = ((q2[:, 0, None] - px) * (q0[:, 1, None] - py) - (q2[:, 1, None] - py) * (q0[:, 0, None] - px)) * inv_area[:, None]
        w2 = 1.0 - w0 - w1
        eps = -1e-9
        inside = inside_box & (w0 >= eps) & (w1 >= eps) & (w2 >= eps)
        fi, ci = np.nonzero(inside)
        if len(fi) == 0:
            continue
        bary = np.stack([w0[fi, ci], w1[fi, ci], w2[fi, ci]], -1)
        d = (bary * tri_d[sel[fi]]).sum(-1)
        pix_all.append(py[fi, ci] * W + px[fi, ci])
        key_all.append(d)
        frag_face.append(face_ids[sel[fi]])
        frag_bary.append(bary)

    face_img = np.full(H * W, -1, dtype=np.int32)
    bary_img = np.zeros((H * W, 3), dtype=np.float32)
    depth_img = np.full(H * W, np.inf, dtype=np.float32)
    if pix_all:
        pix = np.concatenate(pix_all)
        depth = np.concatenate(key_all)
        order = np.lexsort((depth, pix))  # by pixel, nearest first
        pix_sorted = pix[order]
        first = np.ones(len(order), dtype=bool)
        first[1:] = pix_sorted[1:] != pix_sorted[:-1]
        win = order[first]
        face_img[pix[win]] = np.concatenate(frag_face)[win]
        bary_img[pix[win]] = np.concatenate(frag_bary)[win]
        depth_img[pix[win]] = depth[win]
    return Fragments(face_img.reshape(H, W), bary_img.reshape(H, W, 3), depth_img.reshape(H, W))


class VertexNormals:
    """Area-weighted vertex normals for a fixed topology (the incidence matrix is reused)."""

    def __init__(self, faces: np.ndarray, num_vertices: int):
        faces = np.asarray(faces)
        rows = faces.reshape(-1)
        cols = np.repeat(np.arange(len(faces)), 3)
        self.faces = faces
        self.incidence = scipy.sparse.csr_matrix(
            (np.ones(len(rows)), (rows, cols)), shape=(num_vertices, len(faces))
        )

    def __call__(self, vertices: np.ndarray) -> np.ndarray:
        a, b, c = (vertices[self.faces[:, i]] for i in range(3))
        n = self.incidence @ np.cross(b - a, c - a)
        return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


@dataclasses.dataclass(frozen=True)
class Light:
    """Directional light in the camera frame plus ambient; colours are linear RGB in [0, 1]."""

    direction: tuple[float, float, float]  # towards the light, unit, camera frame
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.35
    specular: float = 0.15
    shininess: float = 12.0


def shade(
    frag: Fragments,
    vertices: np.ndarray,
    faces: np.ndarray,
    vertex_colors: np.ndarray,
    normals: np.ndarray,
    light: Light,
    background: np.ndarray,
    rays: np.ndarray,
    per_pixel: bool = False,
) -> np.ndarray:
    """Blinn-Phong shading of the visible surface over ``background``.

    Args:
      frag: from :func:`rasterize`.
      vertices, normals: (V, 3) camera frame; vertex_colors (V, 3) in [0, 1].
      background: (H, W, 3) float in [0, 1].
      rays: (H, W, 3) unit pixel rays (the view direction).
      per_pixel: light every pixel (Phong) instead of every vertex (Gouraud, the default:
        about 3x cheaper and indistinguishable on a body whose triangles span a few pixels).
    Returns (H, W, 3) float image in [0, 1].
    """
    out = background.copy()
    m = frag.mask
    if not m.any():
        return out
    fidx = frag.face[m]
    bary = frag.bary[m].astype(np.float64)
    tri = faces[fidx]  # (P, 3)
    if not per_pixel:
        view = -vertices / np.maximum(np.linalg.norm(vertices, axis=-1, keepdims=True), 1e-12)
        rgb_v = _lit(normals, view, vertex_colors, light)
        out[m] = np.clip(np.einsum("pk,pkc->pc", bary, rgb_v[tri]), 0, 1)
        return out
    n = (normals[tri] * bary[..., None]).sum(1)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    col = (vertex_colors[tri] * bary[..., None]).sum(1)
    out[m] = np.clip(_lit(n, -rays[m], col, light), 0, 1)
    return out


def _lit(n, view, col, light: Light):
    """Blinn-Phong colour (N, 3) for normals n, unit view directions and base colours."""
    # A normal facing away from the viewer belongs to a silhouette: light it from the front.
    n = np.where((n * view).sum(-1, keepdims=True) < 0, -n, n)
    ldir = np.asarray(light.direction, dtype=np.float64)
    diffuse = np.clip(n @ ldir, 0, None)[:, None]
    half = ldir[None] + view
    half /= np.maximum(np.linalg.norm(half, axis=-1, keepdims=True), 1e-12)
    spec = np.clip((n * half).sum(-1), 0, None) ** light.shininess * light.specular
    lc = np.asarray(light.color)
    return col * (light.ambient + (1 - light.ambient) * diffuse * lc) + spec[:, None] * lc


# --------------------------------------------------------------------------------------------
# Scene: procedural floor / wall textures and a ray-cast room background
# --------------------------------------------------------------------------------------------

_TEX = 256  # texture tile size (pixels)


def _smooth_noise(rng, size, cells, channels=1):
    """Value noise in [-1, 1]: a random coarse grid upsampled smoothly."""
    coarse = rng.uniform(-1, 1, (cells, cells, channels)).astype(np.float32)
    coarse = np.concatenate([coarse, coarse[:1]], 0)
    coarse = np.concatenate([coarse, coarse[:, :1]], 1)  # periodic so the tile wraps
    big = cv2.resize(coarse, (size + size // cells, size + size // cells), interpolation=cv2.INTER_CUBIC)
    big = big.reshape(big.shape[0], big.shape[1], channels)
    return big[:size, :size]


def _hsv(h, s, v):
    rgb = cv2.cvtColor(np.array([[[h * 179, s * 255, v * 255]]], dtype=np.uint8), cv2.COLOR_HSV2RGB)
    return rgb[0, 0].astype(np.float32) / 255.0


def _sample_tiled(tex, x, y):
    """Bilinear lookup of a tiling texture at float pixel coordinates x, y (N,) -> (N, C)."""
    h, w = tex.shape[:2]
    n = len(x)
    cols = 512
    rows = -(-n // cols)
    pad = rows * cols - n
    mx = np.mod(np.concatenate([x, np.zeros(pad)]), w).astype(np.float32).reshape(rows, cols)
    my = np.mod(np.concatenate([y, np.zeros(pad)]), h).astype(np.float32).reshape(rows, cols)
    out = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return out.reshape(rows * cols, -1)[:n]


def floor_texture(rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """A tileable floor texture (256, 256, 3) float32 in [0, 1] and its tile size in metres."""
    kind = int(rng.integers(0, 5))
    n = _smooth_noise(rng, _TEX, 8) * 0.5 + _smooth_noise(rng, _TEX, 32) * 0.3
    fine = rng.normal(0, 1, (_TEX, _TEX, 1)).astype(np.float32)
    if kind == 0:  # tiles with grout
        a, b = _hsv(rng.uniform(0, 1), rng.uniform(0, 0.25), rng.uniform(0.55, 0.9)), None
        b = a * rng.uniform(0.75, 0.95)
        yy, xx = np.mgrid[0:_TEX, 0:_TEX]
        checker = (((yy // 128) + (xx // 128)) % 2)[..., None]
        tex = np.where(checker == 1, a, b) * (1 + 0.05 * n + 0.02 * fine)
        grout = ((yy % 128) < 4) | ((xx % 128) < 4)
        tex[grout] = a * 0.45
        return np.clip(tex, 0, 1), float(rng.uniform(0.8, 1.4))
    if kind == 1:  # wooden planks
        base = _hsv(rng.uniform(0.05, 0.1), rng.uniform(0.4, 0.7), rng.uniform(0.35, 0.7))
        yy, xx = np.mgrid[0:_TEX, 0:_TEX]
        plank = (xx // 32)
        shade = (np.sin(plank * 12.9898) * 43758.5453) % 1
        grain = np.sin(yy[..., None] * 0.35 + 6 * n) * 0.06
        tex = base * (0.8 + 0.3 * shade[..., None]) * (1 + grain + 0.03 * fine)
        tex[(xx % 32) < 2] *= 0.5
        return np.clip(tex, 0, 1), float(rng.uniform(1.5, 2.5))
    if kind == 2:  # carpet
        base = _hsv(rng.uniform(0, 1), rng.uniform(0.1, 0.6), rng.uniform(0.25, 0.6))
        tex = base * (1 + 0.12 * n + 0.1 * fine)
        return np.clip(tex, 0, 1), float(rng.uniform(1.0, 2.0))
    if kind == 3:  # grass
        base = _hsv(rng.uniform(0.22, 0.32), rng.uniform(0.45, 0.75), rng.uniform(0.3, 0.55))
        tex = base * (1 + 0.3 * n + 0.25 * fine)
        return np.clip(tex, 0, 1), float(rng.uniform(1.5, 3.0))
    base = _hsv(0, 0, rng.uniform(0.4, 0.7))  # concrete / asphalt
    tex = base * (1 + 0.15 * n + 0.12 * fine) + _hsv(rng.uniform(0, 1), 0.1, 0.05)
    return np.clip(tex, 0, 1), float(rng.uniform(1.5, 3.0))


def wall_texture(rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """A tileable wall panorama strip (256, 1024, 3) in [0, 1] (rows = 0..3 m height)."""
    h, w = _TEX, 4 * _TEX
    base = _hsv(rng.uniform(0, 1), rng.uniform(0.0, 0.35), rng.uniform(0.5, 0.92))
    tex = np.ones((h, w, 3), np.float32) * base
    tex *= 1 + 0.04 * cv2.resize(_smooth_noise(rng, _TEX, 8), (w, h))[..., None]
    # furniture, doors, windows: boxes of other colours
    for _ in range(int(rng.integers(2, 7))):
        x0 = int(rng.integers(0, w - 60))
        bw = int(rng.integers(30, 220))
        y1 = int(rng.integers(h // 3, h))
        y0 = int(rng.integers(0, max(1, y1 - 40)))
        col = _hsv(rng.uniform(0, 1), rng.uniform(0, 0.7), rng.uniform(0.15, 0.95))
        tex[y0:y1, x0 : x0 + bw] = col * (1 + 0.05 * rng.normal(0, 1, (y1 - y0, min(bw, w - x0), 1)))
    tex[:12] = base * 0.7  # skirting board at the bottom (row 0 = floor level)
    return np.clip(tex, 0, 1), 3.0


@dataclasses.dataclass
class Scene:
    """What stays fixed over one sequence: textures, room size, lighting (world frame)."""

    floor: np.ndarray
    floor_tile_m: float
    wall: np.ndarray
    wall_height_m: float
    room_radius_m: float
    ceiling: np.ndarray  # (3,)
    light_dir_world: np.ndarray  # (3,) towards the light
    light_color: np.ndarray
    ambient: float
    exposure: float
    floor_blurred: np.ndarray = None  # the floor pre-filtered for grazing (minified) views

    def __post_init__(self):
        if self.floor_blurred is None:
            pad = 24  # wrap-pad so the blurred tile still tiles seamlessly
            big = np.pad(self.floor, ((pad, pad), (pad, pad), (0, 0)), mode="wrap")
            self.floor_blurred = cv2.GaussianBlur(big, (0, 0), 6)[pad:-pad, pad:-pad].copy()


def sample_scene(rng: np.random.Generator, ambient_range=(0.25, 0.5), exposure_range=(0.8, 1.15)) -> Scene:
    floor, tile = floor_texture(rng)
    wall, wall_h = wall_texture(rng)
    elev = np.radians(rng.uniform(35, 85))
    azim = rng.uniform(0, 2 * np.pi)
    ldir = np.array([np.cos(elev) * np.cos(azim), np.sin(elev), np.cos(elev) * np.sin(azim)])
    warm = rng.uniform(-0.08, 0.08)
    return Scene(
        floor=floor,
        floor_tile_m=tile,
        wall=wall,
        wall_height_m=wall_h,
        room_radius_m=float(rng.uniform(2.5, 6.0)),
        ceiling=_hsv(0, 0, rng.uniform(0.7, 0.95)),
        light_dir_world=ldir,
        light_color=np.array([1 + warm, 1.0, 1 - warm]),
        ambient=float(rng.uniform(*ambient_range)),
        exposure=float(rng.uniform(*exposure_range)),
    )


def render_background(scene: Scene, rays_cam, world_from_camera, camera_position, shadow_center=None, shadow_radius=0.35, mask=None):
    """Ray-cast the room: an infinite floor at y = 0 and a cylindrical wall around the camera.

    Args:
      rays_cam: (H, W, 3) unit pixel rays in the camera frame.
      world_from_camera: (3, 3); camera_position: (3,) world, metres.
      shadow_center: (2,) world (x, z) of a soft contact shadow (the wearer's feet), or None.
      mask: optional (H, W) bool, the pixels to compute (others are black), e.g. the image
        circle.
    Returns (H, W, 3) float32 in [0, 1].
    """
    H, W, _ = rays_cam.shape
    if mask is not None:
        full = np.zeros((H * W, 3), np.float32)
        full[mask.reshape(-1)] = render_background(
            scene, rays_cam[mask][None], world_from_camera, camera_position, shadow_center, shadow_radius
        ).reshape(-1, 3)
        return full.reshape(H, W, 3)
    rays = rays_cam.reshape(-1, 3).astype(np.float32) @ world_from_camera.T.astype(np.float32)
    px, py, pz = camera_position
    ry = rays[:, 1]
    horiz = np.sqrt(rays[:, 0] ** 2 + rays[:, 2] ** 2)
    t_wall = scene.room_radius_m / np.maximum(horiz, 1e-6)
    t_floor = np.where(ry < -1e-6, py / np.maximum(-ry, 1e-6), np.inf)
    on_floor = t_floor < t_wall
    out = np.empty((H * W, 3), np.float32)

    # floor
    t = t_floor[on_floor]
    fx = px + t * rays[on_floor, 0]
    fz = pz + t * rays[on_floor, 2]
    scale = _TEX / scene.floor_tile_m
    mapx, mapy = fx * scale, fz * scale
    # Grazing floor is minified: sample a blurred copy there to avoid aliasing.
    sharp = _sample_tiled(scene.floor, mapx, mapy)
    soft = _sample_tiled(scene.floor_blurred, mapx, mapy)
    far = np.clip((t - 1.5) / 3.0, 0, 1)[:, None]
    col = sharp * (1 - far) + soft * far
    lit = scene.ambient + (1 - scene.ambient) * max(scene.light_dir_world[1], 0.0)
    shade = np.full(len(t), lit, np.float32)
    if shadow_center is not None:
        # The light's direction shifts the contact shadow a little away from it.
        off = -scene.light_dir_world[[0, 2]] / max(scene.light_dir_world[1], 0.3) * 0.15
        d2 = (fx - shadow_center[0] - off[0]) ** 2 + (fz - shadow_center[1] - off[1]) ** 2
        shade *= 1 - 0.45 * np.exp(-d2 / (2 * shadow_radius**2))
    out[on_floor] = col * shade[:, None]

    # wall / ceiling
    wmask = ~on_floor
    tw = t_wall[wmask]
    height = py + tw * ry[wmask]
    azim = np.arctan2(rays[wmask, 2], rays[wmask, 0])
    wh, ww, _ = scene.wall.shape
    mapx = (azim + np.pi) / (2 * np.pi) * ww
    mapy = np.clip(height / scene.wall_height_m * wh, 0, wh - 1)
    wcol = _sample_tiled(scene.wall, mapx, mapy)
    wlit = scene.ambient + (1 - scene.ambient) * 0.6
    wcol = wcol * wlit
    ceiling = height > scene.wall_height_m
    wcol[ceiling] = scene.ceiling * (scene.ambient + 0.3)
    out[wmask] = wcol
    return (out * scene.light_color[None].astype(np.float32)).reshape(H, W, 3)


def finish_image(img, circle_mask, rng, exposure=1.0, blur_sigma=0.0, noise_std=0.0, vignetting=0.35, radius_map=None):
    """Exposure, lens vignetting, blur, sensor noise and the black outside the image circle.

    img: (H, W, 3) float in [0, 1]; radius_map: (H, W) pixel radius / image-circle radius.
    Returns (H, W, 3) uint8.
    """
    out = img * exposure
    if radius_map is not None and vignetting > 0:
        out = out * (1 - vignetting * np.clip(radius_map, 0, 1) ** 3)[..., None]
    out = out * 255.0
    if blur_sigma > 0.05:
        out = cv2.GaussianBlur(out, (0, 0), blur_sigma)
    if noise_std > 0:
        out = out + rng.normal(0, noise_std, out.shape)
    out[~circle_mask] = 0
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)
