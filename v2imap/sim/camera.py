"""Camera rendering by ray casting: a pixel's ray leaves the optical centre through the
*undistorted* position of that pixel, so the image carries the camera model's distortion
exactly. Lambert shading under a sun and sky, textures from each mesh's ``color_fn``, and
adaptive anti-aliasing (edge pixels are re-rendered with ``aa``×``aa`` sub-samples) so edges
are area-averaged and a corner finder locates them to a small fraction of a pixel.

Convention: pixel (u, v) has its centre at integer coordinates (OpenCV's convention); the image
is RGB, uint8, (height, width, 3).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..calib.model import CameraModel
from .raycast import RayCaster
from .scene import Scene

__all__ = ["RenderOptions", "Render", "render_image", "pixel_rays", "undistort_pixels", "scale_camera"]


@dataclass(frozen=True)
class RenderOptions:
    """``aa``: sub-samples per axis on edge pixels (1 disables anti-aliasing);
    ``edge_threshold``: colour step (0–1) that marks an edge pixel; ``noise_sigma``: sensor
    noise in grey levels; ``sun_dir``: direction *towards* the sun in the world frame."""

    aa: int = 4
    edge_threshold: float = 0.06
    noise_sigma: float = 1.0
    ambient: float = 0.45
    diffuse: float = 0.65
    sun_dir: tuple[float, float, float] = (0.35, -0.45, 0.82)
    max_range: float = 300.0


@dataclass
class Render:
    """The image plus, per pixel, the index of the mesh seen at the pixel centre (-1: sky)
    and its depth along the ray (inf: sky)."""

    image: np.ndarray
    mesh_index: np.ndarray
    depth: np.ndarray


def scale_camera(camera: CameraModel, width: int, height: int) -> CameraModel:
    """The same lens on a sensor of ``width`` x ``height`` pixels (binning): same field of view,
    focal length and principal point scaled; distortion unchanged."""
    if (width, height) == (camera.width, camera.height):
        return camera
    sx, sy = width / camera.width, height / camera.height
    K = camera.K.copy()
    K[0] *= sx
    K[1] *= sy
    # pixel centres sit at integer coordinates: a scaled pixel u covers (u + 0.5) / s - 0.5
    K[0, 2] = (camera.K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (camera.K[1, 2] + 0.5) * sy - 0.5
    return CameraModel(K, camera.dist, width, height, camera.model, camera.frame_id)


def undistort_pixels(camera: CameraModel, pixels_uv: np.ndarray) -> np.ndarray:
    """Normalised image coordinates (N,2) (z = 1 plane) of distorted pixel positions, by
    Newton iteration on the camera model's own forward distortion (so rendering and
    :meth:`CameraModel.project` agree to ~1e-9 px)."""
    uv = np.asarray(pixels_uv, dtype=np.float64).reshape(-1, 2)
    K = camera.K
    yd = (uv[:, 1] - K[1, 2]) / K[1, 1]
    xd = (uv[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    if camera.model == "pinhole" or not np.any(camera.dist):
        return np.stack([xd, yd], axis=1)
    x, y = xd.copy(), yd.copy()
    eps = 1e-6
    for _ in range(12):
        fx, fy = camera._distort(x, y)
        rx, ry = fx - xd, fy - yd
        # numeric 2x2 Jacobian of the distortion
        ax, ay = camera._distort(x + eps, y)
        bx, by = camera._distort(x, y + eps)
        j11, j21 = (ax - fx) / eps, (ay - fy) / eps
        j12, j22 = (bx - fx) / eps, (by - fy) / eps
        det = j11 * j22 - j12 * j21
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        dx = (j22 * rx - j12 * ry) / det
        dy = (-j21 * rx + j11 * ry) / det
        x -= dx
        y -= dy
        if float(np.max(np.abs(dx)) + np.max(np.abs(dy))) < 1e-13:
            break
    return np.stack([x, y], axis=1)


_GRID_STEP = 4  # exact undistortion on a coarse grid; bilinear in between (error < 1e-3 px)


@lru_cache(maxsize=8)
def _coarse_grid(key: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    K, dist, width, height, model = key
    cam = CameraModel(np.array(K).reshape(3, 3), np.array(dist), width, height, model)
    us = np.arange(-_GRID_STEP, width + 2 * _GRID_STEP, _GRID_STEP, dtype=np.float64)
    vs = np.arange(-_GRID_STEP, height + 2 * _GRID_STEP, _GRID_STEP, dtype=np.float64)
    u, v = np.meshgrid(us, vs)
    xy = undistort_pixels(cam, np.stack([u.ravel(), v.ravel()], axis=1)).reshape(len(vs), len(us), 2)
    return us, vs, xy


def _key(camera: CameraModel) -> tuple:
    return (tuple(camera.K.ravel()), tuple(camera.dist.ravel()), int(camera.width),
            int(camera.height), camera.model)


def _interp_dirs(camera: CameraModel, uv: np.ndarray) -> np.ndarray:
    us, vs, xy = _coarse_grid(_key(camera))
    fu = (uv[:, 0] - us[0]) / _GRID_STEP
    fv = (uv[:, 1] - vs[0]) / _GRID_STEP
    iu = np.clip(np.floor(fu).astype(np.int64), 0, len(us) - 2)
    iv = np.clip(np.floor(fv).astype(np.int64), 0, len(vs) - 2)
    au, av = (fu - iu)[:, None], (fv - iv)[:, None]
    p = ((1 - au) * (1 - av) * xy[iv, iu] + au * (1 - av) * xy[iv, iu + 1]
         + (1 - au) * av * xy[iv + 1, iu] + au * av * xy[iv + 1, iu + 1])
    d = np.column_stack([p, np.ones(len(p))])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@lru_cache(maxsize=4)
def _grid_dirs(key: tuple) -> np.ndarray:
    K, dist, width, height, model = key
    cam = CameraModel(np.array(K).reshape(3, 3), np.array(dist), width, height, model)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    return _interp_dirs(cam, np.stack([u.ravel(), v.ravel()], axis=1))


@lru_cache(maxsize=4)
def _grid_dirs32(key: tuple) -> np.ndarray:
    """Every pixel centre's unit ray, float32 (what Embree takes), (H*W,3)."""
    return _grid_dirs(key).astype(np.float32)


