"""Domain randomisation of the simulated cell's look: fabric, prints, stitch lines, table, light, lens.

``sample_appearance(mesh, rng, centre_xy)`` draws everything that decides how a scene
looks, under one seed, within the ranges of ``AppearanceRanges`` (``ranges.py``):

- ``textures.py``: the garment's colour and print (plain, stripes, a chest logo,
  text-like blocks, an all-over pattern, a two-tone body), a knit texture and fine
  wrinkles, in uv space, one texture per panel and side;
- ``stitches.py``: the stitch lines of every seam, by seam type (paper, Fig. 3);
- ``table.py`` and ``clutter.py``: the table (white, light wood, grey laminate;
  sometimes small enough that the floor shows around it) with boxes, paper and cables at
  its edges and dark objects against the garment;
- ``shading.py``: the light (direction, softness, fall-off, colour), the arms' shadows
  at the sides, and the camera's blur, noise and JPEG artefacts.

The renderer (``render.py``) calls the colour functions of ``Appearance`` per pixel.
"""

from robot_client.sim.appearance.look import Appearance, sample_appearance
from robot_client.sim.appearance.ranges import (
    DEFAULT_RANGES,
    PRINT_KINDS,
    TABLE_KINDS,
    AppearanceRanges,
)
from robot_client.sim.appearance.shading import ArmShadow, Lens, Light
from robot_client.sim.appearance.table import FLOOR_DEPTH_M, TABLE_TEXEL_M, Table
from robot_client.sim.appearance.textures import TEXEL_M

__all__ = [
    "DEFAULT_RANGES",
    "FLOOR_DEPTH_M",
    "PRINT_KINDS",
    "TABLE_KINDS",
    "TABLE_TEXEL_M",
    "TEXEL_M",
    "Appearance",
    "AppearanceRanges",
    "ArmShadow",
    "Lens",
    "Light",
    "Table",
    "sample_appearance",
]
