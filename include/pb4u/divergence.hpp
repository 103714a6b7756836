#pragma once
/// The divergence guard: what a step's result is measured on (largest stretch, fastest vertex,
/// non-finite positions), the limits past which a run stops, and the error it stops with.
#include "pb4u/error.hpp"
#include "pb4u/topology.hpp"
#include "pb4u/types.hpp"

namespace pb4u {

/// Where a step counts as diverged: the guard checks every step's result and throws
/// pb4u::DivergenceError past a limit. A limit of 0 turns that check off; non-finite positions are
/// always caught. The torch reference applies the same limits (pb4u.simulate.DivergenceLimits).
struct DivergenceLimits {
    double max_stretch = 4.0;   ///< largest edge length over its rest length (cloth is torn well before)
    double max_speed = 50.0;    ///< m/s, the fastest vertex (a garment on a person stays far below)
    /// Slow drift: the largest stretch staying above drift_stretch for drift_frames steps in a row
    /// (a garment torn for a third of a second at 30 fps, not one frame's spike). 0 in either turns it off.
    double drift_stretch = 1.5;
    int drift_frames = 10;
};

/// Thrown by Simulator::step when its result breaks a DivergenceLimits limit or is not finite.
/// The positions it wrote are that result; callers stop and discard them.
class DivergenceError : public Error {
public:
    enum class Reason { NonFinite, Stretch, Speed, Drift };
    DivergenceError(Reason reason, double value, double limit, Index vertex, int steps = 0);
    Reason reason;
    double value, limit;   ///< the measured stretch or speed and its limit (NaN for NonFinite)
    Index vertex;          ///< a vertex where it happened
    int steps;             ///< Drift: the steps in a row beyond the limit (0 otherwise)
    int frame = 0;         ///< 1-based frame, set by callers that count frames (simulate, the runner)
};

/// What the guard measured on a step's result.
struct StepHealth {
    double max_stretch = 0.0;   ///< largest edge length over rest length
    double max_speed = 0.0;     ///< m/s
    Index stretch_vertex = -1, speed_vertex = -1, nonfinite_vertex = -1;   ///< where (-1: none)
};

/// The edges the stretch guard measures, with their rest lengths: every mesh edge at least 1% as
/// long as the mean edge (shorter ones come from slivers and unwelded duplicates and have no
/// meaningful stretch).
struct GuardEdges {
    MatX2i edges;
    VecX rest_length;
    static GuardEdges of(ConstRef<MatX3> rest, const Topology& topology);
};

/// Measures a step's result `x_next` (V×3) from `x_t` over the time step `dt`.
StepHealth measure_step(const GuardEdges& guard, ConstRef<MatX3> x_next, ConstRef<MatX3> x_t, double dt);
/// Throws DivergenceError when `health` breaks a per-step limit of `limits` (non-finite first, then
/// stretch, then speed); the drift limit spans steps and is DivergenceGuard's.
void check_step(const StepHealth& health, const DivergenceLimits& limits);

/// The guard of a sequence of steps: check_step's limits on each step, and the drift limit, which
/// counts the steps in a row whose largest stretch is above DivergenceLimits::drift_stretch.
class DivergenceGuard {
public:
    explicit DivergenceGuard(const DivergenceLimits& limits = {});
    /// Throws DivergenceError when `health` breaks a per-step limit (check_step); otherwise counts it
    /// into the drift streak and throws when the streak reaches drift_frames.
    void check(const StepHealth& health);
    /// A new sequence starts: the streak is cleared.
    void reset() { streak_ = 0; }
    /// Steps in a row so far above the drift stretch.
    int streak() const { return streak_; }
    const DivergenceLimits& limits() const { return limits_; }

private:
    DivergenceLimits limits_;
    int streak_ = 0;
};

}  // namespace pb4u
