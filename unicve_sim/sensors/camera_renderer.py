"""All of the bus's cameras rendered off-screen in one pass: RGB, metric depth and semantic segmentation.

On Mesa's llvmpipe (the CPU OpenGL this project renders with) a frame's cost is dominated by
per-render and per-primitive work, not by pixels. Seven ``mujoco.Renderer`` calls a step pay that
seven times over, each with its own synchronising read-back. This renderer instead keeps one GL
context, one ``MjrContext`` and one off-screen framebuffer with a tile (viewport) per camera:

1. ``mjv_updateScene`` once per step (static and dynamic geoms only, no decor);
2. per camera only ``mjv_updateCamera`` (moves the eye), the camera's own near/far clip planes
   written into the scene's GL camera, the headlight re-placed at the eye (``mjv_makeLights``), the
   geoms outside this camera's frustum skipped (mjr_render has no culling of its own, and each camera
   sees a fraction of the town), and ``mjr_render`` into the camera's tile;
3. one ``mjr_readPixels`` of the used part of the framebuffer per pass, then numpy slicing.

Its ``MjrContext`` is built from a private copy of the model with sensor-grade settings: no shadows,
no multisampling, coarse tessellation (box faces as one quad instead of 4x4, 12 slices for round
geoms) and planes drawn as a few large quads (MuJoCo draws an infinite plane as a 200 x 200 grid, and
a finite one at its third size as grid spacing: ~2 ms a view). Reflections, fog and haze are off; the
skybox stays (no measurable cost: 23.7 vs 24.7 ms a seven-camera set on the route). Hidden groups (4
collision proxies, 5 debug) and all sites are never drawn. The physics model itself is not modified. A tile equals what ``mujoco.Renderer`` renders for that camera with the same
settings (the tests check it), culling changes no pixel.

Depth comes from the same pass as RGB when both are asked for (otherwise from the flat segmentation
pass) and is linearised with each camera's own ``znear``/``zfar`` (MuJoCo renders reverse-Z);
semi-transparent geoms (0 < alpha < 1) write no depth in the lit pass, so only they can read
differently between the two. Segmentation is a flat-colour pass whose colours are MuJoCo segment ids,
mapped to geom ids and then to ``unicve_sim.constants.Semantic`` classes; fully transparent geoms
(alpha 0, e.g. a collision hull left in a visible group) label nothing.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any, Self

import mujoco
import numpy as np

from unicve_sim.constants import (
    CONTROL_TIMESTEP,
    GROUP_DEBUG,
    GROUP_PROXY,
    PHYSICS_TIMESTEP,
    Semantic,
    semantic_of_geom_name,
)
from unicve_sim.sensors.cameras import CameraSpec, resolve_camera_id, validate_rig

#: What a camera can produce: uint8 (H, W, 3) colour; float32 (H, W) metres along the optical axis;
#: uint8 (H, W) Semantic class; int32 (H, W) MuJoCo geom id (-1 where no geom was hit).
MODES: tuple[str, ...] = ("rgb", "depth", "segmentation", "geom_id")

_NO_GEOM = -1
_GEOM_NONE = int(mujoco.mjtGeom.mjGEOM_NONE)


@dataclasses.dataclass(frozen=True)
class RenderQuality:
    """Sensor-path render settings (applied to the renderer's private model copy).

    ``plane_grid`` is the smallest render grid spacing (m) a plane geom keeps. MuJoCo draws an infinite
    plane as a 200 x 200 grid of quads (~2 ms a view on llvmpipe); the sensor path draws it instead as
    a finite square of half-size ``plane_extent`` (m) around the plane's origin, which must exceed the
    distance the bus strays from the arena origin plus the cameras' reach. ``geomgroup`` says which geom
    groups are drawn (groups 4 and 5 must stay hidden: collision proxies and debug markers).
    """

    numquads: int = 1
    numslices: int = 12
    numstacks: int = 6
    plane_grid: float = 100.0
    plane_extent: float = 2000.0
    geomgroup: tuple[int, int, int, int, int, int] = (1, 1, 1, 1, 0, 0)
    textures: bool = True

    def __post_init__(self) -> None:
        for field, low in (("numquads", 1), ("numslices", 3), ("numstacks", 2)):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"RenderQuality.{field} must be an int >= {low}, got {value!r}")
        for field in ("plane_grid", "plane_extent"):
            value = getattr(self, field)
            if not (isinstance(value, (int, float, np.floating)) and math.isfinite(value) and value > 0):
                raise ValueError(f"RenderQuality.{field} must be a positive number, got {value!r}")
        groups = tuple(int(g) for g in self.geomgroup)
        if len(groups) != 6 or any(g not in (0, 1) for g in groups):
            raise ValueError(f"RenderQuality.geomgroup must be six 0/1 flags, got {self.geomgroup!r}")
        if groups[GROUP_PROXY] or groups[GROUP_DEBUG]:
            raise ValueError(f"geom groups {GROUP_PROXY} and {GROUP_DEBUG} are never rendered by sensors, "
                             f"got geomgroup={self.geomgroup!r}")
        object.__setattr__(self, "geomgroup", groups)


@dataclasses.dataclass(frozen=True)
class _Tile:
    camera_id: int
    left: int
    bottom: int
    width: int
    height: int


def _model_and_data(obj: Any) -> tuple[mujoco.MjModel, mujoco.MjData | None]:
    """(MjModel, MjData or None) from a dm_control Physics, an (MjModel, MjData) pair or an MjModel."""
    if isinstance(obj, mujoco.MjModel):
        return obj, None
    if isinstance(obj, tuple) and len(obj) == 2 and isinstance(obj[0], mujoco.MjModel):
        return obj[0], obj[1]
    model = getattr(getattr(obj, "model", None), "ptr", None)
    data = getattr(getattr(obj, "data", None), "ptr", None)
    if isinstance(model, mujoco.MjModel) and isinstance(data, mujoco.MjData):
        return model, data
    raise ValueError(f"expected a dm_control Physics, (MjModel, MjData) or MjModel, got {type(obj).__name__}")


def _data_of(obj: Any) -> mujoco.MjData:
    if isinstance(obj, mujoco.MjData):
        return obj
    _, data = _model_and_data(obj)
    if data is None:
        raise ValueError(f"need MjData (or a Physics) to render, got {type(obj).__name__}")
    return data


def _pack_tiles(sizes: Sequence[tuple[int, int]]) -> tuple[list[tuple[int, int]], int, int]:
    """Shelf-pack (w, h) tiles into a roughly square buffer; returns (left, bottom) per tile and size."""
    area = sum(w * h for w, h in sizes)
    row_limit = max(max(w for w, _ in sizes), math.ceil(math.sqrt(area)))
    places, x, y, shelf_h, buf_w = [], 0, 0, 0, 0
    for w, h in sizes:
        if x > 0 and x + w > row_limit:
            y += shelf_h
            x, shelf_h = 0, 0
        places.append((x, y))
        x += w
        shelf_h = max(shelf_h, h)
        buf_w = max(buf_w, x)
    return places, buf_w, y + shelf_h


def semantic_table(model: mujoco.MjModel) -> np.ndarray:
    """uint8 Semantic class per geom id, with one extra last entry (NONE) that index -1 selects."""
    table = np.zeros(model.ngeom + 1, dtype=np.uint8)
    for i in range(model.ngeom):
        table[i] = int(semantic_of_geom_name(model.geom(i).name))
    table[-1] = int(Semantic.NONE)
    return table


class CameraRenderer:
    """Renders a camera rig of one model, all views in one framebuffer, one read-back per pass.

    ``physics_or_model_data`` is a dm_control Physics, an ``(MjModel, MjData)`` pair or an MjModel;
    the rig's cameras must exist in the model (by name, or as ``prefix/name`` after attachment) with
    the spec's ``fovy``. ``render`` reads MjData as it is: call it after ``mj_forward`` (dm_control's
    ``physics.step`` leaves the kinematics current).
    """

    def __init__(self, physics_or_model_data: Any, rig: Iterable[CameraSpec], modes: Sequence[str] = ("rgb",),
                 *, quality: RenderQuality = RenderQuality(), frustum_culling: bool = True) -> None:
        self._gl_context: Any = None
        self._mjr_context: Any = None
        model, _ = _model_and_data(physics_or_model_data)
        self._model = model
        self._rig = validate_rig(rig)
        modes = tuple(modes)
        if not modes:
            raise ValueError("modes is empty: ask for at least one of " + ", ".join(MODES))
        for m in modes:
            if m not in MODES:
                raise ValueError(f"unknown camera mode {m!r}; expected one of {MODES}")
        if len(set(modes)) != len(modes):
            raise ValueError(f"camera modes repeat: {modes}")
        if not isinstance(quality, RenderQuality):
            raise ValueError(f"quality must be a RenderQuality, got {quality!r}")
        self._modes = modes
        self._quality = quality
        self._frustum_culling = bool(frustum_culling)
        self._headlight = bool(model.vis.headlight.active)

        ids = []
        for spec in self._rig:
            cid = resolve_camera_id(model, spec.name)
            if int(model.cam_projection[cid]) != int(mujoco.mjtProjection.mjPROJ_PERSPECTIVE):
                raise ValueError(f"camera {spec.name!r} is orthographic; the rig models pinhole cameras")
            if abs(float(model.cam_fovy[cid]) - spec.fovy_deg) > 1e-4:
                raise ValueError(f"camera {spec.name!r} has fovy {float(model.cam_fovy[cid])} in the model "
                                 f"but {spec.fovy_deg} in its spec: attach it with attach_cameras")
            if np.any(np.asarray(model.cam_sensorsize[cid]) > 0):
                raise ValueError(f"camera {spec.name!r} uses sensorsize/focal intrinsics; the rig is fovy-based")
            ids.append(cid)
        places, buf_w, buf_h = _pack_tiles([(s.width, s.height) for s in self._rig])
        self._tiles = {s.name: _Tile(cid, left, bottom, s.width, s.height)
                       for s, cid, (left, bottom) in zip(self._rig, ids, places)}
        self._specs = {s.name: s for s in self._rig}
        self._buffer_size = (buf_w, buf_h)

        # Private copy of the model carrying the sensor-path render settings.
        gl_model = copy.copy(model)
        q = gl_model.vis.quality
        q.shadowsize = 0
        q.offsamples = 0
        q.numquads = quality.numquads
        q.numslices = quality.numslices
        q.numstacks = quality.numstacks
        gl_model.vis.global_.offwidth = buf_w
        gl_model.vis.global_.offheight = buf_h
        planes = np.flatnonzero(gl_model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)
        size = gl_model.geom_size[planes]
        size[:, :2] = np.where(size[:, :2] > 0, size[:, :2], quality.plane_extent)
        size[:, 2] = np.maximum(size[:, 2], quality.plane_grid)
        gl_model.geom_size[planes] = size
        self._gl_model = gl_model

        self._gl_context = mujoco.GLContext(buf_w, buf_h)
        self._gl_context.make_current()
        self._mjr_context = mujoco.MjrContext(gl_model, mujoco.mjtFontScale.mjFONTSCALE_50)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr_context)
        self._mjr_context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR

        self._scene = mujoco.MjvScene(model, maxgeom=max(model.ngeom + 64, 256))
        for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_FOG", "mjRND_HAZE",
                     "mjRND_WIREFRAME", "mjRND_ADDITIVE", "mjRND_SEGMENT", "mjRND_IDCOLOR"):
            self._scene.flags[getattr(mujoco.mjtRndFlag, flag)] = 0
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = quality.geomgroup
        self._option.sitegroup[:] = 0
        self._option.tendongroup[:] = 0
        self._option.flexgroup[:] = 0
        for flag in mujoco.mjtVisFlag.__members__:
            if flag in ("mjNVISFLAG",):
                continue
            keep = {"mjVIS_TEXTURE": quality.textures, "mjVIS_STATIC": True, "mjVIS_SKIN": True,
                    "mjVIS_FLEXSKIN": True}
            self._option.flags[getattr(mujoco.mjtVisFlag, flag)] = int(keep.get(flag, False))
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = ids[0]
        self._catmask = int(mujoco.mjtCatBit.mjCAT_STATIC) | int(mujoco.mjtCatBit.mjCAT_DYNAMIC)
        self._rects = {n: mujoco.MjrRect(t.left, t.bottom, t.width, t.height) for n, t in self._tiles.items()}

        self._rgb = np.empty((buf_h, buf_w, 3), dtype=np.uint8)
        self._ids = np.empty((buf_h, buf_w, 3), dtype=np.uint8)
        self._depth = np.empty((buf_h, buf_w), dtype=np.float32)
        self._semantic = semantic_table(model)

    # ------------------------------------------------------------------------------------ properties
    @property
    def rig(self) -> tuple[CameraSpec, ...]:
        return self._rig

    @property
    def modes(self) -> tuple[str, ...]:
        return self._modes

    @property
    def model(self) -> mujoco.MjModel:
        return self._model

    @property
    def buffer_size(self) -> tuple[int, int]:
        """(width, height) of the shared off-screen framebuffer holding every camera's tile."""
        return self._buffer_size

    # ------------------------------------------------------------------------------------- rendering
    def render(self, physics: Any, cameras: Sequence[str] | None = None) -> dict[str, dict[str, np.ndarray]]:
        """Render ``cameras`` (default: the whole rig) from the current MjData, every mode asked for.

        Returns ``{camera_name: {mode: array}}``; arrays are fresh (not views of internal buffers).
        """
        if self._mjr_context is None:
            raise RuntimeError("CameraRenderer.render called after close()")
        data = _data_of(physics)
        if not isinstance(physics, mujoco.MjData) and _model_and_data(physics)[0] is not self._model:
            raise ValueError("physics holds a different MjModel than this renderer was built for")
        names = list(self._tiles) if cameras is None else list(cameras)
        for n in names:
            if n not in self._tiles:
                raise ValueError(f"camera {n!r} is not in this renderer's rig {tuple(self._tiles)}")
        if not names:
            return {}

        self._gl_context.make_current()
        scn = self._scene
        mujoco.mjv_updateScene(self._model, data, self._option, None, self._camera, self._catmask, scn)

        want = set(self._modes)
        lit = "rgb" in want
        seg = bool(want & {"segmentation", "geom_id"}) or ("depth" in want and not lit)
        used_h = max(self._tiles[n].bottom + self._tiles[n].height for n in names)
        used_w = self._buffer_size[0]
        read_rect = mujoco.MjrRect(0, 0, used_w, used_h)
        out: dict[str, dict[str, np.ndarray]] = {n: {} for n in names}
        depth_done = False

        if lit:
            self._set_pass(segment=False)
            self._draw(data, names)
            depth = self._depth[:used_h] if "depth" in want else None
            mujoco.mjr_readPixels(self._rgb[:used_h], depth, read_rect, self._mjr_context)
            for n in names:
                out[n]["rgb"] = self._tile_of(self._rgb, n)
            depth_done = depth is not None
        if seg:
            seg_to_geom = self._segment_table()
            self._set_pass(segment=True)
            try:
                self._draw(data, names)
            finally:
                self._set_pass(segment=False)
            labels = bool(want & {"segmentation", "geom_id"})
            depth = self._depth[:used_h] if ("depth" in want and not depth_done) else None
            ids = self._ids[:used_h] if labels else None
            mujoco.mjr_readPixels(ids, depth, read_rect, self._mjr_context)
            depth_done = depth_done or depth is not None
            for n in names if labels else ():
                tile = self._tile_of(self._ids, n).astype(np.int32)
                segid = tile[..., 0] | (tile[..., 1] << 8) | (tile[..., 2] << 16)
                geom = seg_to_geom.take(segid, mode="raise")
                if "geom_id" in want:
                    out[n]["geom_id"] = geom
                if "segmentation" in want:
                    out[n]["segmentation"] = self._semantic.take(geom)
        if depth_done:
            for n in names:
                spec = self._specs[n]
                out[n]["depth"] = _linear_depth(self._tile_of(self._depth, n), spec.znear, spec.zfar)
        return out

    def _tile_of(self, buf: np.ndarray, name: str) -> np.ndarray:
        t = self._tiles[name]
        # OpenGL rows run bottom-up: flip to the image convention (row 0 at the top).
        return np.ascontiguousarray(buf[t.bottom:t.bottom + t.height, t.left:t.left + t.width][::-1])

    def _set_pass(self, segment: bool) -> None:
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = int(segment)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = int(segment)

    def _draw(self, data: mujoco.MjData, names: Sequence[str]) -> None:
        """Render each camera into its tile; geoms outside a camera's frustum are skipped for it.

        mjr_render has no culling of its own and every geom costs a few microseconds of vertex work
        per view on llvmpipe, while each of the seven cameras sees only a fraction of the town. A
        skipped geom gets type mjGEOM_NONE for that view (renderGeom draws nothing for it) and its
        type back afterwards, so the pixels are exactly those of the unculled render.
        """
        scn, cam, con = self._scene, self._camera, self._mjr_context
        geoms = scn.geoms[:scn.ngeom]
        culling = self._frustum_culling and len(geoms) > 0
        if culling:
            types = np.fromiter((g.type for g in geoms), dtype=np.int64, count=len(geoms))
            centres = np.array([g.pos for g in geoms], dtype=np.float64).reshape(-1, 3)
            radius = np.fromiter((g.modelrbound for g in geoms), dtype=np.float64, count=len(geoms))
            # Planes, and anything without a bound, are always drawn.
            radius = np.where((types == int(mujoco.mjtGeom.mjGEOM_PLANE)) | (radius <= 0), np.inf, radius)
            radius = radius * 1.01 + 0.01
            shown = np.ones(len(geoms), dtype=bool)
        try:
            for n in names:
                tile, spec = self._tiles[n], self._specs[n]
                cam.fixedcamid = tile.camera_id
                mujoco.mjv_updateCamera(self._model, data, cam, scn)
                for glcam in scn.camera:
                    # Per-camera clip planes: scale the frustum so the field of view is unchanged.
                    scale = spec.znear / glcam.frustum_near
                    glcam.frustum_top *= scale
                    glcam.frustum_bottom *= scale
                    glcam.frustum_center *= scale
                    glcam.frustum_width *= scale
                    glcam.frustum_near = spec.znear
                    glcam.frustum_far = spec.zfar
                if self._headlight:
                    # The headlight rides with the eye: re-place it for this view.
                    mujoco.mjv_makeLights(self._model, data, scn)
                if culling:
                    visible = _in_frustum(scn.camera[0], tile.width / tile.height, centres, radius)
                    for i in np.flatnonzero(visible != shown):
                        geoms[i].type = int(types[i]) if visible[i] else _GEOM_NONE
                    shown = visible
                mujoco.mjr_render(self._rects[n], scn, con)
        finally:
            if culling:
                for i in np.flatnonzero(~shown):
                    geoms[i].type = int(types[i])

    def _segment_table(self) -> np.ndarray:
        """Geom id per (segment id + 1) of the current scene; index 0 (background) maps to -1.

        Invisible geoms (alpha 0, e.g. a collision hull left in a visible group) are removed from the
        segmentation pass, so they do not label pixels that RGB shows as something else.
        """
        scn = self._scene
        table = np.full(scn.ngeom + 1, _NO_GEOM, dtype=np.int32)
        geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)
        for g in scn.geoms[:scn.ngeom]:
            if g.segid < 0:
                continue
            if g.rgba[3] <= 0.0:
                g.segid = -1
                continue
            if g.objtype == geom_type:
                table[g.segid + 1] = g.objid
        return table

    # ----------------------------------------------------------------------------------- lifecycle
    def close(self) -> None:
        """Free the GL resources (idempotent)."""
        if self._mjr_context is not None:
            if self._gl_context is not None:
                self._gl_context.make_current()
            self._mjr_context.free()
            self._mjr_context = None
        if self._gl_context is not None:
            self._gl_context.free()
            self._gl_context = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # At interpreter shutdown GL may already be torn down; nothing is left to free then.
        with contextlib.suppress(Exception):
            self.close()


