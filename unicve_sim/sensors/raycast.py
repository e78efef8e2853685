"""Ray casting against a MuJoCo scene: the ``mj_multiRay`` reference and a fast Embree backend.

Both backends answer one question for a :class:`RayPattern` (fans of rays fixed in their units' frames,
one origin per unit) posed in the world: the distance to, and the id of, the first geom each ray meets
within its unit's range, among the geoms a LiDAR may see. Geoms are filtered the way ``mj_ray`` filters
them (geom group mask with groups clamped to 0..5, fully transparent geoms left out), so the two can be
swapped and held against each other.

The world is read from ``MjData.geom_xpos`` / ``geom_xmat``. Those are only current after ``mj_forward``
or ``mj_kinematics`` (dm_control's ``Physics.step`` ends with ``mj_step1``, which computes them): after
writing ``qpos`` by hand, run kinematics before casting or the rays see the previous pose.
"""

from __future__ import annotations

import abc
import itertools
import time
from collections.abc import Sequence
from typing import NamedTuple

import mujoco
import numpy as np

from unicve_sim.constants import LIDAR_GEOMGROUP

_GEOM = mujoco.mjtGeom
_N_GROUPS = 6


class RayHits(NamedTuple):
    """First hits of a ray batch: ``dist`` (N,) float32 metres (inf on a miss), ``geom`` (N,) int32 (-1)."""

    dist: np.ndarray
    geom: np.ndarray


def geomgroup_mask(geomgroup: Sequence[int]) -> np.ndarray:
    """The 6 group flags as MuJoCo's ray functions take them (uint8), checked."""
    mask = np.asarray(geomgroup)
    if mask.shape != (_N_GROUPS,) or not np.all(np.isin(mask, (0, 1))):
        raise ValueError(f"geomgroup must be {_N_GROUPS} flags of 0 or 1, got {geomgroup!r}")
    return mask.astype(np.uint8)


def ray_visible_geoms(model: mujoco.MjModel, geomgroup: Sequence[int] = LIDAR_GEOMGROUP) -> np.ndarray:
    """Boolean (ngeom,) mask of geoms a ray may hit: the filter ``mj_ray`` applies, as one array.

    A geom is left out when its (clamped) group is masked, or when it is fully transparent (geom rgba
    alpha 0 without a material, or a material with alpha 0), exactly as in MuJoCo's ray code.
    """
    mask = geomgroup_mask(geomgroup)
    group = np.clip(model.geom_group, 0, _N_GROUPS - 1)
    visible = mask[group].astype(bool)
    matid = model.geom_matid
    alpha = np.where(matid >= 0, model.mat_rgba[np.maximum(matid, 0), 3] if model.nmat else 1.0,
                     model.geom_rgba[:, 3])
    return visible & (alpha != 0)


class RayPattern:
    """Ray fans of several units, each fixed in its unit's frame: what a LiDAR suite casts every scan.

    ``directions[u]`` is an (n_u, 3) array of unit vectors in unit ``u``'s frame, ``max_range[u]`` its
    range. Rays are split into runs of ``chunk`` consecutive rays, each bounded by a cone (mean direction
    and spread) computed once here, so a backend can cull whole runs against moving geoms cheaply.
    """

    def __init__(self, directions: Sequence[np.ndarray], max_range: Sequence[float], chunk: int = 32) -> None:
        dirs = [np.asarray(d, dtype=np.float64) for d in directions]
        if not dirs:
            raise ValueError("directions must hold at least one unit's rays")
        for u, d in enumerate(dirs):
            if d.ndim != 2 or d.shape[1] != 3 or not len(d):
                raise ValueError(f"directions[{u}] must have shape (n, 3) with n > 0, got {d.shape}")
            if not np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6):
                raise ValueError(f"directions[{u}] must be unit vectors")
        rng = np.asarray(max_range, dtype=np.float64)
        if rng.shape != (len(dirs),) or not np.all(np.isfinite(rng)) or not np.all(rng > 0):
            raise ValueError(f"max_range must be {len(dirs)} positive finite ranges, got {max_range!r}")
        if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
            raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
        self.n_units = len(dirs)
        self.local = np.concatenate(dirs)
        self.counts = np.array([len(d) for d in dirs], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.counts)])
        self.max_range = rng
        self.n_rays = int(self.counts.sum())
        # Chunk cones: chunks never straddle two units.
        starts, units = [], []
        for u in range(self.n_units):
            st = np.arange(self.offsets[u], self.offsets[u + 1], chunk)
            starts.append(st)
            units.append(np.full(len(st), u))
        self.chunk_start = np.concatenate(starts)
        self.chunk_unit = np.concatenate(units)
        self.chunk_len = np.diff(np.append(self.chunk_start, self.n_rays))
        mean = np.add.reduceat(self.local, self.chunk_start, axis=0)
        mean /= np.linalg.norm(mean, axis=1, keepdims=True)
        cos_spread = np.minimum.reduceat(
            np.einsum("ij,ij->i", self.local, np.repeat(mean, self.chunk_len, axis=0)), self.chunk_start)
        self.chunk_mean = mean
        self.chunk_spread = np.arccos(np.clip(cos_spread, -1.0, 1.0)) + 1e-6
        self.unit_chunks = [np.flatnonzero(self.chunk_unit == u) for u in range(self.n_units)]


