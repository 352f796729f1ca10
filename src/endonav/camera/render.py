"""The virtual endoscope image: one ray per aperture pixel, shaded like a scope.

``render_view`` casts the precomputed unit pixel rays of the intrinsics
(camera frame) rotated into the world from the scope tip, and fills per-pixel
images: hit distance (depth along the ray, mm), 3-D point, face normal,
structure id and face id. The colour image is lit by a point light at the tip
(the scope's light guide), so brightness falls off with the square of the
distance, with a wet-mucosa pink albedo, a specular highlight, lens vignetting
and the dark rim outside the aperture circle.

Image arrays are (height, width[, 3]); pixels outside the aperture, and
aperture pixels whose ray hits nothing, hold NaN (float) or −1 (ids).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from endonav.camera.rays import RayCaster, caster_for
from endonav.endoscope.calibration import CameraIntrinsics
from endonav.endoscope.scope import ScopePose, as_pose
from endonav.errors import EndoNavError


@dataclass(frozen=True)
class Shading:
    """Look of the colour image.

    Attributes
    ----------
    albedo : (r, g, b)
        Mucosa colour (linear RGB).
    specular : float
        Strength of the wet-surface highlight (light and eye coincide at the tip).
    shininess : float
        Blinn–Phong exponent of the highlight.
    exposure_mm : float or None
        Distance rendered at full brightness; ``None`` = auto exposure (like
        the scope's video processor) on the nearer part of the view.
    vignetting : float
        Strength of the brightness drop toward the aperture edge (0 = none).
    texture : float
        Amplitude of the mottled mucosa texture (0 = flat colour).
    """

    albedo: tuple[float, float, float] = (0.85, 0.19, 0.15)
    specular: float = 0.35
    shininess: float = 40.0
    exposure_mm: float | None = None
    vignetting: float = 0.45
    texture: float = 0.20

    def to_json(self) -> dict:
        from dataclasses import asdict

        return asdict(self)


@dataclass(frozen=True, eq=False)
class EndoscopeView:
    """One rendered endoscope frame.

    Attributes
    ----------
    pose : ScopePose
        Where the scope was (world mm).
    intrinsics : CameraIntrinsics
    keys : tuple of str
        Structure keys; ``structure`` values index this tuple.
    depth_mm : ndarray of float32, shape (H, W)
        Distance from the tip to the hit along each pixel's ray (not the z-depth).
    point_mm : ndarray of float32, shape (H, W, 3)
        Hit point in world mm.
    normal : ndarray of float32, shape (H, W, 3)
        Unit face normal (world) at the hit, facing the airway.
    structure : ndarray of int16, shape (H, W)
        Index into ``keys`` of the structure seen; −1 outside the aperture or no hit.
    face : ndarray of int32, shape (H, W)
        Face of the caster's mesh seen; −1 outside the aperture or no hit.
    color : ndarray of uint8, shape (H, W, 3) or None
        Shaded RGB image (``None`` when rendered with ``shade=False``).
    """

    pose: ScopePose
    intrinsics: CameraIntrinsics
    keys: tuple[str, ...]
    depth_mm: np.ndarray
    point_mm: np.ndarray
    normal: np.ndarray
    structure: np.ndarray
    face: np.ndarray
    color: np.ndarray | None = field(default=None)

    @property
    def aperture(self) -> np.ndarray:
        """Aperture pixels, bool shape (H, W)."""
        return self.intrinsics.aperture_mask

    @property
    def hit(self) -> np.ndarray:
        """Aperture pixels whose ray hit the surface, bool shape (H, W)."""
        return self.face >= 0

    @property
    def z_depth_mm(self) -> np.ndarray:
        """Depth along the optical axis (camera z), float32 shape (H, W)."""
        T = self.pose.world_T_camera
        return ((self.point_mm - T[:3, 3].astype(np.float32)) @ T[:3, 2].astype(np.float32)).astype(np.float32)

    def pixel_fraction(self) -> dict[str, float]:
        """Fraction of the aperture each structure fills (plus ``"none"`` for rays that hit nothing)."""
        n = int(self.aperture.sum())
        counts = np.bincount(self.structure[self.aperture] + 1, minlength=len(self.keys) + 1)
        out = {k: float(counts[i + 1]) / n for i, k in enumerate(self.keys) if counts[i + 1]}
        if counts[0]:
            out["none"] = float(counts[0]) / n
        return out

    def to_json(self) -> dict:
        """Summary (pose, intrinsics, what fills the view, depth range); arrays go to :meth:`save_npz`."""
        d = self.depth_mm[self.hit]
        return {
            "pose": self.pose.to_json(),
            "intrinsics": self.intrinsics.to_json(),
            "pixel_fraction": {k: round(v, 5) for k, v in sorted(self.pixel_fraction().items(),
                                                                  key=lambda kv: -kv[1])},
            "depth_mm": ({"min": float(d.min()), "median": float(np.median(d)), "max": float(d.max())}
                         if len(d) else None),
        }

    # ------------------------------------------------------------------ export
    def save_npz(self, path) -> None:
        """All per-pixel arrays plus keys and pose (numpy ``.npz``)."""
        np.savez_compressed(path, depth_mm=self.depth_mm, point_mm=self.point_mm, normal=self.normal,
                            structure=self.structure, face=self.face,
                            color=self.color if self.color is not None else np.zeros(0, np.uint8),
                            keys=np.array(self.keys), world_T_camera=self.pose.world_T_camera)

    def save_png(self, path, labels: bool = False, legend: bool = True, alpha: float = 0.45) -> None:
        """Write the colour image; with ``labels`` a structure overlay (and a legend panel)."""
        from PIL import Image

        if self.color is None:
            raise EndoNavError("this view was rendered without shading; render with shade=True to save colour")
        img = label_overlay(self, alpha=alpha) if labels else self.color
        out = Image.fromarray(img)
        if labels and legend:
            out = _with_legend(out, self)
        out.save(path)

    def save_depth_png(self, path, mm_per_unit: float = 0.01) -> None:
        """16-bit depth PNG: value = depth / ``mm_per_unit`` (default 0.01 mm per unit); 0 = no data."""
        from PIL import Image

        v = np.where(self.hit, np.round(np.nan_to_num(self.depth_mm) / mm_per_unit), 0)
        Image.fromarray(np.clip(v, 0, 65535).astype(np.uint16)).save(path)

    def save_labels_png(self, path, legend: bool = True) -> None:
        """Label image: one colour per structure (see :func:`structure_colors`), black = nothing."""
        from PIL import Image

        pal = structure_colors(self.keys)
        img = np.zeros(self.structure.shape + (3,), np.uint8)
        s = self.structure
        img[s >= 0] = pal[s[s >= 0]]
        out = Image.fromarray(img)
        if legend:
            out = _with_legend(out, self)
        out.save(path)


# ---------------------------------------------------------------- rendering
def _vertex_attributes(caster: RayCaster) -> np.ndarray:
    """Per-vertex shading attributes, float32 shape (V, 4): unit vertex normal and mucosa texture value.

    Computed once per caster; interpolated per pixel with the hit's barycentrics.
    """
    attrs = getattr(caster, "_shading_vertex_attrs", None)
    if attrs is None:
        v = np.asarray(caster.mesh.vertices, dtype=np.float64)
        attrs = np.empty((len(v), 4), np.float32)
        attrs[:, :3] = _smoothed_vertex_normals(caster.mesh)
        attrs[:, 3] = _mottle(v)
        caster._shading_vertex_attrs = attrs
    return attrs


def _smoothed_vertex_normals(mesh, iterations: int = 10) -> np.ndarray:
    """Vertex normals averaged over a few rings of neighbours, shape (V, 3).

    Marching-cubes surfaces of voxel labels keep faint terraces; shading with
    slightly smoothed normals hides them (geometry and depths are untouched).
    """
    from scipy import sparse

    n = np.asarray(mesh.vertex_normals, dtype=np.float64)
    e = np.asarray(mesh.edges_unique)
    if iterations <= 0 or len(e) == 0:
        return n
    nv = len(n)
    A = sparse.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                          shape=(nv, nv)).tocsr()
    for _ in range(iterations):
        n = A @ n + n
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return n


def _interpolate(caster: RayCaster, face: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smooth shading normal and texture value at each hit, shapes (H, 3) and (H,)."""
    attrs = _vertex_attributes(caster)
    tri = np.take(caster._faces, face, axis=0)
    w = np.empty((len(face), 3), np.float32)
    w[:, 1:] = uv
    w[:, 0] = 1.0 - uv[:, 0] - uv[:, 1]
    a = np.einsum("hk,hkc->hc", w, np.take(attrs, tri, axis=0))
    n = a[:, :3]
    n /= np.maximum(np.sqrt(np.einsum("ij,ij->i", n, n)), 1e-12)[:, None]
    return n, a[:, 3]


def _mottle(p: np.ndarray) -> np.ndarray:
    """Smooth 3-D pattern in about [-1, 1] (mucosal blotches and vessels), shape (N,)."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    a = np.sin(0.83 * x + 1.7 * np.sin(0.31 * z)) * np.sin(0.71 * y + 0.9 * np.sin(0.37 * x))
    b = np.sin(2.3 * z + 1.3 * np.sin(0.5 * y)) * np.sin(1.9 * x - 0.7 * y)
    return (0.65 * a + 0.35 * b).astype(np.float32)


def shade(depth_mm: np.ndarray, cos_incidence: np.ndarray, texture: np.ndarray, radius_norm: np.ndarray,
          style: Shading = Shading()) -> np.ndarray:
    """Colour of hit pixels lit from the tip, float32 RGB in [0, 1], shape (H, 3).

    Parameters
    ----------
    depth_mm : ndarray, shape (H,)
        Distance from the tip (light and eye) to the hit.
    cos_incidence : ndarray, shape (H,)
        Cosine between the (shading) normal and the direction back to the tip.
    texture : ndarray, shape (H,)
        Mucosa texture value in about [-1, 1] (modulates the albedo).
    radius_norm : ndarray, shape (H,)
        Pixel distance from the image centre / aperture radius.
    """
    r = depth_mm.astype(np.float32)
    if style.exposure_mm is None:
        # Auto exposure on the nearer third of the view, like a scope's video processor.
        ref = float(np.percentile(r, 30)) if len(r) else 10.0
        ref = max(ref, 2.0)
    else:
        ref = float(style.exposure_mm)
    cosi = np.clip(cos_incidence, 0.0, 1.0).astype(np.float32)
    irradiance = (ref * ref) / (r * r + 1.0)
    vig = 1.0 - style.vignetting * radius_norm.astype(np.float32) ** 2.5
    albedo = np.asarray(style.albedo, np.float32)[None, :]
    if style.texture:
        albedo = albedo * (1.0 + style.texture * texture[:, None] * np.array([0.6, 1.4, 1.4], np.float32))
    diffuse = albedo * (0.08 + 0.92 * cosi)[:, None]
    # Broad sheen plus small sharp glints of the wet mucosa (the texture breaks them up like real films).
    # Clamp the bases so the powers never reach float32 subnormals (10x slower); the floors add < 1e-8.
    c40 = np.maximum(cosi, np.float32(0.6)) ** np.float32(style.shininess)
    glint = np.maximum(cosi, np.float32(0.9)) ** np.float32(6 * style.shininess)
    if style.texture:
        glint *= np.clip(1.0 + 2.0 * texture, 0.0, None)
    spec = style.specular * (c40 + 1.5 * glint)
    radiance = (diffuse + spec[:, None]) * (irradiance * vig)[:, None]
    # Soft shoulder instead of hard clipping (highlights roll off to white).
    rgb = 1.0 - np.exp(-1.6 * radiance)
    # Soft edge of the field stop over the last ~1.5 % of the radius.
    edge = np.clip((1.0 - radius_norm.astype(np.float32)) / 0.015, 0.0, 1.0)
    return rgb * edge[:, None]


def render_view(scene, pose, intrinsics: CameraIntrinsics | None = None, *, shade_image: bool = True,
                style: Shading = Shading()) -> EndoscopeView:
    """Render the endoscope view from a pose.

    Parameters
    ----------
    scene : RayCaster, Anatomy, AirwayWall, trimesh.Trimesh or dict of meshes
        What to look at (an anatomy is rendered through its airway wall; the
        caster is built once per object and cached).
    pose : ScopePose or ndarray, shape (4, 4)
        Scope pose, or directly ``world_T_camera`` (OpenCV camera frame).
    intrinsics : CameraIntrinsics, optional
        Default :meth:`CameraIntrinsics.default`.
    shade_image : bool
        Compute the colour image (skip for geometry-only renders).

    Returns
    -------
    EndoscopeView
    """
    caster = caster_for(scene)
    K = intrinsics or CameraIntrinsics.default()
    pose = as_pose(pose)
    p_tip, d_world, fh = caster.camera_hits(pose.world_T_camera, K.pixel_rays(), barycentric=shade_image)

    H, W = K.height, K.width
    every = len(fh.ray) == len(d_world)  # inside the head, usually every aperture ray hits
    idx = K.pixel_index if every else np.take(K.pixel_index, fh.ray)  # flat pixel index of each hit
    d_hit = d_world if every else np.take(d_world, fh.ray, axis=0)
    t32 = fh.distance_mm.astype(np.float32)
    depth = np.full(H * W, np.nan, np.float32)
    depth[idx] = t32
    point = np.full((H * W, 3), np.nan, np.float32)
    point[idx] = p_tip + fh.distance_mm[:, None] * d_hit
    normal = np.full((H * W, 3), np.nan, np.float32)
    normal[idx] = np.take(caster.face_normals, fh.face, axis=0)
    structure = np.full(H * W, -1, np.int16)
    structure[idx] = np.take(caster.face_structure, fh.face)
    face = np.full(H * W, -1, np.int32)
    face[idx] = fh.face

    color = None
    if shade_image:
        ns, tex = _interpolate(caster, fh.face, fh.bary_uv)
        # |cos|: a back face seen through a hole is lit from the tip too.
        cosi = np.abs(np.einsum("ij,ij->i", ns, d_hit.astype(np.float32)))
        rho = K.pixel_radius_norm if every else np.take(K.pixel_radius_norm, fh.ray)
        rgb = shade(t32, cosi, tex, rho, style)
        color = np.zeros((H * W, 3), np.uint8)
        np.sqrt(rgb, out=rgb)  # ~gamma 2
        rgb *= 255.0
        rgb += 0.5
        color[idx] = rgb.astype(np.uint8)
        color = color.reshape(H, W, 3)
    return EndoscopeView(pose, K, tuple(caster.keys), depth.reshape(H, W), point.reshape(H, W, 3),
                         normal.reshape(H, W, 3), structure.reshape(H, W), face.reshape(H, W), color)


# ------------------------------------------------------------------- labels
def structure_colors(keys) -> np.ndarray:
    """One distinct RGB colour per structure key (by structure name, so both sides match), uint8 shape (K, 3)."""
    from matplotlib import colormaps

    from endonav.anatomy.ontology import parse_structure_key

    cmap = colormaps["tab20"]
    names = []
    for k in keys:
        try:
            names.append(parse_structure_key(k)[0])
        except Exception:
            names.append(k)
    order = sorted(set(names))
    return np.array([np.array(cmap(order.index(n) % 20)[:3]) * 255 for n in names], dtype=np.uint8).reshape(-1, 3)


def label_overlay(view: EndoscopeView, alpha: float = 0.45) -> np.ndarray:
    """Colour image blended with structure colours, uint8 shape (H, W, 3)."""
    pal = structure_colors(view.keys).astype(np.float32)
    base = view.color.astype(np.float32)
    s = view.structure
    out = base.copy()
    m = s >= 0
    out[m] = (1 - alpha) * base[m] + alpha * pal[s[m]]
    # Outline structure boundaries so neighbouring regions stay distinct.
    edge = np.zeros_like(m)
    edge[:-1] |= (s[:-1] != s[1:]) & m[:-1] & m[1:]
    edge[:, :-1] |= (s[:, :-1] != s[:, 1:]) & m[:, :-1] & m[:, 1:]
    out[edge] = 255
    return out.astype(np.uint8)


def _with_legend(img, view: EndoscopeView):
    """Image with a legend panel on the right listing the structures in view (largest first)."""
    from PIL import Image, ImageDraw, ImageFont

    frac = view.pixel_fraction()
    shown = [k for k, _ in sorted(frac.items(), key=lambda kv: -kv[1]) if k != "none"]
    pal = structure_colors(view.keys)
    size = max(10, img.height // 22)
    try:
        font = ImageFont.load_default(size=size)
    except TypeError:  # old Pillow without sized default font
        font = ImageFont.load_default()
    line = int(size * 1.5)
    width = int(size * 16)
    panel = Image.new("RGB", (img.width + width, max(img.height, line * (len(shown) + 1))), (0, 0, 0))
    panel.paste(img, (0, 0))
    draw = ImageDraw.Draw(panel)
    for i, k in enumerate(shown):
        y = size // 2 + i * line
        c = tuple(int(v) for v in pal[view.keys.index(k)])
        draw.rectangle([img.width + 6, y, img.width + 6 + size, y + size], fill=c)
        pct = f"{100 * frac[k]:.0f}%" if frac[k] >= 0.005 else "<1%"
        draw.text((img.width + 12 + size, y - 1), f"{k.replace('_', ' ')} {pct}",
                  fill=(235, 235, 235), font=font)
    return panel

