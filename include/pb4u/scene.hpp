#pragma once
/// Scene files (TOML): garments, body and motion, pins, material, gravity and wind, frames, frame
/// rate and outputs. See assets/scene.toml for a commented example.
#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "pb4u/defaults.hpp"
#include "pb4u/material.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/pins.hpp"
#include "pb4u/types.hpp"

namespace pb4u {

/// One group of pinned vertices; exactly one of indices, box or loop is set.
struct PinSpec {
    std::vector<Index> indices;
    std::optional<std::pair<Vec3, Vec3>> box;   ///< min, max corners, metres
    std::string loop;                           ///< "highest", "lowest" or a loop index
    PinFollow follow = PinFollow::Space;
};

struct GarmentSpecification {
    std::filesystem::path mesh;
    LoadOptions load;
    Material material;
    std::vector<PinSpec> pins;
};

struct BodySpecification {
    std::filesystem::path mesh;
    LoadOptions load;
    /// "static"; "skeleton" (the body file's own animation); a procedural motion name ("walk",
    /// "arm_raise", "torso_twist", "squat", "jump", "spin"); or "file" with `motion_file`.
    std::string motion = "static";
    std::filesystem::path motion_file;          ///< a PC2 cache or an OBJ sequence
    double motion_fps = 30.0;                   ///< frame rate of a mesh sequence
    std::uint64_t motion_seed = 0;              ///< procedural motion parameters
    bool loop = false;
};

/// How each frame is computed: the network, each frame's optimum by Newton's method, or vertex
/// block descent from the inertial prediction.
enum class SolverKind { Network, Newton, BlockDescent };

/// "gnn", "newton" or "vbd"; throws pb4u::Error naming the choices.
SolverKind parse_solver(const std::string& name);
/// The name parse_solver reads.
const char* solver_name(SolverKind kind);

struct SceneSpecification {
    std::vector<GarmentSpecification> garments;
    std::optional<BodySpecification> body;
    Vec3 gravity = Vec3(0.f, -9.81f, 0.f);      ///< m/s²
    Vec3 wind = Vec3::Zero();                   ///< m/s², an acceleration
    double friction = defaults::kFriction;      ///< Coulomb coefficient, 0 turns friction off
    int frames = 100;
    double fps = 30.0;
    SolverKind solver = SolverKind::Network;
    int refine = -1;                            ///< block descent iterations after each network step (-1: the weights')
    int k = 0;                                  ///< > 0 forces this many propagation steps K (0: from the mesh)
    int vbd_iterations = 20;                    ///< block descent iterations per frame (solver "vbd")
    int substeps = 1;                           ///< Newton and block descent: solves per frame, each of dt/substeps
    bool step_filter = true;                    ///< Newton, block descent and refinement: no vertex crosses the body within a step
    bool start_search = true;                   ///< refinement: start from the network's step or the inertial prediction, whichever is lower
    std::filesystem::path weights;              ///< empty: the shipped default
    std::filesystem::path output;               ///< empty: no output file
    std::filesystem::path stats_json;
    std::filesystem::path source;               ///< the scene file
};

/// Reads and checks a scene file. Relative paths are relative to the file's folder. Unknown keys,
/// wrong types, bad values and missing files raise pb4u::Error naming the key and the file.
SceneSpecification load_scene(const std::filesystem::path& path);

}  // namespace pb4u
