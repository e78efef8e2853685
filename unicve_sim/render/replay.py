"""A self-contained HTML replay of an episode: meshcat's static page with an animation.

The recorder keeps the scene the way meshcat's own server does (a tree of packed commands per path)
and writes the same page ``Visualizer.static_html()`` would return, with no server and no port: the
three.js bundle inlined, every command as a data URL. Moving bodies, the follow camera and signal
lamps become animation tracks (position and quaternion per body, visibility per lamp); LiDAR clouds
and driver paths cannot be animated as geometry, so a snapshot of them is kept every
``lidar_every`` frames, each visible only until the next one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from unicve_sim.io import atomic_write_text
from unicve_sim.render.scene import (
    ROOT,
    FrameUpdate,
    SceneModel,
    import_meshcat,
    meshcat_path,
    run_view,
    setup_commands,
)

_PAGE = """<!DOCTYPE html>
<html>
    <head> <meta charset=utf-8> <title>{title}</title> </head>
    <body>
        <div id="meshcat-pane">
        </div>
        <script>
            {mainminjs}
        </script>
        <script>
            var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
            {commands}
        </script>
         <style>
            body {{margin: 0; }}
            #meshcat-pane {{
                width: 100vw;
                height: 100vh;
                overflow: hidden;
            }}
        </style>
        <script id="embedded-json"></script>
    </body>
</html>
"""


class SceneTreeWindow:
    """A stand-in for meshcat's server: ``send(command)`` updates a scene tree, ``get_scene()`` gives the page."""

    def __init__(self, title: str = "unicve-sim replay"):
        import_meshcat()
        from meshcat.servers.tree import SceneTree

        self.tree = SceneTree()
        self.title = title

    def send(self, command) -> None:
        import umsgpack
        from meshcat.servers.tree import SceneTree, find_node

        data = command.lower()
        kind = data["type"]
        path = [p for p in data["path"].split("/") if p]
        packed = umsgpack.packb(data)
        node = find_node(self.tree, path)
        if kind == "set_object":
            node.object = packed
            node.properties = []
        elif kind == "set_transform":
            node.transform = packed
        elif kind == "set_property":
            node.properties.append(packed)
        elif kind == "set_animation":
            node.animation = packed
        elif kind == "delete":
            if path:
                parent = find_node(self.tree, path[:-1])
                parent.pop(path[-1], None)
            else:
                self.tree = SceneTree()
        else:
            raise ValueError(f"unsupported meshcat command {kind!r}")

    def get_scene(self) -> str:
        """The static page: the viewer bundle and every stored command, in tree order (as meshcat does)."""
        from meshcat.servers.tree import walk
        from meshcat.servers.zmqserver import VIEWER_ROOT, create_command

        commands = []
        for node in walk(self.tree):
            if node.object is not None:
                commands.append(create_command(node.object))
            for p in node.properties:
                commands.append(create_command(p))
            if node.transform is not None:
                commands.append(create_command(node.transform))
        # The animation goes last, once every object it drives has been created.
        for node in walk(self.tree):
            if node.animation is not None:
                commands.append(create_command(node.animation))
        js = (Path(VIEWER_ROOT) / "main.min.js").read_text(encoding="utf-8")
        return _PAGE.format(title=self.title, mainminjs=js, commands="".join(commands))


