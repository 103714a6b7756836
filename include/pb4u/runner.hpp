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
#include "pb4u/run_settings.hpp"
#include "pb4u/simulator.hpp"
#include "pb4u/weights.hpp"

namespace pb4u {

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
    int substeps = 1;                                    ///< the most solves a frame took (Newton, block descent)
    std::vector<int> frame_substeps;                     ///< per frame with automatic substeps: its solves
    bool step_filter = false;                            ///< whether the step filter ran
    std::vector<int> filter_corrections;                 ///< per frame with the filter: vertices it put back outside
    /// per frame with refinement and its start search: where the sweeps started
    std::vector<BlockDescentStart> starts;
    bool extra_sweeps = false;                           ///< whether RunSettings::extra_sweeps_above was on
    Index extra_sweep_solves = 0;                        ///< the solves that got extra sweeps
    Index extra_sweep_filtered = 0;                      ///< ... after the step filter (extra_sweeps_after_filter)
    std::vector<int> newton_iterations;                  ///< per frame, with the Newton solver
    int newton_unconverged = 0;                          ///< frames that hit the cap
    bool interrupted = false;                            ///< stopped early by the callback
    bool measured = false;                               ///< whether energy and penetration were measured
    int frames = 0;                                      ///< frames simulated
    int frames_done() const { return frames; }
};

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

/// Runs the settings as pb4u_sim does: reads what they name by file (load_inputs, with
/// `default_weights` where they name no weights), streams the frames into RunSettings::outputs,
/// measures what those and RunSettings::stats_json need, and writes the summary. Every file is
/// written whole or not at all. The frames are not kept in the result (keep_frames is off).
RunResult run(RunSettings settings, const std::filesystem::path& default_weights = {},
              const std::function<bool(const FrameReport&)>& progress = nullptr);

}  // namespace pb4u
