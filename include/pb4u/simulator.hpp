#pragma once
/// The inference engine: one network step per frame on a garment, with the features, body contact,
/// encoders, propagation, MeshGraphNet layers, decoder, update scaling, Euler integration and pins
/// of the torch reference (python/pb4u/model.py), number for number.
#include <array>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "pb4u/body_query.hpp"
#include "pb4u/defaults.hpp"
#include "pb4u/divergence.hpp"
#include "pb4u/error.hpp"
#include "pb4u/material.hpp"
#include "pb4u/network.hpp"
#include "pb4u/topology.hpp"
#include "pb4u/types.hpp"
#include "pb4u/weights.hpp"

namespace pb4u {

/// Choices that override the weight file's settings.
struct SimulatorOptions {
    int k = 0;               ///< > 0 forces this many propagation steps
    std::optional<UpdateScaling> scaling;   ///< none keeps the weights' update scaling
    DivergenceLimits divergence;
};

/// What changes from scene to scene and may change from frame to frame.
struct FrameParams {
    double dt = 1.0 / 30.0;                        ///< s per frame
    Vec3d acceleration = Vec3d(0.0, -9.81, 0.0);   ///< gravity plus wind, m/s²
    Material material;
    double friction = defaults::kFriction;         ///< Coulomb coefficient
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
    /// The update scaling in use.
    UpdateScaling scaling() const;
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
    PushOutReport push_out;                      ///< what the start pre-pass moved (push_out with edges)
    std::vector<StageTimes> timings;             ///< per frame
    std::vector<Index> world_edges;              ///< per frame
};

/// One frame for simulate: x_{t+1} into `out` from x_t and x_{t−1}, the frame's parameters and the
/// body at t and t+1 (none when `body.now` is null).
using FrameStep = std::function<void(ConstRef<MatX3> x_t, ConstRef<MatX3> x_prev, const FrameParams& params,
                                     const BodyFrame& body, Eigen::Ref<MatX3> out)>;

/// Simulates `frames` frames from `start` (V×3, at rest velocity) on a body given as positions per
/// frame (`body_frames`, the last one held), or without a body when it is empty. Garment vertices
/// inside the body at the start are pushed out (2 mm) first; pinned vertices keep their start.
/// Each frame is `simulator.step`, or `step` where one is given (the network refined by block
/// descent, say: the caller's step then owns its own guard and pins, and a frame's timings hold
/// only its wall time, in total_ms).
Rollout simulate(Simulator& simulator, ConstRef<MatX3> start, int frames, const FrameParams& params,
                 const std::vector<MatX3>& body_frames, ConstRef<MatX3i> body_faces, const FrameStep& step = {});

}  // namespace pb4u
