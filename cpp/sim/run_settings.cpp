#include "pb4u/run_settings.hpp"

#include <cmath>

#include "pb4u/error.hpp"
#include "pb4u/skeleton.hpp"

namespace pb4u {
namespace fs = std::filesystem;
namespace {

double diagonal(const MatX3& v) {
    return static_cast<double>((v.colwise().maxCoeff() - v.colwise().minCoeff()).norm());
}

/// The garment and body must be in the same units: a garment far larger or smaller than its body
/// is almost always a file in centimetres or millimetres next to one in metres.
void check_units(const Mesh& garment, const Mesh& body) {
    const double g = diagonal(garment.vertices), b = diagonal(body.vertices);
    PB4U_CHECK(b > 0 && g > 0, "The garment or the body has no extent.");
    const double ratio = g / b;
    PB4U_CHECK(ratio <= 10.0 && ratio >= 0.01, "The garment is ", ratio,
               " times the size of the body: the two files look like they are in different units. Scale one of "
               "them (--scale, or scale = ... in the scene file).");
}

/// The body's mesh and what moves it (null: it stands still).
std::shared_ptr<const BodyMotion> motion_of(const BodyFile& b, Mesh& body_mesh) {
    if (b.motion == "static") {
        body_mesh = load_mesh(b.mesh.path, b.mesh.load);
        return nullptr;
    }
    if (b.motion == "file") {
        body_mesh = load_mesh(b.mesh.path, b.mesh.load);
        return std::shared_ptr<const BodyMotion>(
            load_mesh_sequence(b.motion_file.string(), body_mesh.num_vertices(), b.motion_fps, b.loop));
    }
    auto skinned = std::make_shared<SkinnedBody>(load_skinned_body(b.mesh.path, b.mesh.load));
    body_mesh = skinned->mesh;
    if (b.motion == "skeleton") {
        PB4U_CHECK(!skinned->animations.empty(), "The body file '", b.mesh.path.string(),
                   "' has no animation; use a procedural motion (walk, arm_raise, ...) or a motion file.");
        Animation animation = skinned->animations.front();
        return std::make_shared<SkeletalMotion>(skinned, std::move(animation), b.loop);
    }
    const MotionKind kind = parse_motion(b.motion);
    PB4U_CHECK(skinned->skeleton.num_joints() > 1, "The body file '", b.mesh.path.string(),
               "' has no skeleton for the procedural motion '", b.motion, "'.");
    Animation animation = procedural_motion(skinned->skeleton, random_motion_params(kind, b.motion_seed));
    return std::make_shared<SkeletalMotion>(skinned, std::move(animation), b.loop);
}

}  // namespace

SolverKind parse_solver(const std::string& name) {
    if (name == "gnn") return SolverKind::Network;
    if (name == "newton") return SolverKind::Newton;
    if (name == "vbd") return SolverKind::BlockDescent;
    fail("Unknown solver '", name, "'; choose gnn, newton or vbd.");
}

const char* solver_name(SolverKind kind) {
    switch (kind) {
        case SolverKind::Network: return "gnn";
        case SolverKind::Newton: return "newton";
        case SolverKind::BlockDescent: return "vbd";
    }
    return "gnn";
}

void load_inputs(RunSettings& s, const fs::path& default_weights) {
    if (!s.garment_file.path.empty()) s.garment = load_mesh(s.garment_file.path, s.garment_file.load);
    if (s.body_file) {
        Mesh body;
        s.motion = motion_of(*s.body_file, body);
        s.body = std::move(body);
    }
    if (!s.weights_file.empty()) {
        s.weights = load_weights(s.weights_file);
    } else if (s.weights.tensors.empty()) {
        PB4U_CHECK(!default_weights.empty(), "The run names no weights and no default weights were given.");
        s.weights = load_weights(default_weights);
    }
}

int resolved_refine(const RunSettings& s) {
    if (s.refine >= 0) return s.refine;
    return s.solver == SolverKind::Network ? s.weights.config.refine : 0;
}

void check_settings(const RunSettings& s) {
    PB4U_CHECK(s.garment.num_vertices() > 0, "The run has no garment: name its file or give its mesh.");
    PB4U_CHECK(!s.weights.tensors.empty(), "The run has no weights: name a weight file or give the weights.");
    PB4U_CHECK(s.frames >= 1, "The number of frames must be at least 1, not ", s.frames, ".");
    PB4U_CHECK(s.fps > 0 && std::isfinite(s.fps), "The frame rate must be positive, not ", s.fps, ".");
    PB4U_CHECK(s.friction >= 0 && std::isfinite(s.friction), "The friction coefficient must not be negative.");
    PB4U_CHECK(s.gravity.allFinite() && s.wind.allFinite(), "Gravity and wind must be finite.");
    PB4U_CHECK(s.newton_iterations >= 1 && s.vbd_iterations >= 1 && s.substeps >= 1,
               "Newton iterations, block descent sweeps and substeps must each be at least 1.");
    PB4U_CHECK(s.substep_motion >= 0 && std::isfinite(s.substep_motion),
               "The substep motion must be 0 (no automatic substeps) or a positive distance in metres, not ",
               s.substep_motion, ".");
    PB4U_CHECK(s.max_substeps >= 1 && s.max_substeps <= 1000, "The most substeps a frame may take must be between 1 "
               "and 1000, not ", s.max_substeps, ".");
    PB4U_CHECK(s.extra_sweeps_above == 0 || (s.extra_sweeps_above > 1 && std::isfinite(s.extra_sweeps_above)),
               "The stretch past which a solve gets extra sweeps must be 0 (off) or more than 1, not ",
               s.extra_sweeps_above, ".");
    PB4U_CHECK(s.start_sweeps >= 0 && s.start_sweeps <= 1000, "The start search's sweeps must be between 0 and 1000, "
               "not ", s.start_sweeps, ".");
    PB4U_CHECK(s.extra_sweeps >= -1 && s.extra_sweeps <= 10000, "The extra sweeps must be -1 (as many as the solve's "
               "own) or between 0 and 10000, not ", s.extra_sweeps, ".");
    PB4U_CHECK(s.options.k >= 0, "K must be 0 (from the mesh) or more, not ", s.options.k, ".");
    PB4U_CHECK(s.substeps == 1 || s.solver != SolverKind::Network || s.refine != 0,
               "Substeps divide the frames of the Newton and block descent solvers and of the network's refinement; "
               "the network alone (refine 0) steps whole frames.");
    PB4U_CHECK(s.refine <= 0 || s.solver == SolverKind::Network, "Refinement refines the network's steps; it cannot "
               "be combined with the solver ", solver_name(s.solver), ".");
    s.material.validate();
    for (const PinSpec& p : s.pins) {
        PB4U_CHECK(p.follow == PinFollow::Space || s.body, "Pins that follow the body need a body.");
    }
    if (s.body) {
        check_units(s.garment, *s.body);
        if (s.motion) {
            PB4U_CHECK(s.motion->num_vertices() == s.body->num_vertices(), "The body motion moves ",
                       s.motion->num_vertices(), " vertices; the body has ", s.body->num_vertices(), ".");
        }
    }
}

}  // namespace pb4u
