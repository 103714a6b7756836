#include "pb4u/runner.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <iomanip>
#include <set>
#include <sstream>

#include <hdf5.h>

#include "pb4u/atomic_file.hpp"
#include "../io/h5_handle.hpp"
#include "stepper.hpp"
#include "pb4u/error.hpp"
#include "pb4u/skeleton.hpp"
#include "pb4u/topology.hpp"
#include "pb4u/version.hpp"

namespace pb4u {
namespace fs = std::filesystem;
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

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

std::vector<Index> pin_vertices(const PinSpec& spec, const Topology& topo, const MatX3& x) {
    if (!spec.indices.empty()) {
        for (const Index i : spec.indices) {
            PB4U_CHECK(i >= 0 && i < x.rows(), "Pin index ", i, " is not a vertex of the garment (it has ", x.rows(),
                       " vertices).");
        }
        return spec.indices;
    }
    if (spec.box) return pins_in_box(x, spec.box->first, spec.box->second);
    return pins_on_loop(topo, x, spec.loop);
}

std::shared_ptr<const BodyMotion> motion_of(const BodySpecification& b, Mesh& body_mesh) {
    if (b.motion == "static") {
        body_mesh = load_mesh(b.mesh, b.load);
        return nullptr;
    }
    if (b.motion == "file") {
        body_mesh = load_mesh(b.mesh, b.load);
        return std::shared_ptr<const BodyMotion>(
            load_mesh_sequence(b.motion_file.string(), body_mesh.num_vertices(), b.motion_fps, b.loop));
    }
    auto skinned = std::make_shared<SkinnedBody>(load_skinned_body(b.mesh, b.load));
    body_mesh = skinned->mesh;
    if (b.motion == "skeleton") {
        PB4U_CHECK(!skinned->animations.empty(), "The body file '", b.mesh.string(),
                   "' has no animation; use a procedural motion (walk, arm_raise, ...) or a motion file.");
        Animation animation = skinned->animations.front();
        return std::make_shared<SkeletalMotion>(skinned, std::move(animation), b.loop);
    }
    const MotionKind kind = parse_motion(b.motion);
    PB4U_CHECK(skinned->skeleton.num_joints() > 1, "The body file '", b.mesh.string(),
               "' has no skeleton for the procedural motion '", b.motion, "'.");
    Animation animation = procedural_motion(skinned->skeleton, random_motion_params(kind, b.motion_seed));
    return std::make_shared<SkeletalMotion>(skinned, std::move(animation), b.loop);
}

double median(std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::sort(v.begin(), v.end());
    const size_t n = v.size();
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

double percentile(std::vector<double> v, double q) {
    if (v.empty()) return 0.0;
    std::sort(v.begin(), v.end());
    const double pos = q * static_cast<double>(v.size() - 1);
    const size_t lo = static_cast<size_t>(std::floor(pos)), hi = std::min(lo + 1, v.size() - 1);
    return v[lo] + (pos - static_cast<double>(lo)) * (v[hi] - v[lo]);
}

std::string json_number(double v) {
    if (!std::isfinite(v)) return "null";
    std::ostringstream s;
    s << std::setprecision(10) << v;
    return s.str();
}

std::string json_string(const std::string& text) {
    std::string out = "\"";
    for (const char c : text) {
        if (c == '"' || c == '\\') out += '\\';
        out += c;
    }
    return out + "\"";
}

// ---- HDF5 ---------------------------------------------------------------------------------------

using detail::H5Handle;

void h5_dataset(hid_t file, const std::string& name, hid_t mem_type, hid_t file_type, const std::vector<hsize_t>& dims,
                const void* data) {
    H5Handle lcpl(H5Pcreate(H5P_LINK_CREATE), H5Pclose);
    H5Pset_create_intermediate_group(lcpl.get(), 1);
    H5Handle space(H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr), H5Sclose);
    H5Handle set(H5Dcreate2(file, name.c_str(), file_type, space.get(), lcpl.get(), H5P_DEFAULT, H5P_DEFAULT), H5Dclose);
    PB4U_CHECK(set.get() >= 0 && H5Dwrite(set.get(), mem_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data) >= 0,
               "Cannot write '", name, "' into the HDF5 output.");
}

void h5_frames(hid_t file, const std::string& name, const std::vector<MatX3>& frames) {
    const hsize_t n = frames.size(), v = frames.empty() ? 0 : static_cast<hsize_t>(frames.front().rows());
    std::vector<float> flat;
    flat.reserve(n * v * 3);
    for (const MatX3& f : frames) flat.insert(flat.end(), f.data(), f.data() + f.size());
    h5_dataset(file, name, H5T_NATIVE_FLOAT, H5T_IEEE_F32LE, {n, v, 3}, flat.data());
}

void h5_faces(hid_t file, const std::string& name, const MatX3i& faces) {
    h5_dataset(file, name, H5T_NATIVE_INT32, H5T_STD_I32LE, {static_cast<hsize_t>(faces.rows()), 3}, faces.data());
}

void h5_series(hid_t file, const std::string& name, const std::vector<double>& v) {
    h5_dataset(file, name, H5T_NATIVE_DOUBLE, H5T_IEEE_F64LE, {static_cast<hsize_t>(v.size())}, v.data());
}

void h5_attribute(hid_t object, const char* name, double value) {
    H5Handle space(H5Screate(H5S_SCALAR), H5Sclose);
    H5Handle attr(H5Acreate2(object, name, H5T_IEEE_F64LE, space.get(), H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
    H5Awrite(attr.get(), H5T_NATIVE_DOUBLE, &value);
}

void h5_attribute(hid_t object, const char* name, const std::string& value) {
    // variable-length UTF-8: h5py reads it as str
    H5Handle type(H5Tcopy(H5T_C_S1), H5Tclose);
    H5Tset_size(type.get(), H5T_VARIABLE);
    H5Tset_cset(type.get(), H5T_CSET_UTF8);
    H5Handle space(H5Screate(H5S_SCALAR), H5Sclose);
    H5Handle attr(H5Acreate2(object, name, type.get(), space.get(), H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
    const char* text = value.c_str();
    H5Awrite(attr.get(), type.get(), &text);
}

void write_h5(const RunResult& r, const fs::path& path, const RunSettings& s, const std::string& weights_name) {
    AtomicFile out(path);
    out.stream().close();
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
    {
        H5Handle file(H5Fcreate(out.temporary_path().string().c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT),
                      H5Fclose);
        PB4U_CHECK(file.get() >= 0, "Cannot create the HDF5 output '", path.string(), "'.");
        h5_frames(file.get(), "garment/positions", r.garment);
        h5_faces(file.get(), "garment/faces", r.garment_faces);
        if (!r.body.empty()) {
            h5_frames(file.get(), "body/positions", r.body);
            h5_faces(file.get(), "body/faces", r.body_faces);
        }
        for (const auto& [term, values] : r.energy) h5_series(file.get(), "energy/" + term, values);
        for (const auto& [stage, values] : r.timing) h5_series(file.get(), "timing/" + stage, values);
        h5_series(file.get(), "stretch", r.stretch);
        h5_series(file.get(), "penetration", r.penetration);
        h5_series(file.get(), "frame_ms", r.frame_ms);
        h5_attribute(file.get(), "fps", s.fps);
        h5_attribute(file.get(), "K", static_cast<double>(r.k));
        h5_attribute(file.get(), "frames", static_cast<double>(r.frames_done()));
        h5_attribute(file.get(), "weights", weights_name);
        h5_attribute(file.get(), "version", std::string(version()));
        std::string effects;
        for (const std::string& e : r.effects) effects += (effects.empty() ? "" : ",") + e;
        h5_attribute(file.get(), "effects", effects);
    }
    out.commit();
}

enum class OutputKind { ObjSequence, Pc2, H5 };

OutputKind output_kind(const fs::path& path) {
    std::string ext = path.extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
    const std::string name = path.filename().string();
    if (ext == ".pc2") return OutputKind::Pc2;
    if (ext == ".h5" || ext == ".hdf5") return OutputKind::H5;
    if (name.find('#') != std::string::npos && ext == ".obj") return OutputKind::ObjSequence;
    PB4U_CHECK(ext.empty(), "The output '", path.string(), "' has an unsupported format: use a folder, a pattern "
               "such as out/frame_####.obj, a .pc2 point cache or an .h5 file.");
    return OutputKind::ObjSequence;  // a folder
}

/// The solver of a run and what to try when it diverges, for the divergence error.
std::string solver_advice(const RunSettings& s) {
    const std::string limits = " (the limits are --max-stretch, --max-speed, --drift-stretch and --drift-frames)";
    const std::string sub = s.substeps > 1 ? ", " + std::to_string(s.substeps) + " substeps a frame" : "";
    const std::string filter = s.step_filter ? "" : "; turn the step filter back on (--step-filter on)";
    switch (s.solver) {
        case SolverKind::Network:
            if (s.refine > 0) {
                return "The network refined by " + std::to_string(s.refine) + " block descent sweeps a frame could "
                       "not hold this scene; try more sweeps (--refine), --solver vbd or newton with --substeps for fast "
                       "contact, or a higher --fps" + filter + limits + ".";
            }
            return "The network cannot handle this scene as given; try refining its steps (--refine 10), a higher "
                   "--fps, a coarser garment, or a start further from the body" + limits + ".";
        case SolverKind::BlockDescent:
            return "Block descent (" + std::to_string(s.vbd_iterations) + " sweeps a frame" + sub +
                   ") did not get near enough to each frame's optimum; try more sweeps (--vbd-iters), more substeps "
                   "(--substeps) for fast motion or contact, or --solver newton" + filter + limits + ".";
        case SolverKind::Newton:
            return "Newton's method (at most " + std::to_string(s.newton_iterations) + " iterations a frame" + sub +
                   ") diverged; try more substeps (--substeps) for fast motion or contact, a higher --fps, or more "
                   "iterations (--newton-iters)" + filter + limits + ".";
    }
    return limits;
}

/// A run that diverged stops here with the frame, what the guard saw, and what to try.
[[noreturn]] void diverged(int frame, const DivergenceError& e, const RunSettings& s) {
    std::string what = e.what();
    const std::string lead = "The simulation diverged: ";
    if (what.rfind(lead, 0) == 0) what = what.substr(lead.size());
    if (!what.empty() && what.back() == '.') what.pop_back();
    fail("The simulation diverged at frame ", frame, ": ", what, ". Nothing was written. ", solver_advice(s));
}

}  // namespace

void check_output_path(const fs::path& path) {
    output_kind(path);
    const fs::path parent = path.has_parent_path() ? path.parent_path() : fs::path(".");
    std::error_code ec;
    PB4U_CHECK(output_kind(path) == OutputKind::ObjSequence || fs::is_directory(parent, ec), "The output folder '",
               parent.string(), "' does not exist.");
}

RunSettings settings_from_scene(const SceneSpecification& scene, const fs::path& default_weights) {
    PB4U_CHECK(!scene.garments.empty(), "The scene has no garment.");
    PB4U_CHECK(scene.garments.size() == 1, "The scene has ", scene.garments.size(),
               " garments; pb4u_sim simulates one garment per run.");
    RunSettings s;
    const GarmentSpecification& g = scene.garments.front();
    s.garment = load_mesh(g.mesh, g.load);
    s.material = g.material;
    s.pins = g.pins;
    if (scene.body) {
        Mesh body;
        s.motion = motion_of(*scene.body, body);
        s.body = std::move(body);
    }
    s.weights = load_weights(scene.weights.empty() ? default_weights : scene.weights);
    s.gravity = scene.gravity;
    s.wind = scene.wind;
    s.friction = scene.friction;
    s.frames = scene.frames;
    s.fps = scene.fps;
    s.solver = scene.solver;
    s.refine = scene.refine;
    s.vbd_iterations = scene.vbd_iterations;
    s.substeps = scene.substeps;
    s.step_filter = scene.step_filter;
    return s;
}

int resolved_refine(const RunSettings& s) {
    if (s.refine >= 0) return s.refine;
    return s.solver == SolverKind::Network ? s.weights.config.refine : 0;
}

RunResult run_simulation(const RunSettings& given, const std::function<bool(const FrameReport&)>& progress) {
    RunSettings s = given;
    s.refine = resolved_refine(given);
    PB4U_CHECK(s.frames >= 1, "The number of frames must be at least 1, not ", s.frames, ".");
    PB4U_CHECK(s.fps > 0 && std::isfinite(s.fps), "The frame rate must be positive, not ", s.fps, ".");
    PB4U_CHECK(s.friction >= 0 && std::isfinite(s.friction), "The friction coefficient must not be negative.");
    PB4U_CHECK(s.gravity.allFinite() && s.wind.allFinite(), "Gravity and wind must be finite.");
    s.material.validate();
    if (s.body) {
        check_units(s.garment, *s.body);
        if (s.motion) {
            PB4U_CHECK(s.motion->num_vertices() == s.body->num_vertices(), "The body motion moves ",
                       s.motion->num_vertices(), " vertices; the body has ", s.body->num_vertices(), ".");
        }
    }
    RunResult r;
    r.solver = solver_name(s.solver);
    r.refine = s.refine;
    r.vbd_iterations = s.solver == SolverKind::BlockDescent ? s.vbd_iterations : 0;
    Simulator sim(s.weights, s.garment.vertices, s.garment.faces, s.options);

    const Index V = sim.num_vertices();
    r.k = sim.steps();
    r.vertices = V;
    r.triangles = s.garment.num_faces();
    r.garment_faces = s.garment.faces;
    const bool has_body = s.body.has_value();
    const bool moving = has_body && s.motion && !s.motion->is_static();
    const bool gravity = s.gravity.squaredNorm() > 0, wind = s.wind.squaredNorm() > 0;
    const bool friction = has_body && s.friction > 0;
    if (gravity) r.effects.emplace_back("gravity");
    if (wind) r.effects.emplace_back("wind");
    if (has_body) r.effects.emplace_back("collision");
    if (friction) r.effects.emplace_back("friction");

    FrameParams params;
    params.dt = 1.0 / s.fps;
    params.acceleration = (s.gravity + s.wind).cast<double>();
    params.material = s.material;
    params.friction = has_body ? s.friction : 0.0;   // no body: nothing to rub against
    EnergyConfig econfig = EnergyConfig::evaluation();
    econfig.friction = friction ? s.friction : 0.0;
    const Scalar radius = static_cast<Scalar>(s.weights.config.contact_radius);

    // the body at t and t+1: one index for a still body, two refitted ones for a moving body
    MatX3 body_now, body_next;
    std::unique_ptr<BodyQuery> query_now, query_next;
    if (has_body) {
        body_now = s.body->vertices;
        if (s.motion) s.motion->positions(0.0, body_now);
        body_next = body_now;
        query_now = std::make_unique<BodyQuery>(body_now, s.body->faces);
        if (moving) query_next = std::make_unique<BodyQuery>(body_now, s.body->faces);
        r.body_faces = s.body->faces;
        r.body.push_back(body_now);
    }
    const BodyQuery* next_query = moving ? query_next.get() : query_now.get();

    MatX3 x = s.garment.vertices;
    if (has_body) push_out(*query_now, x);
    // pins, bound at the start
    const Topology& topo = sim.topology();
    std::vector<Index> space_pins, body_pins;
    for (const PinSpec& p : s.pins) {
        std::vector<Index>& into = p.follow == PinFollow::Body ? body_pins : space_pins;
        const std::vector<Index> v = pin_vertices(p, topo, x);
        PB4U_CHECK(!v.empty(), "A pin selects no vertex of the garment.");
        into.insert(into.end(), v.begin(), v.end());
    }
    auto unique_sorted = [](std::vector<Index>& v) {
        std::sort(v.begin(), v.end());
        v.erase(std::unique(v.begin(), v.end()), v.end());
    };
    unique_sorted(space_pins);
    unique_sorted(body_pins);
    PinSet pins_fixed, pins_body;
    if (!space_pins.empty()) pins_fixed = PinSet(space_pins, x, PinFollow::Space);
    if (!body_pins.empty()) {
        PB4U_CHECK(has_body, "Pins that follow the body need a body.");
        pins_body = PinSet(body_pins, x, PinFollow::Body, query_now.get());
    }
    const bool has_pins = !pins_fixed.empty() || !pins_body.empty();
    MatX3 targets = x;
    std::vector<std::uint8_t> mask;
    if (has_pins) {
        r.effects.emplace_back("pins");
        mask.assign(static_cast<size_t>(V), 0);
        for (const Index i : space_pins) mask[static_cast<size_t>(i)] = 1;
        for (const Index i : body_pins) mask[static_cast<size_t>(i)] = 1;
        sim.set_pins(mask, targets);
    }
    Energy energy(s.garment.vertices, s.garment.faces);
    const std::unique_ptr<detail::Stepper> stepper = detail::make_stepper(s, sim, mask, friction, radius);

    MatX3 prev = x, next(V, 3);
    std::vector<SurfacePoint> after;
    r.garment.push_back(x);
    auto add_time = [&](const std::string& stage, double ms) { r.timing[stage].push_back(ms); };
    for (int t = 0; t < s.frames; ++t) {
        const auto t_frame = Clock::now();
        if (moving) {
            const auto t0 = Clock::now();
            if (t > 0) {
                std::swap(body_now, body_next);
                query_now->update(body_now);
            }
            s.motion->positions(static_cast<double>(t + 1) / s.fps, body_next);
            query_next->update(body_next);
            add_time("body", ms_since(t0));
        }
        if (has_pins) {
            const auto t0 = Clock::now();
            if (!pins_fixed.empty()) pins_fixed.apply(targets);
            if (!pins_body.empty()) pins_body.apply(targets, &body_next, &s.body->faces);
            sim.set_pin_targets(targets);
            add_time("pins", ms_since(t0));
        }
        detail::FrameInput in;
        in.x = &x;
        in.prev = &prev;
        in.params = params;
        if (has_body) {
            in.body = BodyFrame(query_now.get(), body_next.data(), static_cast<Index>(body_next.rows()));
            in.query_now = query_now.get();
            in.query_next = next_query;
            in.body_now = &body_now;
            in.body_next = moving ? &body_next : &body_now;
        }
        if (has_pins) in.pin_targets = &targets;
        try {
            stepper->step(in, next, add_time);
        } catch (const DivergenceError& e) {
            diverged(t + 1, e, s);
        }
        stepper->record(r);
        const StepHealth& health = stepper->health();
        // the frame's energy, penetration and stretch
        const auto t0 = Clock::now();
        const MatX3 v_t = x - prev;
        double inside = 0;
        std::optional<VertexContacts> c_next;
        if (has_body) {
            next_query->closest(next, radius, after);
            c_next = vertex_contacts(after, V);
            for (const SurfacePoint& p : after) inside += p.found() && p.distance < 0 ? 1.0 : 0.0;
        }
        const EnergyTerms e = energy.terms(next, x, v_t, s.material, params.dt, params.acceleration, econfig,
                                           c_next ? &*c_next : nullptr, stepper->contacts_now());
        for (size_t k = 0; k < kEnergyTerms.size(); ++k) {
            const std::string term = kEnergyTerms[k];
            if (term == "gravity" && !gravity && !wind) continue;
            if (term == "collision" && !has_body) continue;
            if (term == "friction" && !friction) continue;
            r.energy[term].push_back(e.value[k]);
        }
        const double stretch = health.max_stretch;
        add_time("energy", ms_since(t0));
        prev.swap(x);
        x.swap(next);
        r.garment.push_back(x);
        if (has_body) r.body.push_back(moving ? body_next : body_now);
        const double frame_ms = ms_since(t_frame);
        r.frame_ms.push_back(frame_ms);
        r.penetration.push_back(inside / static_cast<double>(V));
        r.stretch.push_back(stretch);
        FrameReport report{t + 1, s.frames, frame_ms, r.penetration.back(), stretch};
        if (progress && !progress(report)) {
            r.interrupted = t + 1 < s.frames;
            break;
        }
    }
    return r;
}

void write_result(const RunResult& r, const fs::path& path, const RunSettings& s, const std::string& weights_name) {
    switch (output_kind(path)) {
        case OutputKind::Pc2: {
            write_pc2(path, r.garment, 0.0, 1.0);
            fs::path first = path;
            save_obj(first.replace_extension(".obj"), r.garment.front(), r.garment_faces);
            return;
        }
        case OutputKind::H5: write_h5(r, path, s, weights_name); return;
        case OutputKind::ObjSequence: {
            std::string pattern = path.string();
            if (path.filename().string().find('#') == std::string::npos) {
                fs::create_directories(path);
                pattern = (path / "frame_####.obj").string();
            } else if (path.has_parent_path()) {
                fs::create_directories(path.parent_path());
            }
            write_obj_sequence(pattern, r.garment, r.garment_faces);
            return;
        }
    }
}

std::string stats_json(const RunResult& r) {
    std::ostringstream j;
    j << "{\n";
    j << "  \"frames\": " << r.frames_done() << ",\n";
    j << "  \"vertices\": " << r.vertices << ",\n";
    j << "  \"triangles\": " << r.triangles << ",\n";
    j << "  \"K\": " << r.k << ",\n";
    j << "  \"ms_per_frame\": {\"median\": " << json_number(median(r.frame_ms)) << ", \"p90\": "
      << json_number(percentile(r.frame_ms, 0.9)) << "},\n";
    j << "  \"stage_ms\": {";
    bool first = true;
    for (const auto& [stage, v] : r.timing) {
        j << (first ? "" : ", ") << json_string(stage) << ": " << json_number(median(v));
        first = false;
    }
    j << "},\n  \"energy\": {";
    first = true;
    std::vector<double> totals(static_cast<size_t>(r.frames_done()), 0.0);
    for (const auto& [term, v] : r.energy) {
        double mean = 0;
        for (size_t i = 0; i < v.size(); ++i) {
            mean += v[i];
            if (i < totals.size()) totals[i] += v[i];
        }
        mean /= static_cast<double>(std::max<size_t>(v.size(), 1));
        j << (first ? "" : ", ") << json_string(term) << ": " << json_number(mean);
        first = false;
    }
    double total = 0;
    for (const double t : totals) total += t;
    j << (first ? "" : ", ") << "\"total\": " << json_number(total / static_cast<double>(std::max<size_t>(totals.size(), 1))) << "},\n";
    const auto max_of = [](const std::vector<double>& v) { return v.empty() ? 0.0 : *std::max_element(v.begin(), v.end()); };
    j << "  \"penetration_max\": " << json_number(max_of(r.penetration)) << ",\n";
    j << "  \"stretch_max\": " << json_number(max_of(r.stretch)) << ",\n";
    j << "  \"nonfinite_frames\": 0,\n";
    const auto series = [&j](const char* name, const std::vector<double>& v) {
        j << "    " << json_string(name) << ": [";
        for (size_t i = 0; i < v.size(); ++i) j << (i ? ", " : "") << json_number(v[i]);
        j << "]";
    };
    j << "  \"per_frame\": {\n";
    series("energy_total", totals);
    j << ",\n";
    series("stretch", r.stretch);
    j << ",\n";
    series("penetration", r.penetration);
    j << "\n  },\n";
    j << "  \"effects\": [";
    for (size_t i = 0; i < r.effects.size(); ++i) j << (i ? ", " : "") << json_string(r.effects[i]);
    j << "],\n";
    j << "  \"interrupted\": " << (r.interrupted ? "true" : "false") << ",\n";
    if (r.refine > 0) j << "  \"refine\": " << r.refine << ",\n";
    if (r.vbd_iterations > 0) j << "  \"vbd_iterations\": " << r.vbd_iterations << ",\n";
    if (r.substeps > 1) j << "  \"substeps\": " << r.substeps << ",\n";
    if (r.step_filter) {
        long total = 0;
        for (const int c : r.filter_corrections) total += c;
        j << "  \"step_filter_corrections\": " << total << ",\n";
    }
    if (r.solver == "newton") {
        std::vector<double> it(r.newton_iterations.begin(), r.newton_iterations.end());
        j << "  \"newton_iterations\": {\"median\": " << json_number(median(it)) << ", \"max\": "
          << json_number(it.empty() ? 0.0 : *std::max_element(it.begin(), it.end())) << ", \"unconverged_frames\": "
          << r.newton_unconverged << "},\n";
    }
    j << "  \"solver\": " << json_string(r.solver) << "\n}\n";
    return j.str();
}

}  // namespace pb4u
