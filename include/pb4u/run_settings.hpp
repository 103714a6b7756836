#pragma once
/// One simulation run in one description: what is simulated, the physics, the solver and where the
/// frames go. A scene file (pb4u::load_scene), pb4u_sim's flags, pb4u_cpp.RunSettings and a C++
/// program all fill this same struct, and each setting's default is written here once.
///
/// The garment, the body and the weights come either from files (garment_file, body_file,
/// weights_file, as a scene file or the command line names them; pb4u::load_inputs reads them) or
/// are given in memory (garment, body, motion, weights: the library's way).
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "pb4u/defaults.hpp"
#include "pb4u/material.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/motion.hpp"
#include "pb4u/pins.hpp"
#include "pb4u/simulator.hpp"
#include "pb4u/types.hpp"
#include "pb4u/weights.hpp"

namespace pb4u {

/// One group of pinned vertices; exactly one of indices, box or loop is set.
struct PinSpec {
    std::vector<Index> indices;
    std::optional<std::pair<Vec3, Vec3>> box;   ///< min, max corners, metres
    std::string loop;                           ///< "highest", "lowest" or a loop index
    PinFollow follow = PinFollow::Space;
};

/// A mesh file and how to read it.
struct MeshFile {
    std::filesystem::path path;
    LoadOptions load;
};

/// The body as files: its mesh and what moves it.
struct BodyFile {
    MeshFile mesh;
    /// "static"; "skeleton" (the body file's own animation); a procedural motion name ("walk",
    /// "arm_raise", "torso_twist", "squat", "jump", "spin"); or "file" with `motion_file`.
    std::string motion = "static";
    std::filesystem::path motion_file;          ///< a PC2 cache or an OBJ sequence
    double motion_fps = defaults::kFps;         ///< frame rate of a mesh sequence
    std::uint64_t motion_seed = 0;              ///< procedural motion parameters
    bool loop = false;                          ///< repeat the motion when the run outlasts it
};

/// How each frame is computed: the network, each frame's optimum by Newton's method, or vertex
/// block descent from the inertial prediction.
enum class SolverKind { Network, Newton, BlockDescent };

/// "gnn", "newton" or "vbd"; throws pb4u::Error naming the choices.
SolverKind parse_solver(const std::string& name);
/// The name parse_solver reads.
const char* solver_name(SolverKind kind);

struct RunSettings {
    // ---- what is simulated
    /// The garment's file; load_inputs reads it into `garment` (empty: `garment` is given).
    MeshFile garment_file;
    Mesh garment;
    Material material;
    std::vector<PinSpec> pins;
    /// The body's files; load_inputs reads them into `body` and `motion` (none: as given).
    std::optional<BodyFile> body_file;
    std::optional<Mesh> body;                   ///< none: a garment in free space
    std::shared_ptr<const BodyMotion> motion;   ///< null: the body stands still
    /// The weights' file (empty: the shipped default, which the caller names); load_inputs reads it.
    std::filesystem::path weights_file;
    Weights weights;

    // ---- the physics
    Vec3 gravity = Vec3(0.f, static_cast<Scalar>(-defaults::kGravity), 0.f);   ///< m/s²
    Vec3 wind = Vec3::Zero();                   ///< m/s², an acceleration
    double friction = defaults::kFriction;      ///< Coulomb coefficient, 0 turns friction off
    int frames = 100;
    double fps = defaults::kFps;

