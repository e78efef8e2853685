"""A flat, featureless ground arena: the test track for vehicle dynamics (no road network needed).

It sets the same physics options the road arena uses (5 ms, implicitfast, elliptic cones, no noslip),
so what the vehicle report measures here is what the bus does on the route.
"""

from __future__ import annotations

from dm_control import composer

from unicve_sim.constants import GROUP_STATIC, PHYSICS_TIMESTEP


def set_physics_options(mjcf_root) -> None:
    """Timestep and solver options every unicve-sim arena shares.

    dm_control's base arena turns on 5 noslip iterations; they are switched off here because they
    roughly double the cost of a step and the bus does not need them (it holds still with brakes on).
    """
    option = mjcf_root.option
    option.timestep = PHYSICS_TIMESTEP
    option.integrator = "implicitfast"
    option.cone = "elliptic"
    option.noslip_iterations = 0


class FlatGround(composer.Arena):
    """An infinite plane at z = 0 with a checker texture, so motion is visible on camera."""

    def _build(self, name: str = "flat_ground", size: float = 500.0, friction: float = 1.0) -> None:
        if not size > 0:
            raise ValueError(f"FlatGround size must be positive, got {size!r}")
        if not friction > 0:
            raise ValueError(f"FlatGround friction must be positive, got {friction!r}")
        super()._build(name=name)
        root = self._mjcf_root
        set_physics_options(root)
        # A large plane would otherwise set a 4 m near clip plane (near = znear x extent).
        root.statistic.extent = 20.0
        root.statistic.center = (0.0, 0.0, 1.0)
        root.visual.map.znear = 0.01
        root.visual.map.zfar = 50.0
        # Shadows cost ~10x per frame on a software renderer and add acne on large planes.
        root.visual.quality.shadowsize = 0
        root.visual.headlight.ambient = (0.35, 0.35, 0.35)
        root.visual.headlight.diffuse = (0.5, 0.5, 0.5)
        root.asset.add("texture", name="skybox", type="skybox", builtin="gradient",
                       rgb1=(0.55, 0.7, 0.9), rgb2=(0.95, 0.95, 1.0), width=64, height=64)
        tex = root.asset.add("texture", name="ground", type="2d", builtin="checker",
                             rgb1=(0.32, 0.33, 0.35), rgb2=(0.38, 0.39, 0.41), width=256, height=256,
                             mark="edge", markrgb=(0.55, 0.55, 0.55))
        mat = root.asset.add("material", name="ground", texture=tex, texrepeat=(size / 5.0, size / 5.0),
                             reflectance=0.0)
        self._ground = root.worldbody.add(
            "geom", name="road_ground", type="plane", size=(size, size, 0.1), material=mat,
            friction=(friction, 0.005, 0.0001), group=GROUP_STATIC)
        root.worldbody.add("light", name="sun", directional=True, pos=(0.0, 0.0, 50.0),
                           dir=(-0.3, -0.2, -1.0), diffuse=(0.7, 0.7, 0.7), specular=(0.1, 0.1, 0.1),
                           castshadow=False)

    @property
    def ground(self):
        """The ground plane geom (mjcf element)."""
        return self._ground
