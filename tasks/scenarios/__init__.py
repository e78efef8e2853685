"""The five interaction scenarios of the paper, each a component that a task composes.

A scenario owns its actors (fleet slots, pedestrians), places them per episode from the task's seeded
generator, scripts them each step, watches for its own infractions and events, records its profile
channels, and exposes the ground truth a privileged driver may read (who waves for what). A single
scenario task is the scenario on its stretch of road; ``bus_route`` chains all five on one route.
"""
