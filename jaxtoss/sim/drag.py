"""Air drag on the flying box: the paper's law as an external force, or MuJoCo's fluid model.

The planner assumes the paper's isotropic quadratic drag (Eq. 7-8): the box's acceleration
``-eta |v| v`` (``eta = rho c_D A / (2 m)``, ``jaxtoss.flight.objects``). The physics plants
apply it as an external force on the box's centre of mass at every physics step while the box
is free (not welded to a pad),

    F = -m eta |v| v                                                       (Eq. 7)

written into ``xfrc_applied`` before the step (explicit in the velocity: its error over a
1.3 s throw is far below a millimetre at 2.5 ms steps; ``tests/test_physics.py``), with the
scene's air density 0. ``drag="mujoco"`` instead switches MuJoCo's own fluid model on
(``opt.density`` = 1.2 kg/m^3, the inertia-box model: per axis of the body's inertia frame
``F_i = -1/2 rho A_i |v_i| v_i``; it acts on every body, the arms' links too): a model
mismatch against the planner (mjx-notes: 84 mm on a diagonal throw of this box). MuJoCo C
keeps the scene's ``implicitfast`` integrator with it; MJX rejects ``implicitfast`` with a
fluid, so there it runs ``RK4`` (``Euler``, explicit in the joint damping, made every episode
diverge within 0.04 s). ``drag="none"``: vacuum.

References:
  M. Bombile, A. Billard, Eq. 6-8.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["AIR_DENSITY", "DRAG_MODELS", "paper_drag_force"]

#: The drag options of the physics plants (module docstring).
DRAG_MODELS = ("paper", "mujoco", "none")
#: Air density of the fluid option (kg/m^3; reference/setup.md's rho_air).
AIR_DENSITY = 1.2


def paper_drag_force(velocity, mass, eta, xp=jnp):
    """The paper's drag force on the box, ``-m eta |v| v`` (Eq. 7).

    Single instance (also numpy: ``xp``).

    Args:
      velocity: (3,) the box's velocity (m/s, world frame).
      mass: () the box's mass (kg).
      eta: () the drag parameter (1/m, Eq. 8).
      xp: ``numpy`` or ``jax.numpy``.

    Returns:
      (3,) the force (N).
    """
    speed = xp.sqrt(xp.sum(velocity * velocity))
    return -mass * eta * speed * velocity
