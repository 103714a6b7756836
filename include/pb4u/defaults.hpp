#pragma once
/// The defaults a user meets in more than one place, each defined once: the C++ structs, the
/// Python bindings (pb4u_cpp.defaults), the Python package (pb4u.defaults) and the CLI's help read
/// them from here.
namespace pb4u::defaults {

/// Coulomb friction coefficient between garment and body.
inline constexpr double kFriction = 0.5;
/// The body collision penalty's weight in the potential Newton and block descent minimise (and the
/// training's late collision weight and its teacher's).
inline constexpr double kSolverCollisionWeight = 5e5;
/// The training's early collision weight, which HOOD holds for its first 50K steps.
inline constexpr double kTrainingCollisionWeight = 5e3;
/// The collision band: vertices closer than this to the body pay the penalty, m.
inline constexpr double kCollisionEpsilon = 2e-3;
/// Gravity, m/s² (down the y axis).
inline constexpr double kGravity = 9.81;
/// Frames per second.
inline constexpr double kFps = 30.0;

}  // namespace pb4u::defaults