@lru_cache(maxsize=4)
def _padded_plane_grid(key: tuple) -> np.ndarray:
    """Undistorted normalised coordinates (x, y, 1) of the pixel centres u = -1..W, v = -1..H,
    float32 (H+2, W+2, 3): sub-pixel rays are bilinear in between. For the pinhole part the
    (x, y, 1) vector is affine in (u, v), so the interpolation is exact; what distortion adds
    over one pixel is far below 1e-4 px."""
    K, dist, width, height, model = key
    cam = CameraModel(np.array(K).reshape(3, 3), np.array(dist), width, height, model)
    u, v = np.meshgrid(np.arange(-1, width + 1, dtype=np.float64), np.arange(-1, height + 1, dtype=np.float64))
    d = _interp_dirs(cam, np.stack([u.ravel(), v.ravel()], axis=1))
    return (d / d[:, 2:3]).astype(np.float32).reshape(height + 2, width + 2, 3)


def _subpixel_dirs(camera: CameraModel, vv: np.ndarray, uu: np.ndarray, s: int) -> np.ndarray:
    """Unit camera-frame rays (len(vv)*s*s, 3) float32 through the s x s sub-sample positions
    (k + 0.5) / s - 0.5 of pixels (vv, uu), pixel by pixel, row-major within each pixel.
    Every sub-sample has the same offset in every pixel, so its bilinear weights are constants
    and the rays are four shifted gathers of the cached pixel grid."""
    G = _padded_plane_grid(_key(camera))
    off = (np.arange(s) + 0.5) / s - 0.5
    out = np.empty((len(vv), s, s, 3), dtype=np.float32)
    for jy, oy in enumerate(off):
        y0 = vv + (0 if oy >= 0 else -1) + 1       # padded row of the upper neighbour
        b = np.float32(oy if oy >= 0 else 1.0 + oy)
        for jx, ox in enumerate(off):
            x0 = uu + (0 if ox >= 0 else -1) + 1
            a = np.float32(ox if ox >= 0 else 1.0 + ox)
            out[:, jy, jx] = ((1 - a) * (1 - b) * G[y0, x0] + a * (1 - b) * G[y0, x0 + 1]
                              + (1 - a) * b * G[y0 + 1, x0] + a * b * G[y0 + 1, x0 + 1])
    out = out.reshape(-1, 3)
    out /= np.sqrt(np.einsum("ij,ij->i", out, out))[:, None]
    return out


def pixel_rays(camera: CameraModel, pixels_uv: np.ndarray | None = None) -> np.ndarray:
    """Unit ray directions in the camera frame (z forward) through pixel positions, or through
    every pixel centre (row-major, (H*W,3)) when ``pixels_uv`` is None (cached). Positions
    outside the image by more than a few pixels are undistorted exactly."""
    if pixels_uv is None:
        return _grid_dirs(_key(camera))
    uv = np.asarray(pixels_uv, dtype=np.float64).reshape(-1, 2)
    inside = ((uv[:, 0] >= -_GRID_STEP) & (uv[:, 0] <= camera.width + _GRID_STEP)
              & (uv[:, 1] >= -_GRID_STEP) & (uv[:, 1] <= camera.height + _GRID_STEP))
    if inside.all():
        return _interp_dirs(camera, uv)
    out = np.empty((len(uv), 3))
    out[inside] = _interp_dirs(camera, uv[inside])
    xy = undistort_pixels(camera, uv[~inside])
    d = np.column_stack([xy, np.ones(len(xy))])
    out[~inside] = d / np.linalg.norm(d, axis=1, keepdims=True)
    return out


