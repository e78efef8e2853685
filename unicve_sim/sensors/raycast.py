"""Ray casting against a MuJoCo scene: the ``mj_multiRay`` reference and a fast Embree backend.

Both backends answer one question for a batch of rays grouped by origin: the distance to, and the id of,
the first geom each ray meets within its range, among the geoms a LiDAR may see. Geoms are filtered the
way ``mj_ray`` filters them (geom group mask with groups clamped to 0..5, fully transparent geoms left
out), so the two can be swapped and held against each other.

The world is read from ``MjData.geom_xpos`` / ``geom_xmat``. Those are only current after ``mj_forward``
or ``mj_kinematics`` (dm_control's ``Physics.step`` ends with ``mj_step1``, which computes them): after
writing ``qpos`` by hand, run kinematics before casting or the rays see the previous pose.
"""

from __future__ import annotations

import abc
import time
from typing import NamedTuple, Sequence

import mujoco
import numpy as np

from unicve_sim.constants import LIDAR_GEOMGROUP

_GEOM = mujoco.mjtGeom
_N_GROUPS = 6
_CHUNK = 32  # rays per direction cone when culling rays against moving geoms


class RayHits(NamedTuple):
    """First hits of a ray batch: ``dist`` (N,) float32 metres (inf on a miss), ``geom`` (N,) int32 (-1)."""

    dist: np.ndarray
    geom: np.ndarray


def _geomgroup_mask(geomgroup: Sequence[int]) -> np.ndarray:
    mask = np.asarray(geomgroup)
    if mask.shape != (_N_GROUPS,) or not np.all(np.isin(mask, (0, 1))):
        raise ValueError(f"geomgroup must be {_N_GROUPS} flags of 0 or 1, got {geomgroup!r}")
    return mask.astype(np.uint8)


def ray_visible_geoms(model: mujoco.MjModel, geomgroup: Sequence[int] = LIDAR_GEOMGROUP) -> np.ndarray:
    """Boolean (ngeom,) mask of geoms a ray may hit: the filter ``mj_ray`` applies, as one array.

    A geom is left out when its (clamped) group is masked, or when it is fully transparent (geom rgba
    alpha 0 without a material, or a material with alpha 0), exactly as in MuJoCo's ray code.
    """
    mask = _geomgroup_mask(geomgroup)
    group = np.clip(model.geom_group, 0, _N_GROUPS - 1)
    visible = mask[group].astype(bool)
    matid = model.geom_matid
    alpha = np.where(matid >= 0, model.mat_rgba[np.maximum(matid, 0), 3] if model.nmat else 1.0,
                     model.geom_rgba[:, 3])
    return visible & (alpha != 0)


def _check_batch(origins: np.ndarray, directions: np.ndarray, counts: np.ndarray,
                 max_range: np.ndarray) -> None:
    if origins.ndim != 2 or origins.shape[1] != 3:
        raise ValueError(f"origins must have shape (U, 3), got {origins.shape}")
    if directions.ndim != 2 or directions.shape[1] != 3:
        raise ValueError(f"directions must have shape (N, 3), got {directions.shape}")
    if counts.shape != (len(origins),) or max_range.shape != (len(origins),):
        raise ValueError(f"counts {counts.shape} and max_range {max_range.shape} must have shape "
                         f"({len(origins)},), one per origin")
    if int(counts.sum()) != len(directions) or np.any(counts < 0):
        raise ValueError(f"counts {counts.tolist()} must be non-negative and sum to {len(directions)} rays")
    if not np.all(max_range > 0) or not np.all(np.isfinite(max_range)):
        raise ValueError(f"max_range must be positive and finite, got {max_range.tolist()}")


class RayCaster(abc.ABC):
    """First-hit ray casting for one compiled model."""

    name: str = "abstract"

    def __init__(self, model: mujoco.MjModel, geomgroup: Sequence[int] = LIDAR_GEOMGROUP) -> None:
        if not isinstance(model, mujoco.MjModel):
            raise ValueError(f"model must be a mujoco.MjModel, got {type(model).__name__}")
        self.model = model
        self.geomgroup = _geomgroup_mask(geomgroup)
        self.visible = ray_visible_geoms(model, self.geomgroup)
        #: seconds spent in each phase of the last cast (for benchmarks).
        self.timings: dict[str, float] = {}

    def cast(self, data: mujoco.MjData, origins: np.ndarray, directions: np.ndarray, counts: np.ndarray,
             max_range: np.ndarray) -> RayHits:
        """First hits of rays from ``origins[u]`` along ``directions`` (unit, world frame).

        ``counts[u]`` consecutive rows of ``directions`` start at ``origins[u]`` and see up to
        ``max_range[u]`` metres. The data must hold current kinematics (see the module docstring).
        """
        origins = np.asarray(origins, dtype=np.float64)
        directions = np.asarray(directions)
        counts = np.asarray(counts, dtype=np.int64)
        max_range = np.asarray(max_range, dtype=np.float64)
        _check_batch(origins, directions, counts, max_range)
        return self._cast(data, origins, directions, counts, max_range)

    @abc.abstractmethod
    def _cast(self, data: mujoco.MjData, origins: np.ndarray, directions: np.ndarray, counts: np.ndarray,
              max_range: np.ndarray) -> RayHits:
        ...


