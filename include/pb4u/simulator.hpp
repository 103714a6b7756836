#pragma once
/// The inference engine: one network step per frame on a garment, with the features, body contact,
/// encoders, propagation, MeshGraphNet layers, decoder, update scaling, Euler integration and pins
/// of the torch reference (python/pb4u/model.py), number for number.
#include <array>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "pb4u/body_query.hpp"
#include "pb4u/error.hpp"
#include "pb4u/material.hpp"
#include "pb4u/network.hpp"
#include "pb4u/topology.hpp"
#include "pb4u/types.hpp"
#include "pb4u/weights.hpp"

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

/// Choices that override the weight file's settings.
struct SimulatorOptions {
    int k = 0;               ///< > 0 forces this many propagation steps
    std::string scaling;     ///< "" keeps the weights' update scaling; else "vertex", "global" or "off"
    DivergenceLimits divergence;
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

/// What changes from scene to scene and may change from frame to frame.
struct FrameParams {
    double dt = 1.0 / 30.0;                        ///< s per frame
    Vec3d acceleration = Vec3d(0.0, -9.81, 0.0);   ///< gravity plus wind, m/s²
    Material material;
    double friction = 0.5;                         ///< Coulomb coefficient
};

/// The body for one step: the BVH of its surface at t and its positions at t+1 (same topology).
struct BodyFrame {
    const BodyQuery* now = nullptr;
    const Scalar* next = nullptr;   ///< (Vb×3) row-major positions at t+1, viewed, not copied
    Index next_rows = 0;

    BodyFrame() = default;
    BodyFrame(const BodyQuery* body_now, const Scalar* next_positions, Index rows)
        : now(body_now), next(next_positions), next_rows(rows) {}
    Eigen::Map<const MatX3> next_positions() const { return {next, next_rows, 3}; }
};

/// The stages of a step, in order; their wall times are kept per step.
enum class Stage : int { Features = 0, Contact, Encoders, Propagation, Mgn, Decoder, Integrate, Count };
inline constexpr int kStageCount = static_cast<int>(Stage::Count);
/// "features", "contact", "encoders", "propagation", "mgn", "decoder", "integrate".
const char* stage_name(Stage stage);

/// Milliseconds per stage of the last step; a stage that did not run has a negative time.
struct StageTimes {
    std::array<double, kStageCount> ms{};
    double total_ms = 0.0;
    bool ran(Stage s) const { return ms[static_cast<int>(s)] >= 0.0; }
    double operator[](Stage s) const { return ms[static_cast<int>(s)]; }
};

class Simulator {
public:
    /// A simulator of the garment with (V×3) rest positions and (F×3) faces, running `weights`.
    /// Throws pb4u::Error for an empty or invalid garment or a bad option.
    Simulator(const Weights& weights, ConstRef<MatX3> rest, ConstRef<MatX3i> faces, SimulatorOptions options = {});
    ~Simulator();
    Simulator(Simulator&&) noexcept;
    Simulator& operator=(Simulator&&) noexcept;

    /// Pins vertices to targets: `mask` (V) non-zero for pinned vertices, `targets` (V×3) their
    /// positions at the next step (rows of free vertices are ignored). An all-zero mask unpins.
    void set_pins(const std::vector<std::uint8_t>& mask, ConstRef<MatX3> targets);
    /// Moves the pin targets (V×3) without changing which vertices are pinned.
    void set_pin_targets(ConstRef<MatX3> targets);
    bool has_pins() const;

    /// One frame: from positions at t and t−1 computes those at t+1 into `x_next` (V×3). With a
    /// body, vertices within the contact radius of its surface at t get world edges. Throws
    /// DivergenceError when the result is not finite or breaks the options' divergence limits.
    void step(ConstRef<MatX3> x_t, ConstRef<MatX3> x_prev, const FrameParams& params, const BodyFrame& body,
              Eigen::Ref<MatX3> x_next);
    /// The per-frame update a (V×3) of the last step: x_{t+1} = x_t + (x_t − x_{t−1}) + a, before pins.
    const MatX3& last_update() const;

    /// Records each stage's intermediate result of the following steps (for parity tests).
    void set_trace(bool on);
    /// The recorded results of the last step, by name (see docs/ENGINE.md).
    const std::map<std::string, MatR>& trace() const;

    const StageTimes& last_timings() const;
    /// The largest stretch and speed of the last step's result (what the divergence guard checked).
    const StepHealth& last_health() const;
    /// Clears the drift guard's count of stretched steps in a row: call it when a new sequence
    /// starts on the same simulator (simulate() does).
    void reset_guard();
    /// Steps in a row so far whose largest stretch is above the drift limit.
    int drift_streak() const;
    /// Propagation steps K of this garment (0 without a propagation block).
    int steps() const;
    /// The update scaling in use: "vertex", "global" or "off".
    const std::string& scaling() const;
    /// World edges (vertices in contact) of the last step.
    Index last_world_edges() const;
    /// The nearest body point of every vertex within the contact radius at the last step's start
    /// (empty without a body).
    const std::vector<SurfacePoint>& last_contacts() const;
    const Network& network() const;
    const Topology& topology() const;
    const RestGeometry& rest_geometry() const;
    Index num_vertices() const;

    /// Multiply-adds of one step in the network's dense layers, for FLOP rates.
    double dense_flops(Index world_edges) const;

    struct Impl;

private:
    std::unique_ptr<Impl> impl_;
};

/// A simulated sequence: positions per frame (frames + 1, the first the start).
struct Rollout {
    std::vector<MatX3> positions;
    PenetrationReport push_out;                  ///< what the start pre-pass moved
    std::vector<StageTimes> timings;             ///< per frame
    std::vector<Index> world_edges;              ///< per frame
};

/// Simulates `frames` frames from `start` (V×3, at rest velocity) on a body given as positions per
/// frame (`body_frames`, the last one held), or without a body when it is empty. Garment vertices
/// inside the body at the start are pushed out (2 mm) first; pinned vertices keep their start.
Rollout simulate(Simulator& simulator, ConstRef<MatX3> start, int frames, const FrameParams& params,
                 const std::vector<MatX3>& body_frames, ConstRef<MatX3i> body_faces);

}  // namespace pb4u