def _chunk_rays(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Ray indices of the chunks starting at ``starts`` with ``lengths`` rays each, in order."""
    before = np.cumsum(lengths) - lengths  # rays of earlier chunks in the output
    return np.repeat(starts - before, lengths) + np.arange(int(lengths.sum()))


class RayCaster(abc.ABC):
    """First-hit ray casting for one compiled model."""

    name: str = "abstract"

    def __init__(self, model: mujoco.MjModel, geomgroup: Sequence[int] = LIDAR_GEOMGROUP) -> None:
        if not isinstance(model, mujoco.MjModel):
            raise ValueError(f"model must be a mujoco.MjModel, got {type(model).__name__}")
        self.model = model
        self.geomgroup = geomgroup_mask(geomgroup)
        self.visible = ray_visible_geoms(model, self.geomgroup)
        #: seconds spent in each phase of the last cast (for benchmarks).
        self.timings: dict[str, float] = {}

    def cast(self, data: mujoco.MjData, pattern: RayPattern, origins: np.ndarray,
             rotations: np.ndarray) -> RayHits:
        """First hits of ``pattern`` with unit ``u`` at ``origins[u]`` turned by ``rotations[u]`` (world).

        The data must hold current kinematics (see the module docstring). Hits are in pattern order.
        """
        if not isinstance(pattern, RayPattern):
            raise ValueError(f"pattern must be a RayPattern, got {type(pattern).__name__}")
        origins = np.asarray(origins, dtype=np.float64)
        rotations = np.asarray(rotations, dtype=np.float64)
        u = pattern.n_units
        if origins.shape != (u, 3) or rotations.shape != (u, 3, 3):
            raise ValueError(f"origins {origins.shape} and rotations {rotations.shape} must be ({u}, 3) and "
                             f"({u}, 3, 3), one per unit of the pattern")
        if not (np.all(np.isfinite(origins)) and np.all(np.isfinite(rotations))):
            raise ValueError("origins and rotations must be finite")
        return self._cast(data, pattern, origins, rotations)

    @abc.abstractmethod
    def _cast(self, data: mujoco.MjData, pattern: RayPattern, origins: np.ndarray,
              rotations: np.ndarray) -> RayHits:
        ...


class MultiRayCaster(RayCaster):
    """Reference backend: MuJoCo's own ``mj_multiRay``, one call per unit (exact geometry).

    MuJoCo 4 signature, checked here: ``mj_multiRay(m, d, pnt, vec, geomgroup, flg_static, bodyexclude,
    geomid, dist, normal, nray, cutoff)``. ``cutoff`` only culls geoms by bounding sphere (planes are never
    culled), so hits beyond the range are dropped afterwards.
    """

    name = "mj_multiRay"

    def _cast(self, data, pattern, origins, rotations):
        t0 = time.perf_counter()
        n = pattern.n_rays
        dist = np.empty(n, dtype=np.float64)
        geom = np.empty(n, dtype=np.int32)
        for u in range(pattern.n_units):
            a, b = int(pattern.offsets[u]), int(pattern.offsets[u + 1])
            vec = np.ascontiguousarray(pattern.local[a:b] @ rotations[u].T).reshape(-1)
            mujoco.mj_multiRay(self.model, data, origins[u], vec, self.geomgroup, 1, -1, geom[a:b],
                               dist[a:b], None, b - a, float(pattern.max_range[u]))
            geom[a:b][dist[a:b] > pattern.max_range[u]] = -1
        miss = geom < 0
        out = dist.astype(np.float32)
        out[miss] = np.inf
        geom[miss] = -1
        self.timings = {"total": time.perf_counter() - t0}
        return RayHits(out, geom)


# ------------------------------------------------------------------------------------ tessellation
def _revolve(profile: Sequence[tuple[float, float]], segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Surface of revolution about z from a top-to-bottom (rho, z) profile; rho == 0 points are poles."""
    phi = 2.0 * np.pi * np.arange(segments) / segments
    cos, sin = np.cos(phi), np.sin(phi)
    verts: list[np.ndarray] = []
    rings: list[np.ndarray] = []  # vertex ids of each profile point (1 for a pole, `segments` for a ring)
    n = 0
    for rho, z in profile:
        if rho == 0.0:
            verts.append(np.array([[0.0, 0.0, z]]))
            rings.append(np.array([n]))
            n += 1
        else:
            verts.append(np.stack([rho * cos, rho * sin, np.full(segments, z)], axis=1))
            rings.append(n + np.arange(segments))
            n += segments
    faces = []
    j = np.arange(segments)
    k = (j + 1) % segments
    for a, b in itertools.pairwise(rings):
        if len(a) == 1 and len(b) == 1:
            continue
        if len(a) == 1:
            faces.append(np.stack([np.full(segments, a[0]), b[j], b[k]], axis=1))
        elif len(b) == 1:
            faces.append(np.stack([a[j], np.full(segments, b[0]), a[k]], axis=1))
        else:
            faces.append(np.stack([a[j], b[j], b[k]], axis=1))
            faces.append(np.stack([a[j], b[k], a[k]], axis=1))
    return np.concatenate(verts), np.concatenate(faces).astype(np.int32)


def _balanced_scale(segments: int, polar_steps: int) -> float:
    """Vertex radius factor that splits the facet error evenly inside and outside the true surface."""
    c = np.cos(np.pi / segments) * (np.cos(np.pi / (4 * polar_steps)) if polar_steps else 1.0)
    return float(2.0 / (1.0 + c))


_BOX_FACES = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                       [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]], dtype=np.int32)


