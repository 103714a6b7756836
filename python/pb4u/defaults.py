"""The defaults shared with the C++ engine and pb4u_sim, each defined once in
include/pb4u/defaults.hpp and read here through the bindings (pb4u_cpp.defaults)."""
from __future__ import annotations

import pb4u_cpp as _cpp

FRICTION: float = _cpp.defaults.friction                                 # Coulomb coefficient
SOLVER_COLLISION_WEIGHT: float = _cpp.defaults.solver_collision_weight   # Newton's, block descent's, the teacher's
TRAINING_COLLISION_WEIGHT: float = _cpp.defaults.training_collision_weight   # the training's early weight
COLLISION_EPSILON: float = _cpp.defaults.collision_epsilon               # m
GRAVITY: float = _cpp.defaults.gravity                                   # m/s²
FPS: float = _cpp.defaults.fps


def text(value: float) -> str:
    """A default as prose writes it: a large or small value with a short exponent, others as %g."""
    if value != 0 and (abs(value) >= 1e4 or abs(value) < 1e-2):
        mantissa, exponent = f"{value:.0e}".split("e")
        return f"{mantissa}e{int(exponent)}"
    return f"{value:g}"
