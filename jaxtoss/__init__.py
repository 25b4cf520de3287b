"""jaxtoss: a JAX-accelerated, differentiable toss planner for a dual-arm robot.

Data flows one way (each module imports only from the stages before it):
free flight (``projectile``) -> ``shooting`` -> ``mixture`` / ``throwing_map`` -> ``robot`` ->
release state -> tossable workspace -> interception -> motion -> simulation.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
