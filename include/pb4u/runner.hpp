#pragma once
/// A whole simulation of one garment on an optional (moving) body: the engine per frame, pins,
/// the energy of every frame, penetration and stretch, per-stage timings, and the outputs
/// (OBJ sequence, PC2, HDF5). Only the effects the scene calls for run: no body means no spatial
/// index and no contact; a still body has one index; no pins means no pin pass; zero wind adds
/// nothing; friction 0 removes the friction term.
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "pb4u/block_descent.hpp"
#include "pb4u/energy.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/motion.hpp"
#include "pb4u/outputs.hpp"
#include "pb4u/pins.hpp"
#include "pb4u/scene.hpp"
#include "pb4u/simulator.hpp"
#include "pb4u/weights.hpp"

namespace pb4u {

struct RunSettings {
    Mesh garment;
    Material material;
    std::vector<PinSpec> pins;
    std::optional<Mesh> body;                   ///< none: a garment in free space
    std::shared_ptr<const BodyMotion> motion;   ///< null: the body stands still
    Weights weights;
    SimulatorOptions options;
    Vec3 gravity = Vec3(0.f, -9.81f, 0.f);      ///< m/s²
    Vec3 wind = Vec3::Zero();                   ///< m/s², an acceleration
    double friction = defaults::kFriction;
    int frames = 100;
    double fps = 30.0;
    /// The network; Newton (the minimum of each frame's incremental potential, with the training's
    /// collision penalty, EnergyConfig::solver()); or vertex block descent on that potential from
    /// the inertial prediction.
    SolverKind solver = SolverKind::Network;
    int newton_iterations = 50;   ///< the cap on Newton iterations per frame
    int vbd_iterations = 20;      ///< block descent sweeps per frame (SolverKind::BlockDescent)
    /// Block descent sweeps after each network step (0: the network alone); -1: the weights' own
    /// (ModelConfig::refine) with the network, none with the other solvers.
    int refine = -1;
    /// Newton and block descent: solves per frame, each over dt/substeps with the body moved
    /// linearly between its frames (1: one solve per frame).
    int substeps = 1;
    /// Newton, block descent and the network refined by it: after each solve, continuous collision
    /// of every garment vertex's path against the body's moving triangles puts a vertex that
    /// entered the body back on its surface (pb4u::SweptBody), so that none crosses it within a step.
    bool step_filter = true;
    /// The network refined by block descent: start the sweeps from the lowest potential of the
    /// network's step and the inertial prediction (with the external acceleration too, on a
    /// garment clear of the body; BlockDescentOptions::start_search),
    /// so that a network step worse than coasting is not kept. With refinement the divergence guard
    /// checks the refined result, not the network's own step.
    bool start_search = true;
    /// Measure each frame's six energies and the share of vertices inside the body (a second body
    /// query of every vertex): RunResult::energy and ::penetration. Off, they are left empty and
    /// the frames cost only what the solver does (the CLI turns it on for --stats-json, .h5
    /// outputs and --measure).
    bool measure = false;
    /// Keep every frame in RunResult::garment and ::body. Off, the frames go only to the writers
    /// given to run_simulation, and memory stays flat with the frame count.
    bool keep_frames = true;
};

/// What one frame measured, handed to the progress callback.
struct FrameReport {
    int frame = 0;                 ///< 1-based: frames done
    int frames = 0;
    double ms = 0.0;               ///< wall time of this frame
    double penetration = 0.0;      ///< share of garment vertices inside the body (NaN: not measured)
    double stretch = 0.0;          ///< largest edge length over rest length
};

struct RunResult {
    std::vector<MatX3> garment;                          ///< positions per frame, the start first (keep_frames)
    std::vector<MatX3> body;                             ///< the body per frame (with a body, keep_frames)
    MatX3i garment_faces, body_faces;
    std::map<std::string, std::vector<double>> energy;   ///< per present term, one value per frame (measured)
    std::map<std::string, std::vector<double>> timing;   ///< per stage that ran, ms per frame
    std::vector<double> frame_ms;
    std::vector<double> penetration;                     ///< per frame (measured)
    std::vector<double> stretch;                         ///< per frame
    std::vector<std::string> effects;                    ///< of gravity, wind, collision, friction, pins
    int k = 0;
    Index vertices = 0, triangles = 0;
    std::string solver = "gnn";                          ///< solver_name() of the solver
    int refine = 0;                                      ///< block descent sweeps after each network step
    int vbd_iterations = 0;                              ///< block descent sweeps per frame (solver vbd)
    int substeps = 1;                                    ///< solves per frame (Newton, block descent)
    bool step_filter = false;                            ///< whether the step filter ran
    std::vector<int> filter_corrections;                 ///< per frame with the filter: vertices it put back outside
    /// per frame with refinement and its start search: where the sweeps started
    std::vector<BlockDescentStart> starts;
    std::vector<int> newton_iterations;                  ///< per frame, with the Newton solver
    int newton_unconverged = 0;                          ///< frames that hit the cap
    bool interrupted = false;                            ///< stopped early by the callback
    bool measured = false;                               ///< whether energy and penetration were measured
    int frames = 0;                                      ///< frames simulated
    int frames_done() const { return frames; }
};

/// Builds the settings of a scene file (weights: the file's, or `default_weights` when it names none).
RunSettings settings_from_scene(const SceneSpecification& scene, const std::filesystem::path& default_weights);

/// The refinement a run uses: RunSettings::refine, or where it is -1 the weights' own with the
/// network and none with the other solvers.
int resolved_refine(const RunSettings& s);

/// Runs the simulation. `progress` is called after every frame; returning false stops after it.
/// Each frame, the start first, goes to every writer as it is simulated; the writers finish (and
/// rename their files into place) when the run ends or is stopped, and remove them when it throws.
/// Throws pb4u::Error when the garment and body are in different units (by size) or when the
/// simulation diverges, saying at which frame.
RunResult run_simulation(const RunSettings& settings,
                         const std::function<bool(const FrameReport&)>& progress = nullptr,
                         const std::vector<FrameWriter*>& writers = {});

/// The summary of a run as JSON text (the --stats-json keys).
std::string stats_json(const RunResult& result);

}  // namespace pb4u
