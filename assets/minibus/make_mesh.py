"""Write the minibus visual meshes: a rounded-box body and a dark window band around it.

Both meshes are authored for the default bus (7.0 m long, 2.2 m wide, body 2.6 m tall above a 0.3 m
ground clearance) and centred on the body box centre, so the entity can scale them to any
``MinibusSpec`` with the mesh ``scale`` attribute. They are visual only (collision uses boxes), so they
are kept coarse: a few hundred faces each.

Run ``python assets/minibus/make_mesh.py`` to regenerate ``body.obj`` and ``windows.obj`` beside it.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np
import trimesh

#: Authoring size of the body box (metres) and its corner rounding radius.
BODY_HALF_EXTENTS = (3.5, 1.1, 1.3)
CORNER_RADIUS = 0.25
#: Window band, as heights above the body box centre (the box spans -1.3..1.3).
WINDOW_Z = (-0.05, 0.95)
#: How far the band stands proud of the body surface, so it is drawn on top of it.
WINDOW_PROUD = 0.015
#: The windscreen reaches lower than the side windows, so the front of the bus reads as the front.
WINDSCREEN_BOTTOM = -0.5


def rounded_box(half_extents: tuple[float, float, float], radius: float, subdivisions: int = 2) -> trimesh.Trimesh:
    """Convex hull of eight corner spheres: a box with every edge and corner rounded by ``radius``."""
    half = np.asarray(half_extents, dtype=float)
    if np.any(half <= radius):
        raise ValueError(f"corner radius {radius} must be smaller than every half extent {half.tolist()}")
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    corners = np.array(list(itertools.product(*[(-h + radius, h - radius) for h in half])))
    points = np.concatenate([sphere.vertices + c for c in corners])
    return trimesh.convex.convex_hull(points)


def rounded_prism(half_xy: tuple[float, float], radius: float, z_range: tuple[float, float],
                  segments: int = 6) -> trimesh.Trimesh:
    """Prism whose horizontal section is a rectangle with rounded corners (the body's mid-height section)."""
    hx, hy = half_xy
    if min(hx, hy) <= radius:
        raise ValueError(f"corner radius {radius} must be smaller than half sizes {half_xy}")
    angles = np.linspace(0.0, np.pi / 2, segments + 1)
    outline = []
    for sx, sy, start in ((1, 1, 0.0), (-1, 1, np.pi / 2), (-1, -1, np.pi), (1, -1, 1.5 * np.pi)):
        cx, cy = sx * (hx - radius), sy * (hy - radius)
        outline += [(cx + radius * np.cos(start + a), cy + radius * np.sin(start + a)) for a in angles]
    outline = np.array(outline)
    points = np.concatenate([np.column_stack([outline, np.full(len(outline), z)]) for z in z_range])
    return trimesh.convex.convex_hull(points)


def build_meshes() -> dict[str, trimesh.Trimesh]:
    body = rounded_box(BODY_HALF_EXTENTS, CORNER_RADIUS)
    hx, hy, _ = BODY_HALF_EXTENTS
    band = rounded_prism((hx + WINDOW_PROUD, hy + WINDOW_PROUD), CORNER_RADIUS + WINDOW_PROUD, WINDOW_Z)
    # A flat plate on the front face, between the rounded edges.
    screen = trimesh.creation.box(extents=(2 * WINDOW_PROUD, 2 * (hy - CORNER_RADIUS),
                                           WINDOW_Z[1] - WINDSCREEN_BOTTOM))
    screen.apply_translation((hx, 0.0, 0.5 * (WINDOW_Z[1] + WINDSCREEN_BOTTOM)))
    windows = trimesh.util.concatenate([band, screen])
    return {"body": body, "windows": windows}


def write_meshes(out_dir: Path) -> list[Path]:
    """Write each mesh as OBJ (vertices and faces only) and return the paths."""
    from unicve_sim.io import atomic_write_text

    paths = []
    for name, mesh in build_meshes().items():
        text = trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_texture=False,
                                              include_color=False, digits=5)
        path = atomic_write_text(out_dir / f"{name}.obj", text)
        path.chmod(0o644)  # the atomic temp file is created private; assets are for everyone to read
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    args = parser.parse_args(argv)
    for path in write_meshes(args.out):
        print(f"{path} ({path.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