def geom_triangles(model: mujoco.MjModel, geom_id: int, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of one geom in its own frame: (V, 3) float64 vertices and (F, 3) int32 faces.

    Boxes are exact (12 triangles) and meshes use the model's own vertices and faces; round primitives
    get a low-poly surface of revolution with ``segments`` around the axis and ``segments // 4`` steps
    per quarter circle, its vertex radius scaled so facets err equally inside and out.
    """
    if segments < 4 or segments % 4:
        raise ValueError(f"segments must be a multiple of 4 and at least 4, got {segments!r}")
    gtype = int(model.geom_type[geom_id])
    size = model.geom_size[geom_id].astype(np.float64)
    nq = segments // 4
    if gtype == _GEOM.mjGEOM_BOX:
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        return signs * size, _BOX_FACES.copy()
    if gtype in (_GEOM.mjGEOM_SPHERE, _GEOM.mjGEOM_ELLIPSOID):
        s = _balanced_scale(segments, nq)
        theta = np.pi * np.arange(1, 2 * nq) / (2 * nq)
        profile = [(0.0, s)] + [(s * np.sin(t), s * np.cos(t)) for t in theta] + [(0.0, -s)]
        verts, faces = _revolve(profile, segments)
        radii = size[[0, 0, 0]] if gtype == _GEOM.mjGEOM_SPHERE else size
        return verts * radii, faces
    if gtype == _GEOM.mjGEOM_CAPSULE:
        r, h = size[0], size[1]
        s = _balanced_scale(segments, nq) * r
        theta = 0.5 * np.pi * np.arange(1, nq + 1) / nq
        top = [(s * np.sin(t), h + s * np.cos(t)) for t in theta]
        bottom = [(rho, -z) for rho, z in reversed(top)]
        return _revolve([(0.0, h + s)] + top + bottom + [(0.0, -h - s)], segments)
    if gtype == _GEOM.mjGEOM_CYLINDER:
        r, h = size[0] * _balanced_scale(segments, 0), size[1]
        return _revolve([(0.0, h), (r, h), (r, -h), (0.0, -h)], segments)
    if gtype == _GEOM.mjGEOM_MESH:
        mesh = int(model.geom_dataid[geom_id])
        v0, nv = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
        f0, nf = int(model.mesh_faceadr[mesh]), int(model.mesh_facenum[mesh])
        return (model.mesh_vert[v0:v0 + nv].astype(np.float64),
                model.mesh_face[f0:f0 + nf].astype(np.int32))
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geom_id)
    raise ValueError(f"geom {name!r} (id {geom_id}) has type {_GEOM(gtype).name}, which the Embree backend "
                     f"cannot triangulate; put it in a geom group the LiDAR masks or use mj_multiRay")


# ------------------------------------------------------------------------- exact round primitives
def _first_root(b: np.ndarray, c: np.ndarray, a: np.ndarray | float = 1.0) -> np.ndarray:
    """Smallest non-negative root of a t^2 + 2 b t + c = 0 (nan where none)."""
    disc = b * b - a * c
    sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
    t0 = (-b - sq) / a
    t1 = (-b + sq) / a
    return np.where(t0 >= 0, t0, np.where(t1 >= 0, t1, np.nan))


def _exact_round(gtype: int, size: np.ndarray, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Exact first-hit distance in each geom's own frame for one round primitive type (nan on a miss)."""
    if gtype == _GEOM.mjGEOM_SPHERE:
        r = size[:, 0]
        return _first_root(np.einsum("ij,ij->i", o, d), np.einsum("ij,ij->i", o, o) - r * r)
    if gtype == _GEOM.mjGEOM_ELLIPSOID:
        os_, ds = o / size, d / size
        return _first_root(np.einsum("ij,ij->i", os_, ds), np.einsum("ij,ij->i", os_, os_) - 1.0,
                           np.einsum("ij,ij->i", ds, ds))
    r, h = size[:, 0], size[:, 1]
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    safe_a = np.where(a > 1e-12, a, 1.0)
    t_side = _first_root(o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1], o[:, 0] ** 2 + o[:, 1] ** 2 - r * r, safe_a)
    t_side = np.where((a > 1e-12) & (np.abs(o[:, 2] + t_side * d[:, 2]) <= h), t_side, np.nan)
    candidates = [t_side]
    if gtype == _GEOM.mjGEOM_CYLINDER:
        safe_dz = np.where(np.abs(d[:, 2]) > 1e-12, d[:, 2], np.nan)
        for zc in (h, -h):
            t = (zc - o[:, 2]) / safe_dz
            x, y = o[:, 0] + t * d[:, 0], o[:, 1] + t * d[:, 1]
            candidates.append(np.where((t >= 0) & (x * x + y * y <= r * r), t, np.nan))
    else:  # capsule: two end spheres
        for zc in (h, -h):
            oc = o.copy()
            oc[:, 2] -= zc
            b = np.einsum("ij,ij->i", oc, d)
            candidates.append(_first_root(b, np.einsum("ij,ij->i", oc, oc) - r * r))
    return np.fmin.reduce(candidates)