_SKY = np.array([0.62, 0.74, 0.9], dtype=np.float32)
_HAZE = np.array([0.1, 0.08, 0.05], dtype=np.float32)


def _shade(caster: RayCaster, origin: np.ndarray, d_cam: np.ndarray, R: np.ndarray,
           opts: RenderOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Colour (N,3) float32 in [0,1], mesh index (N,) and depth (N,) float32 of camera-frame
    unit rays ``d_cam`` (float32) from ``origin`` turned into the world by ``R``."""
    n = len(d_cam)
    rays = np.empty((n, 6), dtype=np.float32)
    rays[:, :3] = origin
    # einsum, not ``@``: numpy's (N,3)@(3,3) goes through BLAS and is ~10x slower here
    np.einsum("ij,kj->ik", d_cam, R.astype(np.float32), out=rays[:, 3:])
    t, idx, normal = caster.cast_raw(rays)
    far = t > opts.max_range
    if far.any():
        t[far] = np.inf
        idx[far] = -1
    miss = np.flatnonzero(idx < 0)
    # whole-array arithmetic (misses are overwritten with sky below): gathering the hits
    # first costs more than the few sky rays it saves
    d = rays[:, 3:]
    ts = t.copy()
    ts[miss] = 0.0
    pts = d.astype(np.float64)
    pts *= ts[:, None]
    pts += origin  # textures in float64 (a texture edge is a comparison of coordinates)
    sun = np.asarray(opts.sun_dir, dtype=np.float64)
    sun = (sun / np.linalg.norm(sun)).astype(np.float32)
    # the normal turned towards the camera (meshes need no consistent winding):
    # n' = -sign(n . d) n, so n' . sun = -sign(n . d) (n . sun)
    facing = -np.sign(np.einsum("ij,ij->i", normal, d))
    lambert = np.clip(facing * (normal @ sun), 0.0, 1.0)
    light = np.float32(opts.ambient) + np.float32(opts.diffuse) * lambert
    rgb = caster.colors_at(idx, pts, dtype=np.float32)
    with np.errstate(invalid="ignore"):  # the rows of misses hold garbage until the sky fills them
        rgb *= light[:, None]
    if len(miss):
        up = np.clip(rays[miss, 5], -1.0, 1.0)[:, None]
        rgb[miss] = _SKY * (0.8 + 0.2 * up) + _HAZE * (1 - np.abs(up))
    np.clip(rgb, 0.0, 1.0, out=rgb)
    return rgb, idx, t


def render_image(scene: Scene | RayCaster, camera: CameraModel, T_world_camera: np.ndarray, *,
                 options: RenderOptions | None = None,
                 rng: np.random.Generator | None = None) -> Render:
    """Render what ``camera`` at ``T_world_camera`` (optical frame: x right, y down, z forward)
    sees of ``scene``. Sensor noise needs ``rng`` (none without it).

    One ray per pixel centre first; then only the pixels at a mesh boundary or a colour step
    (texture edges: lane paint, windows, checkerboard squares) are cast again with ``aa`` x
    ``aa`` sub-samples and area-averaged, ~5-9 % of an intersection image."""
    opts = options or RenderOptions()
    caster = scene if isinstance(scene, RayCaster) else scene.caster()
    W, H = int(camera.width), int(camera.height)
    R, t = np.asarray(T_world_camera)[:3, :3], np.asarray(T_world_camera)[:3, 3]
    rgb, mesh_index, depth = _shade(caster, t, _grid_dirs32(_key(camera)), R, opts)
    img = rgb.reshape(H, W, 3)
    ids = mesh_index.reshape(H, W)
    if opts.aa > 1:
        edge = np.zeros((H, W), dtype=bool)
        # colour steps on luminance (one channel: three times less work than per channel)
        lum = img @ np.array([0.3, 0.59, 0.11], dtype=np.float32)
        thr = np.float32(opts.edge_threshold)
        for axis in (0, 1):
            e = (np.abs(np.diff(lum, axis=axis)) > thr) | (np.diff(ids, axis=axis) != 0)
            if axis == 0:
                edge[1:] |= e
                edge[:-1] |= e
            else:
                edge[:, 1:] |= e
                edge[:, :-1] |= e
        vv, uu = np.nonzero(edge)
        if len(vv):
            s = opts.aa
            sub, _, _ = _shade(caster, t, _subpixel_dirs(camera, vv, uu, s), R, opts)
            img[vv, uu] = sub.reshape(len(vv), s * s, 3).mean(axis=1)
    out = img * np.float32(255.0)
    if rng is not None and opts.noise_sigma > 0:
        out += rng.standard_normal(out.shape, dtype=np.float32) * np.float32(opts.noise_sigma)
    image = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    return Render(image, ids, depth.astype(np.float64).reshape(H, W))
