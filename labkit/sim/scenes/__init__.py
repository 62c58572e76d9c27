"""Procedural scenes of the digital twin, each from a seed and a few named parameters.

- :func:`figurine`, :func:`bunny`: small objects on a plinth for the turntable scan (Study A,
  stage 1), inside the 0.26 x 0.26 x 0.2 m crop box centred at the world origin, z in [0, 0.2].
- :func:`room`: a furnished 4 x 3.5 x 2.6 m room (Study A, stages 2-3) with named plain walls
  and their true planes.
- :func:`depth_environments`: the five household environments of Study B, each with a far
  wall ~2 m ahead of a start pose.
- :func:`random_room` / :func:`random_rooms`: further random rooms for training and held-out
  tests, disjoint from the five study environments.
- :func:`random_vignette`: a random wall-facing composition (a far wall 1.0-4.0 m ahead,
  objects standing between it and the camera) for training and held-out tests.

World frame: z up, floor at z = 0, metres. ``scene.planes[name] = (n, d)`` with
``n @ p + d = 0`` on the plane and ``n`` pointing into free space.

The package: :mod:`~labkit.sim.scenes.objects` (the figurine, the bunny),
:mod:`~labkit.sim.scenes.rooms` (the room, the office), :mod:`~labkit.sim.scenes.environments`
(Study B's five) and :mod:`~labkit.sim.scenes.random` (training rooms and vignettes).
"""

from labkit.poses import look_at  # re-exported: labkit.sim.look_at
from labkit.sim.scenes._common import (
    CROP_BOX_MAX,
    CROP_BOX_MIN,
)
from labkit.sim.scenes.environments import (
    depth_environments,
)
from labkit.sim.scenes.objects import (
    bunny,
    figurine,
)
from labkit.sim.scenes.random import (
    random_room,
    random_rooms,
    random_vignette,
)
from labkit.sim.scenes.rooms import (
    OFFICE_FURNITURE,
    office_room,
    room,
)

__all__ = [
    "CROP_BOX_MIN",
    "CROP_BOX_MAX",
    "figurine",
    "bunny",
    "room",
    "office_room",
    "OFFICE_FURNITURE",
    "depth_environments",
    "random_room",
    "random_rooms",
    "random_vignette",
    "look_at",
]