_ROUND = (_GEOM.mjGEOM_SPHERE, _GEOM.mjGEOM_ELLIPSOID, _GEOM.mjGEOM_CAPSULE, _GEOM.mjGEOM_CYLINDER)
_UNSUPPORTED = (_GEOM.mjGEOM_HFIELD, _GEOM.mjGEOM_SDF)


class EmbreeCaster(RayCaster):
    """Fast backend: Embree (through ``embreex``) over triangulated geoms, planes solved analytically.

    Static geoms (bodies welded to the world) are triangulated once into a BVH at construction. Geoms of
    moving bodies (free joints, mocap) become coarse proxies posed from ``geom_xpos``/``geom_xmat`` each
    cast, and only the rays whose direction meets a moving body's bounding sphere are cast against them.
    Planes are intersected analytically (MuJoCo planes of size 0 are infinite). Hits on spheres, capsules,
    cylinders and ellipsoids get their distance recomputed on the exact primitive, so the facets only
    decide hit/miss near silhouettes. Triangles are found with Embree's first-hit query, whose distance
    limit is each ray's range (or a nearer hit already found), so far geometry costs nothing.

    If a static geom is moved in the model after construction, call :meth:`rebuild_static`.
    """

    name = "embree"

    def __init__(self, model: mujoco.MjModel, geomgroup: Sequence[int] = LIDAR_GEOMGROUP,
                 static_segments: int = 24, dynamic_segments: int = 8, refine: bool = True) -> None:
        super().__init__(model, geomgroup)
        from embreex import rtcore, rtcore_scene  # imported here: the reference backend needs no Embree

        self._rtcore_scene = rtcore_scene
        self._device = rtcore.EmbreeDevice()
        for label, value in (("static_segments", static_segments), ("dynamic_segments", dynamic_segments)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 4 or value % 4:
                raise ValueError(f"{label} must be a multiple of 4 and at least 4, got {value!r}")
        self.static_segments = static_segments
        self.dynamic_segments = dynamic_segments
        self.refine = bool(refine)
        m = model
        types = m.geom_type
        ids = np.flatnonzero(self.visible)
        bad = ids[np.isin(types[ids], _UNSUPPORTED)]
        if len(bad):
            geom_triangles(m, int(bad[0]), 4)  # raises, naming the geom
        static_body = m.body_weldid[m.geom_bodyid] == 0
        is_plane = types == _GEOM.mjGEOM_PLANE
        self.plane_geoms = ids[is_plane[ids]]
        self.static_geoms = ids[~is_plane[ids] & static_body[ids]]
        self.dynamic_geoms = ids[~is_plane[ids] & ~static_body[ids]]
        self._is_round = np.isin(types, _ROUND)
        self.rebuild_static()
        self._build_dynamic_templates()

    # ------------------------------------------------------------------------------- construction
    def rebuild_static(self) -> None:
        """Triangulate the static geoms at their model poses and build their BVH."""
        from embreex.mesh_construction import TriangleMesh

        data = mujoco.MjData(self.model)
        mujoco.mj_kinematics(self.model, data)
        verts, faces, owner = [], [], []
        n = 0
        for g in self.static_geoms:
            v, f = geom_triangles(self.model, int(g), self.static_segments)
            verts.append(data.geom_xpos[g] + v @ data.geom_xmat[g].reshape(3, 3).T)
            faces.append(f + n)
            owner.append(np.full(len(f), g, dtype=np.int32))
            n += len(v)
        self._static_scene = None
        self.static_triangles = 0
        if faces:
            self._static_tri_geom = np.concatenate(owner)
            self.static_triangles = len(self._static_tri_geom)
            self._static_scene = self._rtcore_scene.EmbreeScene(self._device)
            TriangleMesh(self._static_scene, np.concatenate(verts).astype(np.float32),
                         np.concatenate(faces).astype(np.int32))
            # The BVH is committed on the first query: do it now so casting never pays for it.
            self._static_scene.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32))

    def _build_dynamic_templates(self) -> None:
        verts, faces, vert_geom, tri_geom, radius = [], [], [], [], []
        n = 0
        for i, g in enumerate(self.dynamic_geoms):
            v, f = geom_triangles(self.model, int(g), self.dynamic_segments)
            verts.append(v)
            faces.append(f + n)
            vert_geom.append(np.full(len(v), i))
            tri_geom.append(np.full(len(f), g, dtype=np.int32))
            radius.append(float(np.max(np.linalg.norm(v, axis=1))) if len(v) else 0.0)
            n += len(v)
        self.dynamic_triangles = int(sum(len(f) for f in faces))
        if not faces:
            return
        self._dyn_local = np.concatenate(verts)
        self._dyn_faces = np.concatenate(faces).astype(np.int32)
        self._dyn_vert_geom = self.dynamic_geoms[np.concatenate(vert_geom)]
        self._dyn_tri_geom = np.concatenate(tri_geom)
        self._dyn_radius = np.array(radius)
        # One bounding sphere per moving tree (a car, a pedestrian) keeps the culling test small.
        root = self.model.body_rootid[self.model.geom_bodyid[self.dynamic_geoms]]
        order = np.argsort(root, kind="stable")
        self._cluster_order = order
        _, self._cluster_start = np.unique(root[order], return_index=True)

    # ---------------------------------------------------------------------------------- casting
    def _cast(self, data, pattern, origins, rotations):
        t0 = time.perf_counter()
        n = pattern.n_rays
        counts = pattern.counts
        o32 = np.repeat(origins.astype(np.float32), counts, axis=0)
        d32 = np.empty((n, 3), dtype=np.float32)
        for u in range(pattern.n_units):
            a, b = pattern.offsets[u], pattern.offsets[u + 1]
            np.matmul(pattern.local[a:b], rotations[u].T, out=d32[a:b], casting="same_kind")
        best = np.repeat(pattern.max_range.astype(np.float32), counts)
        geom = np.full(n, -1, dtype=np.int32)
        timings = {}
        t1 = time.perf_counter()
        timings["rays"] = t1 - t0

        # Planes: analytic, one-sided (rays arriving against the normal), bounded where size > 0.
        for g in self.plane_geoms:
            rot = data.geom_xmat[g].reshape(3, 3)
            centre = data.geom_xpos[g]
            normal = rot[:, 2]
            denom = d32 @ normal.astype(np.float32)
            height = np.repeat((centre @ normal - origins @ normal).astype(np.float32), counts)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(denom < -1e-9, height / denom, np.inf)
                size = self.model.geom_size[g]
                for axis in (0, 1):
                    if size[axis] > 0:  # in-plane coordinate of the hit point along this plane axis
                        along = rot[:, axis]
                        start = np.repeat((origins @ along - centre @ along).astype(np.float32), counts)
                        t = np.where(np.abs(start + t * (d32 @ along.astype(np.float32))) <= size[axis],
                                     t, np.inf)
            closer = (t >= 0) & (t < best)
            best[closer] = t[closer]
            geom[closer] = g
        t2 = time.perf_counter()
        timings["planes"] = t2 - t1

        if self._static_scene is not None:
            res = self._static_scene.run(o32, d32, dists=best.copy(), output=1)
            prim = res["primID"]
            hit = prim >= 0
            best[hit] = res["tfar"][hit]
            geom[hit] = self._static_tri_geom[prim[hit]]
        t3 = time.perf_counter()
        timings["static"] = t3 - t2

        timings["dynamic_cull"] = timings["dynamic_build"] = timings["dynamic_cast"] = 0.0
        timings["dynamic_rays"] = 0
        if self.dynamic_triangles:
            self._cast_dynamic(data, pattern, origins, rotations, o32, d32, best, geom, timings)
        t4 = time.perf_counter()

        if self.refine:
            self._refine_round(data, o32, d32, best, geom)
        t5 = time.perf_counter()
        timings["refine"] = t5 - t4
        best[geom < 0] = np.inf
        timings["total"] = time.perf_counter() - t0
        self.timings = timings
        return RayHits(best, geom)

    def _candidate_rays(self, data, pattern: RayPattern, origins, rotations) -> np.ndarray:
        """Indices of rays in chunks whose cone meets a moving tree's bounding sphere within range.

        A tree (a car, a pedestrian) subtends a cone of half-angle asin(R / distance) from a unit; a
        chunk of rays (mean direction, spread) can meet it only if their axes are closer than the two
        half-angles together. Chunk cones come rotated from the pattern, so this costs little per ray.
        """
        g = self.dynamic_geoms[self._cluster_order]
        centres = data.geom_xpos[g]
        radius = self._dyn_radius[self._cluster_order]
        starts = self._cluster_start
        sizes = np.diff(np.append(starts, len(g)))
        cluster_centre = np.add.reduceat(centres, starts, axis=0) / sizes[:, None]
        member = np.repeat(np.arange(len(starts)), sizes)
        reach = np.linalg.norm(centres - cluster_centre[member], axis=1) + radius
        cluster_radius = np.maximum.reduceat(reach, starts) + 1e-3
        chosen = []
        for u in range(pattern.n_units):
            a, b = int(pattern.offsets[u]), int(pattern.offsets[u + 1])
            w = cluster_centre - origins[u]
            dist = np.linalg.norm(w, axis=1)
            near = dist - cluster_radius < pattern.max_range[u]
            if not np.any(near):
                continue
            if np.any(near & (dist <= cluster_radius)):
                chosen.append(np.arange(a, b))
                continue
            axis_local = (w[near] / dist[near, None]) @ rotations[u]  # tree directions in the unit frame
            alpha = np.arcsin(cluster_radius[near] / dist[near])
            ch = pattern.unit_chunks[u]
            limit = np.minimum(alpha[None, :] + pattern.chunk_spread[ch, None], np.pi)
            m = pattern.chunk_mean[ch]
            cos_gap = (m[:, 0:1] * axis_local[:, 0] + m[:, 1:2] * axis_local[:, 1]
                       + m[:, 2:3] * axis_local[:, 2])
            meets = np.any(cos_gap >= np.cos(limit), axis=1)
            if np.any(meets):
                chosen.append(_chunk_rays(pattern.chunk_start[ch[meets]], pattern.chunk_len[ch[meets]]))
        return np.concatenate(chosen) if chosen else np.zeros(0, dtype=np.int64)

    def _cast_dynamic(self, data, pattern, origins, rotations, o32, d32, best, geom, timings) -> None:
        from embreex.mesh_construction import TriangleMesh

        t0 = time.perf_counter()
        rays = self._candidate_rays(data, pattern, origins, rotations)
        timings["dynamic_rays"] = len(rays)
        tc = time.perf_counter()
        timings["dynamic_cull"] = tc - t0
        if not len(rays):
            return
        owner = self._dyn_vert_geom
        world = data.geom_xpos[owner] + np.einsum(
            "vij,vj->vi", data.geom_xmat[owner].reshape(-1, 3, 3), self._dyn_local)
        scene = self._rtcore_scene.EmbreeScene(self._device)
        TriangleMesh(scene, world.astype(np.float32), self._dyn_faces)
        t1 = time.perf_counter()
        res = scene.run(o32[rays], d32[rays], dists=best[rays], output=1)
        prim = res["primID"]
        hit = prim >= 0
        idx = rays[hit]
        best[idx] = res["tfar"][hit]
        geom[idx] = self._dyn_tri_geom[prim[hit]]
        timings["dynamic_build"] = t1 - tc
        timings["dynamic_cast"] = time.perf_counter() - t1

    def _refine_round(self, data, o32, d32, best, geom) -> None:
        """Replace facet distances on round primitives by the exact ray-primitive distance."""
        rays = np.flatnonzero(geom >= 0)
        rays = rays[self._is_round[geom[rays]]]
        if not len(rays):
            return
        g = geom[rays]
        types = self.model.geom_type[g]
        for gtype in np.unique(types):
            sel = rays[types == gtype]
            gs = geom[sel]
            rot = data.geom_xmat[gs].reshape(-1, 3, 3)
            o = np.einsum("nji,nj->ni", rot, o32[sel].astype(np.float64) - data.geom_xpos[gs])
            d = np.einsum("nji,nj->ni", rot, d32[sel].astype(np.float64))
            with np.errstate(invalid="ignore", divide="ignore"):
                t = _exact_round(int(gtype), self.model.geom_size[gs], o, d)
            ok = np.isfinite(t)
            best[sel[ok]] = t[ok]


def make_caster(backend: str, model: mujoco.MjModel, geomgroup: Sequence[int] = LIDAR_GEOMGROUP) -> RayCaster:
    """A caster by name: ``"embree"`` (fast) or ``"mj_multiRay"`` (reference)."""
    if backend == EmbreeCaster.name:
        return EmbreeCaster(model, geomgroup)
    if backend == MultiRayCaster.name:
        return MultiRayCaster(model, geomgroup)
    raise ValueError(f"backend must be 'embree' or 'mj_multiRay', got {backend!r}")
