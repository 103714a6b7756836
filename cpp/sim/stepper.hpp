#pragma once
// How a run computes each frame (internal): one interface over the network, the network refined by
// vertex block descent, block descent alone and Newton's method, so that the runner's frame loop
// has no solver branches.
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "pb4u/block_descent.hpp"
#include "pb4u/newton.hpp"
#include "pb4u/runner.hpp"
#include "pb4u/simulator.hpp"

namespace pb4u::detail {

/// One frame as a stepper sees it.
struct FrameInput {
    const MatX3* x = nullptr;                 ///< (V×3) positions at t
    const MatX3* prev = nullptr;              ///< (V×3) positions at t−1
    FrameParams params;
    BodyFrame body;                           ///< the body at t and t+1, for the network
    const BodyQuery* query_now = nullptr;     ///< the body's index at t (null: no body)
    const BodyQuery* query_next = nullptr;    ///< the body's index at t+1
    const MatX3* body_now = nullptr;          ///< (Vb×3) body positions at t
    const MatX3* body_next = nullptr;         ///< (Vb×3) body positions at t+1
    const MatX3* pin_targets = nullptr;       ///< (V×3) this frame's pin targets, with pins
};

/// Receives the milliseconds of one stage of a step.
using StageTime = std::function<void(const std::string& stage, double ms)>;

class Stepper {
public:
    virtual ~Stepper() = default;
    /// Writes x_{t+1} (V×3) into `next`; throws DivergenceError when the step diverged.
    virtual void step(const FrameInput& in, MatX3& next, const StageTime& time) = 0;
    /// The friction contacts at t of the last step, with the body's motion; null without friction.
    virtual const VertexContacts* contacts_now() const = 0;
    /// What the divergence guard measured on the last step's result.
    virtual const StepHealth& health() const = 0;
    /// Adds the last step's solver statistics to the run's result.
    virtual void record(RunResult&) const {}
    /// With refinement and its start search: where the last step's sweeps started.
    virtual BlockDescentStart start() const { return BlockDescentStart::Guess; }
    /// The solves the last step took (its substeps; 1 for the network alone).
    virtual int substeps() const { return 1; }
    /// Block descent: the last step's solves that got extra sweeps (RunSettings::extra_sweeps_above).
    virtual int extra_sweep_solves() const { return 0; }
    /// The divergence guard's count of stretched steps in a row so far.
    virtual int drift_streak() const { return 0; }
    /// A new sequence starts: the guard's count is cleared.
    virtual void reset_guard() {}
};

/// The stepper of the settings' solver (with refinement when settings.refine > 0). `pinned` (V,
/// may be empty) marks the pinned vertices; `friction` says whether the friction term is on;
/// `contact_radius` is the radius of the body queries at t.
std::unique_ptr<Stepper> make_stepper(const RunSettings& settings, Simulator& network,
                                      const std::vector<std::uint8_t>& pinned, bool friction, double contact_radius);

}  // namespace pb4u::detail