def _in_frustum(glcam: Any, aspect: float, centres: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Which bounding spheres intersect the view frustum of an mjvGLCamera (conservative test)."""
    forward = np.asarray(glcam.forward, dtype=np.float64)
    up = np.asarray(glcam.up, dtype=np.float64)
    right = np.cross(forward, up)
    rel = centres - np.asarray(glcam.pos, dtype=np.float64)
    z = rel @ forward
    x = rel @ right
    y = rel @ up
    near = glcam.frustum_near
    half_h = 0.5 * (glcam.frustum_top - glcam.frustum_bottom)
    if glcam.frustum_width > 0:
        half_w = 0.5 * glcam.frustum_width
    else:
        half_w = aspect * half_h
    # Half-angle tangents, widened to cover an off-centre frustum symmetrically.
    ty = max(abs(glcam.frustum_top), abs(glcam.frustum_bottom)) / near
    tx = (abs(glcam.frustum_center) + half_w) / near
    keep = (z > near - radius) & (z < glcam.frustum_far + radius)
    keep &= (np.abs(x) - z * tx) <= radius * math.sqrt(1.0 + tx * tx)
    keep &= (np.abs(y) - z * ty) <= radius * math.sqrt(1.0 + ty * ty)
    return keep


def _linear_depth(window_depth: np.ndarray, znear: float, zfar: float) -> np.ndarray:
    """Metric depth from MuJoCo's reverse-Z window depth (1 at znear, 0 at zfar).

    MuJoCo's projection maps eye depth z to w = n (f - z) / (z (f - n)); inverted, z = f n / (w (f - n) + n).
    Pixels where nothing was hit keep w = 0 and read ``zfar``.
    """
    # float32 throughout: the buffer itself is float32 and every term is positive (no cancellation).
    w = np.asarray(window_depth, dtype=np.float32)
    return np.float32(zfar * znear) / (w * np.float32(zfar - znear) + np.float32(znear))


# ------------------------------------------------------------------------------ composer observables
class CameraFrameCache:
    """Renders the due cameras once per physics state and serves every camera observable from it.

    Composer calls one observable per camera and mode; without a shared cache each call would render
    the whole rig again. The cache key is the MjData identity, the simulation time and the generalised
    and mocap positions, so a reset to t = 0 is never served a stale frame. At a new state it renders,
    in one pass, every camera whose period divides the current time (and any camera asked for that is
    not due, so an off-schedule request still gets a current image).
    """

    def __init__(self, rig: Iterable[CameraSpec], modes: Sequence[str] = ("rgb",), *,
                 quality: RenderQuality = RenderQuality()) -> None:
        self._rig = validate_rig(rig)
        self._modes = tuple(modes)
        for m in self._modes:
            if m not in MODES:
                raise ValueError(f"unknown camera mode {m!r}; expected one of {MODES}")
        self._quality = quality
        self._renderer: CameraRenderer | None = None
        self._key: tuple | None = None
        self._frames: dict[str, dict[str, np.ndarray]] = {}
        self.renders = 0

    @property
    def rig(self) -> tuple[CameraSpec, ...]:
        return self._rig

    @property
    def modes(self) -> tuple[str, ...]:
        return self._modes

    def _renderer_for(self, physics: Any) -> CameraRenderer:
        model, _ = _model_and_data(physics)
        if self._renderer is None or self._renderer.model is not model:
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = CameraRenderer(physics, self._rig, self._modes, quality=self._quality)
            self._key = None
        return self._renderer

    @staticmethod
    def _state_key(data: mujoco.MjData) -> tuple:
        return (id(data), float(data.time), hash(data.qpos.tobytes()), hash(data.mocap_pos.tobytes()),
                hash(data.mocap_quat.tobytes()))

    def get(self, physics: Any, camera: str, mode: str) -> np.ndarray:
        """The ``mode`` image of ``camera`` at the physics' current state."""
        if mode not in self._modes:
            raise ValueError(f"mode {mode!r} was not requested from this cache (modes={self._modes})")
        renderer = self._renderer_for(physics)
        data = _data_of(physics)
        key = self._state_key(data)
        if key != self._key:
            self._key = key
            t = float(data.time)
            due = [s.name for s in self._rig if abs(t * s.rate_hz - round(t * s.rate_hz)) < 1e-6]
            if camera not in due:
                due.append(camera)
            self._frames = renderer.render(physics, due)
            self.renders += 1
        elif camera not in self._frames:
            self._frames.update(renderer.render(physics, [camera]))
            self.renders += 1
        return self._frames[camera][mode]

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def camera_observables(cache: CameraFrameCache, *, physics_timestep: float = PHYSICS_TIMESTEP,
                       control_timestep: float = CONTROL_TIMESTEP,
                       prefix: str = "camera") -> dict[str, Any]:
    """Composer ``Generic`` observables ``{prefix}_{camera}_{mode}``, all served from one ``cache``.

    A camera whose period is a whole number of control steps (or divides one) is updated on the
    control-step schedule; otherwise it gets ``update_interval`` = its period in physics steps.
    """
    from dm_control.composer.observation import observable

    if not (physics_timestep > 0 and control_timestep >= physics_timestep):
        raise ValueError(f"need 0 < physics_timestep <= control_timestep, got {physics_timestep!r}, "
                         f"{control_timestep!r}")
    steps_per_control = round(control_timestep / physics_timestep)
    out: dict[str, Any] = {}
    for spec in cache.rig:
        period_steps = (1.0 / spec.rate_hz) / physics_timestep
        interval = round(period_steps)
        if interval < 1 or abs(period_steps - interval) > 1e-6:
            raise ValueError(f"camera {spec.name!r} rate {spec.rate_hz} Hz is not a whole number of "
                             f"{physics_timestep} s physics steps")
        if interval <= steps_per_control and steps_per_control % interval == 0:
            interval = 1  # composer's default schedule: observed once, at the end of the control step
        for mode in cache.modes:
            out[f"{prefix}_{spec.name}_{mode}"] = observable.Generic(
                _reader(cache, spec.name, mode), update_interval=interval)
    return out


def _reader(cache: CameraFrameCache, camera: str, mode: str) -> Callable[[Any], np.ndarray]:
    def read(physics: Any) -> np.ndarray:
        return cache.get(physics, camera, mode)

    read.__name__ = f"{camera}_{mode}"
    return read
