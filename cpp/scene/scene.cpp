#include "pb4u/scene.hpp"

#include <cmath>
#include <limits>
#include <set>
#include <system_error>

#include <toml++/toml.h>

#include "pb4u/error.hpp"
#include "pb4u/motion.hpp"

namespace pb4u {
namespace fs = std::filesystem;

namespace {

/// Reads one TOML table, remembering which keys were used so that the rest can be refused.
class TableReader {
public:
    TableReader(const toml::table& table, std::string prefix, const fs::path& file)
        : table_(table), prefix_(std::move(prefix)), file_(file) {}

    const toml::node* node(const std::string& key) {
        used_.insert(key);
        return table_.get(key);
    }

    template <typename... Parts>
    [[noreturn]] void fail_at(const std::string& key, const Parts&... parts) const {
        const toml::node* n = table_.get(key);
        const auto line = n ? n->source().begin.line : table_.source().begin.line;
        fail("'", prefix_ + key, "' in ", file_.string(), " (line ", line, ") ", parts...);
    }

    double number(const std::string& key, double fallback) {
        const toml::node* n = node(key);
        if (!n) return fallback;
        if (const auto v = n->value<double>(); v && (n->is_floating_point() || n->is_integer())) {
            if (!std::isfinite(*v)) fail_at(key, "must be a finite number.");
            return *v;
        }
        fail_at(key, "must be a number.");
    }

    std::int64_t integer(const std::string& key, std::int64_t fallback) {
        const toml::node* n = node(key);
        if (!n) return fallback;
        if (!n->is_integer()) fail_at(key, "must be an integer.");
        return *n->value<std::int64_t>();
    }

    bool boolean(const std::string& key, bool fallback) {
        const toml::node* n = node(key);
        if (!n) return fallback;
        if (!n->is_boolean()) fail_at(key, "must be true or false.");
        return *n->value<bool>();
    }

    std::string string(const std::string& key, const std::string& fallback) {
        const toml::node* n = node(key);
        if (!n) return fallback;
        if (!n->is_string()) fail_at(key, "must be a string.");
        return *n->value<std::string>();
    }

    Vec3 vec3(const std::string& key, const Vec3& fallback) {
        const toml::node* n = node(key);
        if (!n) return fallback;
        const toml::array* a = n->as_array();
        if (!a || a->size() != 3) fail_at(key, "must be an array of three numbers, such as [0, -9.81, 0].");
        Vec3 out;
        for (size_t i = 0; i < 3; ++i) {
            const auto v = (*a)[i].value<double>();
            if (!v || !std::isfinite(*v)) fail_at(key, "must be an array of three finite numbers.");
            out[static_cast<Eigen::Index>(i)] = static_cast<Scalar>(*v);
        }
        return out;
    }

    /// A file path, resolved against the scene's folder; it must exist when `must_exist`.
    fs::path path(const std::string& key, bool must_exist, bool required) {
        const toml::node* n = node(key);
        if (!n) {
            if (required) fail("'", prefix_ + key, "' is missing in ", file_.string(), ": it names a file and is required.");
            return {};
        }
        if (!n->is_string()) fail_at(key, "must be a file name (a string).");
        fs::path p = *n->value<std::string>();
        if (p.is_relative()) p = file_.parent_path() / p;
        std::error_code ec;
        if (must_exist && !fs::exists(p, ec)) fail_at(key, "names '", p.string(), "', which does not exist.");
        return p;
    }

    std::optional<TableReader> table(const std::string& key) {
        const toml::node* n = node(key);
        if (!n) return std::nullopt;
        if (!n->is_table()) fail_at(key, "must be a table ([", prefix_ + key, "]).");
        return TableReader(*n->as_table(), prefix_ + key + ".", file_);
    }