    // ---- the solver
    /// The network; Newton (the minimum of each frame's incremental potential, with the training's
    /// collision penalty, EnergyConfig::solver()); or vertex block descent on that potential from
    /// the inertial prediction.
    SolverKind solver = SolverKind::Network;
    /// The network's K (options.k > 0 forces it), update scaling and divergence guard.
    SimulatorOptions options;
    int newton_iterations = 50;   ///< the cap on Newton iterations per frame
    int vbd_iterations = 20;      ///< block descent sweeps per frame (SolverKind::BlockDescent)
    /// Block descent sweeps after each network step (0: the network alone); -1: the weights' own
    /// (ModelConfig::refine) with the network, none with the other solvers.
    int refine = -1;
    /// Newton, block descent and the network's refinement: solves per frame, each over dt/substeps
    /// with the body moved linearly between its frames (1: one solve per frame). Refined, each
    /// substep's sweeps start from its share of the network's step for the frame.
    int substeps = 1;
    /// Automatic substeps (m; 0 turns them off): each frame of Newton, block descent or the
    /// refinement takes as many substeps as it needs for no body vertex near the garment (inside its
    /// bounding box grown by the contact radius, at either end of the frame) to move further than
    /// this within one substep: at least `substeps`, at most `max_substeps`. A slow body costs
    /// nothing more; a fast one (a spin, a swinging arm) gets the substeps its contact needs. The
    /// network alone steps whole frames and ignores it.
    double substep_motion = 0.025;
    /// The most substeps a frame takes with automatic substeps (`substeps` where that is more).
    int max_substeps = 16;
    /// Newton, block descent and the network refined by it: after each solve, continuous collision
    /// of every garment vertex's path against the body's moving triangles puts a vertex that
    /// entered the body back on its surface (pb4u::SweptBody), so that none crosses it within a step.
    bool step_filter = true;
    /// The step filter leaves a path that comes out of the body again after cutting at most this
    /// many metres into it (a vertex that slid over a bump within the step; SweptBody::filter's
    /// graze). 0 corrects every entry. The default, 2 mm, is deeper than the chord of a step of
    /// 2.5 cm over a bump of 4 cm radius (L²/8R = 2 mm) and shallower than any part of a body.
    double step_filter_graze = 0.002;
    /// The network refined by block descent: start the sweeps from the lowest potential of the
    /// network's step and the inertial prediction (with the external acceleration too, on a
    /// garment clear of the body; BlockDescentOptions::start_search),
    /// so that a network step worse than coasting is not kept. With refinement the divergence guard
    /// checks the refined result, not the network's own step.
    bool start_search = true;
    /// With start_search: judge the starts by the potential after this many sweeps from each
    /// (BlockDescentOptions::start_sweeps); 0: by their own potentials.
    int start_sweeps = 0;
    /// Block descent, alone or refining the network: before each sweep, move the whole garment by
    /// the translation that lowers the potential most (BlockDescentOptions::rigid_shift), so that
    /// the garment's mean motion is the one its forces ask for. Not with pins.
    bool rigid_shift = true;
    /// Block descent, alone or refining the network: a solve whose result has an edge stretched past
    /// this many times its rest length gets `extra_sweeps` more sweeps from there, once, before the
    /// step filter (0 turns it off). A stretch like that marks a solve its sweeps left far from the
    /// optimum, such as a fast body part hitting a fine mesh, whose sweeps reach only a few edges'
    /// lengths; frames below it cost nothing more. The default, 1.4, is below the drift guard's 1.5
    /// and above what the sample shirt reaches on the walking demo (about 1.28 at Lv1-Lv4).
    double extra_sweeps_above = 1.4;
    /// The sweeps a solve past `extra_sweeps_above` gets in addition (-1: as many as its own).
    int extra_sweeps = -1;
    /// With `extra_sweeps_above` and the step filter: the same check once more on the filter's
    /// result, whose corrections (a vertex put back on the body while its neighbours moved on) can
    /// stretch an edge that the solve had left below the limit; the extra sweeps go on from the
    /// filtered result, and the filter runs again on theirs. On the stability suite's 1,000-frame
    /// walk at 100K triangles, the spikes past the guard's 1.5 that were left came from there.
    bool extra_sweeps_after_filter = true;

    // ---- what is kept and written
    /// Output files, written as the frames are simulated by pb4u::run (a folder or name_####.obj,
    /// .pc2, .h5; see outputs.hpp).
    std::vector<std::filesystem::path> outputs;
    std::filesystem::path stats_json;           ///< the run's summary as JSON (empty: none)
    /// Measure each frame's six energies and the share of vertices inside the body (a second body
    /// query of every vertex): RunResult::energy and ::penetration. Off, they are left empty and
    /// the frames cost only what the solver does (pb4u::run turns it on for stats_json and .h5
    /// outputs).
    bool measure = false;
    /// Keep every frame in RunResult::garment and ::body. Off, the frames go only to the writers,
    /// and memory stays flat with the frame count (pb4u::run turns it off).
    bool keep_frames = true;
    std::filesystem::path source;               ///< the scene file these settings came from, if any
};

/// Reads what the settings name by file and are not given in memory: the garment, the body and
/// its motion, and the weights (weights_file, or `default_weights` where it is empty). Throws
/// pb4u::Error for a file that cannot be read.
void load_inputs(RunSettings& settings, const std::filesystem::path& default_weights = {});

/// The refinement a run uses: RunSettings::refine, or where it is -1 the weights' own with the
/// network and none with the other solvers.
int resolved_refine(const RunSettings& s);

/// Throws pb4u::Error for settings no run can use (and for combinations that mean nothing, such as
/// refinement with the Newton solver), naming the setting.
void check_settings(const RunSettings& s);

}  // namespace pb4u
