"""The tossed objects: one definition of a box (size, mass, drag) and its eta (Eq. 7-8).

A ``TossObject`` is what every stage needs to know about the object: the grasp holds its two
y faces (the width ``size[1]``, ``jaxtoss.robot.closure``), its centre lands half its height
``size[2] / 2`` above the tray surface (the planner and the simulators aim and score the box's
centre there), and its drag parameter

    eta = rho_air c_D A / (2 m)                                            (Eq. 8)

with ``A`` the frontal area ``size[1] * size[2]``: the box flies level along its x axis, so
the face it presents to the air is its y-z face (``A = a^2`` for a cube, the paper's choice).

``OBJECTS`` lists the objects of ``reference/setup.md``; ``TossObject.paper_box()`` is the
0.26 m / 1.9 kg box of the paper's trials.

References:
  M. Bombile, A. Billard, Eq. 6-8 (free flight with quadratic drag); reference/setup.md
  ("Objects").
"""

from __future__ import annotations

import dataclasses
import math

__all__ = ["AIR_DENSITY", "CUBE_DRAG_COEFFICIENT", "OBJECTS", "TossObject"]

#: rho_air (kg/m^3), reference/setup.md.
AIR_DENSITY = 1.2
#: Drag coefficient of a cube, reference/setup.md.
CUBE_DRAG_COEFFICIENT = 1.05


@dataclasses.dataclass(frozen=True)
class TossObject:
    """A box to toss (hashable settings; SI units).

    Attributes:
      size: (3,) edges along the box's x, y, z axes (m); the pads hold the y faces.
      mass: (kg).
      drag_coefficient: c_D of Eq. 8.
      air_density: rho_air of Eq. 8 (kg/m^3).
      name: a label for reports.
    """

    size: tuple[float, float, float] = (0.26, 0.26, 0.26)
    mass: float = 1.9
    drag_coefficient: float = CUBE_DRAG_COEFFICIENT
    air_density: float = AIR_DENSITY
    name: str = "paper box"

    def __post_init__(self):
        size = tuple(float(s) for s in self.size) if not isinstance(self.size, int | float) else (
            (float(self.size),) * 3)
        object.__setattr__(self, "size", size)
        if len(size) != 3 or not all(math.isfinite(s) and s > 0 for s in size):
            raise ValueError(f"size: expected 3 positive finite edges (m), got {self.size!r}")
        for field, low in (("mass", 0.0), ("drag_coefficient", None), ("air_density", None)):
            value = float(getattr(self, field))
            if not math.isfinite(value) or (value <= 0 if low is not None else value < 0):
                kind = "positive" if low is not None else "non-negative"
                raise ValueError(f"{field}: expected a {kind} finite number, got "
                                 f"{getattr(self, field)!r}")
            object.__setattr__(self, field, value)

    @property
    def width(self) -> float:
        """The edge between the pads (m)."""
        return self.size[1]

    @property
    def half_height(self) -> float:
        """Height of the box's centre above the surface it rests on (m)."""
        return 0.5 * self.size[2]

    @property
    def frontal_area(self) -> float:
        """Area presented to the air in level flight along x (m^2)."""
        return self.size[1] * self.size[2]

    @property
    def eta(self) -> float:
        """Drag parameter of Eq. 8 (1/m)."""
        return self.air_density * self.drag_coefficient * self.frontal_area / (2.0 * self.mass)

    @classmethod
    def paper_box(cls) -> TossObject:
        """The 0.26 m cube of 1.9 kg of the paper's trials."""
        return cls()

    @classmethod
    def named(cls, name: str) -> TossObject:
        """One of ``OBJECTS`` by its key."""
        if name not in OBJECTS:
            raise ValueError(f"object: expected one of {sorted(OBJECTS)}, got {name!r}")
        return OBJECTS[name]


#: The objects of reference/setup.md, by key.
OBJECTS = {
    "paper_box": TossObject((0.26, 0.26, 0.26), 1.9, name="paper box"),
    "sim_box": TossObject((0.16, 0.16, 0.16), 1.0, name="simulation box"),
    "small_box": TossObject((0.18, 0.19, 0.18), 1.0, name="small box"),
    "open_box": TossObject((0.20, 0.30, 0.20), 4.5, name="open box"),
    "bottles_pack": TossObject((0.25, 0.19, 0.20), 6.0, name="bottles pack"),
}