class MultiRayCaster(RayCaster):
    """Reference backend: MuJoCo's own ``mj_multiRay``, one call per origin (exact, ~8 ns a ray-geom pair).

    MuJoCo 4 signature, checked here: ``mj_multiRay(m, d, pnt, vec, geomgroup, flg_static, bodyexclude,
    geomid, dist, normal, nray, cutoff)``. ``cutoff`` only culls geoms by bounding sphere (planes are never
    culled), so hits beyond the range are dropped afterwards.
    """

    name = "mj_multiRay"

    def _cast(self, data, origins, directions, counts, max_range):
        t0 = time.perf_counter()
        n = len(directions)
        dist = np.empty(n, dtype=np.float64)
        geom = np.empty(n, dtype=np.int32)
        vec = np.ascontiguousarray(directions, dtype=np.float64).reshape(-1)
        start = 0
        for u in range(len(origins)):
            k = int(counts[u])
            if k:
                mujoco.mj_multiRay(self.model, data, origins[u], vec[3 * start:3 * (start + k)],
                                   self.geomgroup, 1, -1, geom[start:start + k], dist[start:start + k],
                                   None, k, float(max_range[u]))
                too_far = dist[start:start + k] > max_range[u]
                geom[start:start + k][too_far] = -1
            start += k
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
    for a, b in zip(rings[:-1], rings[1:]):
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
            candidates.append(_first_root(np.einsum("ij,ij->i", oc, d), np.einsum("ij,ij->i", oc, oc) - r * r))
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
    def _cast(self, data, origins, directions, counts, max_range):
        t0 = time.perf_counter()
        n = len(directions)
        o32 = np.repeat(origins.astype(np.float32), counts, axis=0)
        d32 = np.ascontiguousarray(directions, dtype=np.float32)
        best = np.repeat(max_range.astype(np.float32), counts)
        geom = np.full(n, -1, dtype=np.int32)
        timings = {}

        # Planes: analytic, one-sided (rays arriving against the normal), bounded where size > 0.
        for g in self.plane_geoms:
            normal = data.geom_xmat[g].reshape(3, 3)[:, 2]
            centre = data.geom_xpos[g]
            denom = d32 @ normal.astype(np.float32)
            height = np.float32(centre @ normal) - o32 @ normal.astype(np.float32)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(denom < -1e-9, height / denom, np.inf)
            size = self.model.geom_size[g]
            if size[0] > 0 or size[1] > 0:
                rot = data.geom_xmat[g].reshape(3, 3)
                rel = o32 + np.where(np.isfinite(t), t, 0)[:, None] * d32 - centre
                for axis in (0, 1):
                    if size[axis] > 0:
                        t = np.where(np.abs(rel @ rot[:, axis]) <= size[axis], t, np.inf)
            closer = (t >= 0) & (t < best)
            best[closer] = t[closer]
            geom[closer] = g
        t1 = time.perf_counter()
        timings["planes"] = t1 - t0

        if self._static_scene is not None:
            res = self._static_scene.run(o32, d32, dists=best.copy(), output=1)
            prim = res["primID"]
            hit = prim >= 0
            best[hit] = res["tfar"][hit]
            geom[hit] = self._static_tri_geom[prim[hit]]
        t2 = time.perf_counter()
        timings["static"] = t2 - t1

        timings["dynamic_cull"] = timings["dynamic_build"] = timings["dynamic_cast"] = 0.0
        timings["dynamic_rays"] = 0
        if self.dynamic_triangles:
            self._cast_dynamic(data, origins, counts, max_range, o32, d32, best, geom, timings)
        t3 = time.perf_counter()

        if self.refine:
            self._refine_round(data, o32, d32, best, geom)
        t4 = time.perf_counter()
        timings["refine"] = t4 - t3
        best[geom < 0] = np.inf
        timings["total"] = time.perf_counter() - t0
        self.timings = timings
        return RayHits(best, geom)

    def _candidate_rays(self, data, origins, counts, max_range, d32) -> np.ndarray:
        """Indices of rays in chunks whose direction cone meets a moving tree's bounding sphere in range.

        Consecutive rays of a scan point in nearby directions, so each run of ``_CHUNK`` rays is bounded
        by one cone; testing cones against trees' bounding spheres costs a few operations a ray.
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
        start = 0
        for u in range(len(origins)):
            k = int(counts[u])
            w = cluster_centre - origins[u]
            dist = np.linalg.norm(w, axis=1)
            near = dist - cluster_radius < max_range[u]
            if k == 0 or not np.any(near):
                start += k
                continue
            if np.any(near & (dist <= cluster_radius)):
                chosen.append(np.arange(start, start + k))
                start += k
                continue
            d = d32[start:start + k]
            chunk_start = np.arange(0, k, _CHUNK)
            mean = np.add.reduceat(d, chunk_start, axis=0)
            mean /= np.linalg.norm(mean, axis=1, keepdims=True)
            chunk_len = np.diff(np.append(chunk_start, k))
            spread = np.minimum.reduceat(np.einsum("ij,ij->i", d, np.repeat(mean, chunk_len, axis=0)),
                                         chunk_start)
            beta = np.arccos(np.clip(spread, -1.0, 1.0))
            axis = w[near] / dist[near, None]
            alpha = np.arcsin(cluster_radius[near] / dist[near])
            cos_gap = np.clip(mean.astype(np.float64) @ axis.T, -1.0, 1.0)  # (chunks, trees): small
            meets = np.any(np.arccos(cos_gap) <= alpha[None, :] + beta[:, None] + 1e-4, axis=1)
            if np.any(meets):
                chosen.append(start + np.flatnonzero(np.repeat(meets, chunk_len)))
            start += k
        return np.concatenate(chosen) if chosen else np.zeros(0, dtype=np.int64)

    def _cast_dynamic(self, data, origins, counts, max_range, o32, d32, best, geom, timings) -> None:
        from embreex.mesh_construction import TriangleMesh

        t0 = time.perf_counter()
        rays = self._candidate_rays(data, origins, counts, max_range, d32)
        timings["dynamic_rays"] = int(len(rays))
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