    /// The tables of `key`: an array of tables ([[key]]) or a single table ([key]).
    std::vector<TableReader> tables(const std::string& key) {
        const toml::node* n = node(key);
        std::vector<TableReader> out;
        if (!n) return out;
        if (const toml::table* t = n->as_table()) {
            out.emplace_back(*t, prefix_ + key + ".", file_);
            return out;
        }
        const toml::array* a = n->as_array();
        if (!a) fail_at(key, "must be a table or an array of tables.");
        for (size_t i = 0; i < a->size(); ++i) {
            const toml::table* t = (*a)[i].as_table();
            if (!t) fail_at(key, "must hold tables only.");
            out.emplace_back(*t, prefix_ + key + "[" + std::to_string(i) + "].", file_);
        }
        return out;
    }

    /// Refuses every key that was never read.
    void finish() const {
        for (const auto& [key, value] : table_) {
            const std::string k(key.str());
            if (used_.count(k) == 0) {
                std::string known;
                for (const auto& u : used_) known += (known.empty() ? "" : ", ") + u;
                fail("Unknown key '", prefix_ + k, "' in ", file_.string(), " (line ", value.source().begin.line,
                     "); the keys here are: ", known, ".");
            }
        }
    }

private:
    const toml::table& table_;
    std::string prefix_;
    fs::path file_;
    std::set<std::string> used_;
};

LoadOptions read_load_options(TableReader& t) {
    LoadOptions o;
    o.scale = t.number("scale", 1.0);
    if (!(o.scale > 0.0)) t.fail_at("scale", "must be positive.");
    const std::string up = t.string("up", "y");
    if (up != "y" && up != "z") t.fail_at("up", "must be \"y\" or \"z\".");
    o.up = up == "z" ? UpAxis::Z : UpAxis::Y;
    return o;
}

Material read_material(TableReader& t) {
    const toml::node* n = t.node("material");
    if (!n) return material_preset("cotton");
    if (n->is_string()) {
        try {
            return parse_material(*n->value<std::string>());
        } catch (const Error& e) {
            t.fail_at("material", "is not a material: ", e.what());
        }
    }
    auto m = t.table("material");
    if (!m) t.fail_at("material", "must be a preset name or a table.");
    Material out = material_preset(m->string("preset", "cotton"));
    out.mu = m->number("mu", out.mu);
    out.lambda = m->number("lambda", out.lambda);
    out.bending = m->number("bending", out.bending);
    out.density = m->number("density", out.density);
    m->finish();
    try {
        out.validate();
    } catch (const Error& e) {
        t.fail_at("material", "is not valid: ", e.what());
    }
    return out;
}

PinSpec read_pin(TableReader& t) {
    PinSpec pin;
    int given = 0;
    if (const toml::node* n = t.node("indices")) {
        const toml::array* a = n->as_array();
        if (!a) t.fail_at("indices", "must be an array of vertex indices.");
        for (const auto& item : *a) {
            const auto v = item.value<std::int64_t>();
            if (!item.is_integer() || *v < 0) t.fail_at("indices", "must hold non-negative integers.");
            pin.indices.push_back(static_cast<Index>(*v));
        }
        ++given;
    }
    if (auto box = t.table("box")) {
        pin.box = std::make_pair(box->vec3("min", Vec3::Zero()), box->vec3("max", Vec3::Zero()));
        box->finish();
        if (!(pin.box->first.array() <= pin.box->second.array()).all()) t.fail_at("box", "needs min <= max on every axis.");
        ++given;
    }
    pin.loop = t.string("loop", "");
    given += pin.loop.empty() ? 0 : 1;
    if (given != 1) t.fail_at("indices", "— a pin needs exactly one of 'indices', 'box' or 'loop'.");
    const std::string follow = t.string("follow", "space");
    if (follow != "space" && follow != "body") t.fail_at("follow", "must be \"space\" or \"body\".");
    pin.follow = follow == "body" ? PinFollow::Body : PinFollow::Space;
    t.finish();
    return pin;
}

/// The [garment] table into the settings: its file, material and pins.
void read_garment(TableReader& t, RunSettings& s) {
    s.garment_file.path = t.path("mesh", true, true);
    s.garment_file.load = read_load_options(t);
    s.material = read_material(t);
    for (TableReader& p : t.tables("pin")) s.pins.push_back(read_pin(p));
    t.finish();
}

BodyFile read_body(TableReader& t) {
    BodyFile b;
    b.mesh.path = t.path("mesh", true, true);
    b.mesh.load = read_load_options(t);
    b.motion = t.string("motion", "static");
    if (b.motion == "file") {
        b.motion_file = t.path("motion_file", true, true);
    } else if (b.motion != "static" && b.motion != "skeleton") {
        try {
            parse_motion(b.motion);
        } catch (const Error&) {
            t.fail_at("motion", "must be \"static\", \"skeleton\", \"file\" or a procedural motion (walk, arm_raise, "
                                "torso_twist, squat, jump, spin), not \"", b.motion, "\".");
        }
    }
    b.motion_fps = t.number("motion_fps", b.motion_fps);
    if (!(b.motion_fps > 0.0)) t.fail_at("motion_fps", "must be positive.");
    const std::int64_t seed = t.integer("motion_seed", 0);
    if (seed < 0) t.fail_at("motion_seed", "must not be negative.");
    b.motion_seed = static_cast<std::uint64_t>(seed);
    b.loop = t.boolean("loop", false);
    t.finish();
    return b;
}

RunSettings read_scene(const toml::table& root, const fs::path& path) {
    RunSettings scene;
    scene.source = path;
    TableReader top(root, "", path);
    std::vector<TableReader> garments = top.tables("garment");
    PB4U_CHECK(!garments.empty(), "The scene file '", path.string(), "' names no garment: add a [garment] table.");
    if (garments.size() > 1) {
        top.fail_at("garment", "names ", garments.size(), " garments; a run simulates one garment (give each its own "
                    "scene file, or a catalogue with one run per garment).");
    }
    read_garment(garments.front(), scene);
    if (auto body = top.table("body")) scene.body_file = read_body(*body);
    if (auto sim = top.table("simulation")) {
        const std::int64_t frames = sim->integer("frames", scene.frames);
        if (frames < 1 || frames > 10000000) sim->fail_at("frames", "must be between 1 and 10000000.");
        scene.frames = static_cast<int>(frames);
        scene.fps = sim->number("fps", scene.fps);
        if (!(scene.fps > 0.0)) sim->fail_at("fps", "must be positive.");
        scene.weights_file = sim->path("weights", true, false);
        const std::string solver = sim->string("solver", solver_name(scene.solver));
        try {
            scene.solver = parse_solver(solver);
        } catch (const Error&) {
            sim->fail_at("solver", "must be \"gnn\", \"newton\" or \"vbd\", not \"", solver, "\".");
        }
        // absent: the weights' own refinement (scene.refine stays -1)
        constexpr std::int64_t kAbsent = std::numeric_limits<std::int64_t>::min();
        const std::int64_t refine = sim->integer("refine", kAbsent);
        if (refine != kAbsent) {
            if (refine < 0 || refine > 100000) sim->fail_at("refine", "must be between 0 and 100000.");
            scene.refine = static_cast<int>(refine);
        }
        if (scene.refine > 0 && scene.solver != SolverKind::Network) {
            sim->fail_at("refine", "refines the network's steps; it needs solver = \"gnn\".");
        }
        const std::int64_t k = sim->integer("k", scene.options.k);
        if (k < 0 || k > 100000) sim->fail_at("k", "must be a whole number from 0 (K from the mesh) to 100000.");
        scene.options.k = static_cast<int>(k);
        const std::int64_t newton = sim->integer("newton_iterations", scene.newton_iterations);
        if (newton < 1 || newton > 100000) sim->fail_at("newton_iterations", "must be between 1 and 100000.");
        scene.newton_iterations = static_cast<int>(newton);
        const std::int64_t vbd = sim->integer("vbd_iterations", scene.vbd_iterations);
        if (vbd < 1 || vbd > 100000) sim->fail_at("vbd_iterations", "must be between 1 and 100000.");
        scene.vbd_iterations = static_cast<int>(vbd);
        const std::int64_t substeps = sim->integer("substeps", scene.substeps);
        if (substeps < 1 || substeps > 1000) sim->fail_at("substeps", "must be between 1 and 1000.");
        scene.substeps = static_cast<int>(substeps);
        const double motion = sim->number("substep_motion", scene.substep_motion);
        if (!(motion >= 0.0 && motion <= 100.0)) {
            sim->fail_at("substep_motion", "must be 0 (no automatic substeps) or a distance in metres up to 100.");
        }
        scene.substep_motion = motion;
        const std::int64_t most = sim->integer("max_substeps", scene.max_substeps);
        if (most < 1 || most > 1000) sim->fail_at("max_substeps", "must be between 1 and 1000.");
        scene.max_substeps = static_cast<int>(most);
        if (scene.substeps > 1 && scene.solver == SolverKind::Network && scene.refine == 0) {
            sim->fail_at("substeps", "divides the frames of solver = \"newton\" or \"vbd\" and the network's refinement "
                                     "(refine = N); the network alone (refine = 0) steps whole frames.");
        }
        scene.step_filter = sim->boolean("step_filter", scene.step_filter);
        const double graze = sim->number("step_filter_graze", scene.step_filter_graze);
        if (!(graze >= 0.0 && graze <= 0.1)) sim->fail_at("step_filter_graze", "must be between 0 and 0.1 metres.");
        scene.step_filter_graze = graze;
        scene.start_search = sim->boolean("start_search", scene.start_search);
        const std::int64_t start_sweeps = sim->integer("start_sweeps", scene.start_sweeps);
        if (start_sweeps < 0 || start_sweeps > 1000) sim->fail_at("start_sweeps", "must be between 0 and 1000.");
        scene.start_sweeps = static_cast<int>(start_sweeps);
        scene.rigid_shift = sim->boolean("rigid_shift", scene.rigid_shift);
        const double above = sim->number("extra_sweeps_above", scene.extra_sweeps_above);
        if (!(above == 0.0 || (above > 1.0 && above <= 100.0))) {
            sim->fail_at("extra_sweeps_above", "must be 0 (off) or a stretch above 1 (up to 100).");
        }
        scene.extra_sweeps_above = above;
        const std::int64_t extra = sim->integer("extra_sweeps", scene.extra_sweeps);
        if (extra < -1 || extra > 10000) {
            sim->fail_at("extra_sweeps", "must be -1 (as many as the solve's own) or between 0 and 10000.");
        }
        scene.extra_sweeps = static_cast<int>(extra);
        scene.extra_sweeps_after_filter = sim->boolean("extra_sweeps_after_filter", scene.extra_sweeps_after_filter);
        sim->finish();
    }
    if (auto env = top.table("environment")) {
        scene.gravity = env->vec3("gravity", scene.gravity);
        scene.wind = env->vec3("wind", scene.wind);
        scene.friction = env->number("friction", scene.friction);
        if (scene.friction < 0.0) env->fail_at("friction", "must not be negative.");
        env->finish();
    }
    if (auto out = top.table("output")) {
        const fs::path output = out->path("path", false, false);
        if (!output.empty()) scene.outputs.push_back(output);
        scene.stats_json = out->path("stats_json", false, false);
        out->finish();
    }
    top.finish();
    for (const auto& p : scene.pins) {
        PB4U_CHECK(p.follow == PinFollow::Space || scene.body_file, "A pin in '", path.string(),
                   "' follows the body, but the scene has no [body].");
    }
    return scene;
}

}  // namespace

RunSettings load_scene(const fs::path& path) {
    std::error_code ec;
    PB4U_CHECK(fs::is_regular_file(path, ec), "The scene file '", path.string(), "' does not exist.");
    toml::table root;
    try {
        root = toml::parse_file(path.string());
    } catch (const toml::parse_error& e) {
        fail("The scene file '", path.string(), "' is not valid TOML (line ", e.source().begin.line, "): ",
             e.description(), ".");
    }
    return read_scene(root, path);
}

RunSettings load_scene_text(const std::string& text, const fs::path& path) {
    toml::table root;
    try {
        root = toml::parse(text, path.string());
    } catch (const toml::parse_error& e) {
        fail("The scene '", path.string(), "' is not valid TOML (line ", e.source().begin.line, "): ",
             e.description(), ".");
    }
    return read_scene(root, path);
}

}  // namespace pb4u