class ReplayRecorder:
    """Collects the scene and one :class:`FrameUpdate` per frame; :meth:`write` makes the page."""

    def __init__(self, fps: int = 10, lidar_every: int = 10, lidar_max_points: int = 4000):
        for name, v, low in (("fps", fps, 1), ("lidar_every", lidar_every, 0), ("lidar_max_points", lidar_max_points, 1)):
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name} must be an int >= {low}, got {v!r}")
        import_meshcat()
        from meshcat.animation import Animation

        self.fps = fps
        self.lidar_every = lidar_every
        self.lidar_max_points = lidar_max_points
        self.window = SceneTreeWindow()
        self.animation = Animation(default_framerate=fps)
        self.frames = 0
        self._visible: dict[str, bool] = {}
        self._snapshots: list[tuple[int, str]] = []  # (frame, node path)
        self._page: str | None = None

    def setup(self, scene: SceneModel) -> None:
        for cmd in setup_commands(scene):
            self.window.send(cmd)

    def _clip(self, path: str, frame: int):
        from meshcat.animation import AnimationFrameVisualizer

        return AnimationFrameVisualizer(self.animation, meshcat_path(path), frame)

    def add(self, up: FrameUpdate) -> None:
        from meshcat.commands import SetObject, SetTransform

        if self._page is not None:
            raise RuntimeError("the replay page was already made; record a new ReplayRecorder")
        k = self.frames
        for path, t in up.transforms.items():
            self._clip(path, k).set_transform(t)
        for path, vis in up.visible.items():
            if self._visible.get(path) != vis:
                self._clip(path, k).set_property("visible", "boolean", bool(vis))
                self._visible[path] = bool(vis)
        if self.lidar_every and k % self.lidar_every == 0 and up.objects:
            node = f"/{ROOT}/replay/snap_{k:05d}"
            for path, obj in up.objects.items():
                if obj is None:
                    continue
                rel = path[len(f"/{ROOT}/"):] if path.startswith(f"/{ROOT}/") else path.strip("/")
                self.window.send(SetObject(self._thin(obj), path=meshcat_path(f"{node}/{rel}")))
                parent = path.rsplit("/", 1)[0]
                if parent in up.transforms:
                    prel = parent[len(f"/{ROOT}/"):]
                    self.window.send(SetTransform(up.transforms[parent], meshcat_path(f"{node}/{prel}")))
            self._snapshots.append((k, node))
        self.frames += 1

    def _thin(self, obj):
        """A point cloud cut to ``lidar_max_points`` (every n-th point); other objects as they are."""
        import meshcat.geometry as mg

        geom = getattr(obj, "geometry", None)
        if isinstance(obj, mg.Points) and isinstance(geom, mg.PointsGeometry):
            pos = np.asarray(geom.position)
            n = pos.shape[1]
            if n > self.lidar_max_points:
                step = int(np.ceil(n / self.lidar_max_points))
                col = None if geom.color is None else np.asarray(geom.color)[:, ::step]
                return mg.Points(mg.PointsGeometry(pos[:, ::step], col), obj.material)
        return obj

    def html(self) -> str:
        """The page; the animation covers every frame added so far (no frames may be added after)."""
        from meshcat.commands import SetAnimation, SetProperty

        if self._page is not None:
            return self._page
        if self.frames == 0:
            raise RuntimeError("no frames recorded: call add() at least once before writing the replay")
        # Each snapshot is shown from its frame until the next snapshot's.
        for i, (k, node) in enumerate(self._snapshots):
            self.window.send(SetProperty("visible", i == 0, meshcat_path(node)))
            clip = self._clip(node, 0)
            clip.set_property("visible", "boolean", k == 0)
            if k > 0:
                self._clip(node, k).set_property("visible", "boolean", True)
            if i + 1 < len(self._snapshots):
                self._clip(node, self._snapshots[i + 1][0]).set_property("visible", "boolean", False)
        self.window.send(SetAnimation(self.animation, play=True, repetitions=1))
        self._page = self.window.get_scene()
        return self._page

    def write(self, path: str | Path) -> Path:
        """Write the page atomically (a crash never leaves half a page)."""
        return atomic_write_text(path, self.html())


def record_replay(env, driver, path: str | Path, *, max_steps: int | None = None, config: Any = None,
                  fps: int = 10, lidar_every: int = 10, lidar_seed: int = 0) -> dict[str, Any]:
    """Drive one episode and write its HTML replay to ``path``; returns the run's summary and costs."""
    rec = ReplayRecorder(fps=fps, lidar_every=lidar_every)
    out = run_view(env, driver, replay=rec, config=config, max_steps=max_steps, lidar_seed=lidar_seed)
    out["path"] = rec.write(path)
    out["frames"] = rec.frames
    return out


__all__ = ["ReplayRecorder", "SceneTreeWindow", "record_replay"]
