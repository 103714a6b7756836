// pb4u_sim: the command-line simulator.
//
//     pb4u_sim --garment shirt.obj --body body.obj --frames 200 --out out/shirt.pc2
//
// Flags override a scene file (--scene). Errors are one line on stderr and exit code 1.
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <exception>
#include <filesystem>
#include <fstream>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>

#include "pb4u/atomic_file.hpp"
#include "pb4u/defaults.hpp"
#include "pb4u/error.hpp"
#include "pb4u/material.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/runner.hpp"
#include "pb4u/scene.hpp"
#include "pb4u/threads.hpp"
#include "pb4u/version.hpp"

namespace fs = std::filesystem;

namespace {

std::atomic<bool> g_stop{false};
extern "C" void on_interrupt(int) { g_stop = true; }

struct Options {
    std::string garment, body, scene, weights, body_motion, material, stats_json, scaling;
    std::vector<std::string> pins, out;
    std::optional<int> frames, k;
    std::string solver;
    std::optional<int> newton_iterations, vbd_iterations, refine, substeps, max_substeps;
    std::optional<double> substep_motion, step_filter_graze, extra_sweeps_above;
    std::optional<int> extra_sweeps, start_sweeps;
    std::string step_filter, start_search, rigid_shift, extra_after_filter;
    std::optional<double> fps, friction, scale, max_stretch, max_speed, drift_stretch;
    std::optional<int> drift_frames;
    std::string gravity, wind;
    std::string up = "y";
    int threads = 0;
    bool quiet = false;
    bool loop_motion = false;
    bool measure = false;
};

pb4u::Vec3 parse_vec3(const std::string& text, const char* flag) {
    std::stringstream in(text);
    std::vector<double> v;
    std::string part;
    while (std::getline(in, part, ',')) {
        try {
            size_t used = 0;
            v.push_back(std::stod(part, &used));
            PB4U_CHECK(used == part.size(), "");
        } catch (...) {
            pb4u::fail(flag, " needs three numbers X,Y,Z such as 0,-9.81,0; got '", text, "'.");
        }
    }
    PB4U_CHECK(v.size() == 3, flag, " needs three numbers X,Y,Z such as 0,-9.81,0; got '", text, "'.");
    return pb4u::Vec3(static_cast<pb4u::Scalar>(v[0]), static_cast<pb4u::Scalar>(v[1]), static_cast<pb4u::Scalar>(v[2]));
}

/// --pin: highest | lowest | loop=N | box=x0,y0,z0,x1,y1,z1 | indices=i,j,..., then @body to follow the body.
pb4u::PinSpec parse_pin(std::string text) {
    pb4u::PinSpec pin;
    const auto at = text.rfind("@body");
    if (at != std::string::npos && at + 5 == text.size()) {
        pin.follow = pb4u::PinFollow::Body;
        text = text.substr(0, at);
    }
    const auto eq = text.find('=');
    const std::string kind = text.substr(0, eq), value = eq == std::string::npos ? "" : text.substr(eq + 1);
    std::vector<double> numbers;
    std::stringstream in(value);
    std::string part;
    while (std::getline(in, part, ',')) {
        try {
            numbers.push_back(std::stod(part));
        } catch (...) {
            pb4u::fail("--pin '", text, "' has a value that is not a number: '", part, "'.");
        }
    }
    if (kind == "highest" || kind == "lowest") {
        pin.loop = kind;
    } else if (kind == "loop" && numbers.size() == 1) {
        pin.loop = value;
    } else if (kind == "box" && numbers.size() == 6) {
        pin.box = std::make_pair(pb4u::Vec3(float(numbers[0]), float(numbers[1]), float(numbers[2])),
                                 pb4u::Vec3(float(numbers[3]), float(numbers[4]), float(numbers[5])));
    } else if (kind == "indices" && !numbers.empty()) {
        for (const double n : numbers) pin.indices.push_back(static_cast<pb4u::Index>(n));
    } else {
        pb4u::fail("--pin '", text, "' is not a pin: use highest, lowest, loop=N, box=x0,y0,z0,x1,y1,z1 or ",
                   "indices=i,j,..., optionally followed by @body.");
    }
    return pin;
}

/// The shipped weights: next to the binary, in the install's data folder, or in the source tree.
fs::path default_weights(const char* argv0) {
    std::error_code ec;
    fs::path exe = fs::read_symlink("/proc/self/exe", ec);
    if (ec) exe = fs::absolute(argv0);
    const fs::path dir = exe.parent_path();
    for (const fs::path& p : {dir / "pb4u_default.h5", dir / ".." / "share" / "pb4u" / "pb4u_default.h5",
                              fs::path(PB4U_SOURCE_ASSETS) / "pb4u_default.h5"}) {
        if (fs::is_regular_file(p, ec)) return p;
    }
    pb4u::fail("The shipped weights pb4u_default.h5 were not found next to pb4u_sim or in its data folder; ",
               "give --weights FILE.");
}

bool is_tty() { return isatty(fileno(stderr)) != 0; }

/// The motions --body-motion names (anything else is a file): a still body, the body file's own
/// animation, and the procedural motions of the library's parser.
std::vector<std::string> motion_choices() {
    std::vector<std::string> names = {"static", "skeleton"};
    for (const std::string& n : pb4u::procedural_motion_names()) names.push_back(n);
    return names;
}

std::string join(const std::vector<std::string>& parts) {
    std::string out;
    for (const std::string& p : parts) out += (out.empty() ? "" : ", ") + p;
    return out;
}

/// The settings of a run: the scene file's (if any), with the flags laid over them.
pb4u::RunSettings settings_of(const Options& o) {
    pb4u::RunSettings scene;
    if (!o.scene.empty()) {
        scene = pb4u::load_scene(o.scene);
    } else {
        PB4U_CHECK(!o.garment.empty(), "Give a garment (--garment FILE) or a scene file (--scene FILE).");
    }
    pb4u::LoadOptions load;
    if (o.scale) load.scale = *o.scale;
    load.up = o.up == "z" ? pb4u::UpAxis::Z : pb4u::UpAxis::Y;
    if (!o.garment.empty()) scene.garment_file = pb4u::MeshFile{o.garment, load};
    if (!o.body.empty()) {
        pb4u::BodyFile b = scene.body_file.value_or(pb4u::BodyFile{});
        b.mesh = pb4u::MeshFile{o.body, load};
        scene.body_file = b;
    }
    if (!o.body_motion.empty()) {
        PB4U_CHECK(scene.body_file.has_value(), "--body-motion needs a body (--body FILE).");
        const std::vector<std::string> named = motion_choices();
        if (std::find(named.begin(), named.end(), o.body_motion) != named.end()) {
            scene.body_file->motion = o.body_motion;
        } else {
            scene.body_file->motion = "file";
            scene.body_file->motion_file = o.body_motion;
        }
    }
    if (o.loop_motion) {
        PB4U_CHECK(scene.body_file.has_value(), "--loop-motion needs a body (--body FILE).");
        scene.body_file->loop = true;
    }
    if (!o.material.empty()) scene.material = pb4u::parse_material(o.material);
    for (const std::string& p : o.pins) scene.pins.push_back(parse_pin(p));
    if (!o.gravity.empty()) scene.gravity = parse_vec3(o.gravity, "--gravity");
    if (!o.wind.empty()) scene.wind = parse_vec3(o.wind, "--wind");
    if (o.friction) scene.friction = *o.friction;
    if (o.frames) scene.frames = *o.frames;
    if (o.fps) scene.fps = *o.fps;
    if (!o.weights.empty()) scene.weights_file = o.weights;
    // outputs: the flags' (each format once), else the scene file's
    if (!o.out.empty()) scene.outputs.assign(o.out.begin(), o.out.end());
    if (!o.stats_json.empty()) scene.stats_json = o.stats_json;
    if (o.k) scene.options.k = *o.k;
    if (!o.solver.empty()) scene.solver = pb4u::parse_solver(o.solver);
    if (o.newton_iterations) scene.newton_iterations = *o.newton_iterations;
    if (o.vbd_iterations) scene.vbd_iterations = *o.vbd_iterations;
    if (o.refine) scene.refine = *o.refine;
    if (o.substeps) scene.substeps = *o.substeps;
    if (o.substep_motion) scene.substep_motion = *o.substep_motion;
    if (o.max_substeps) scene.max_substeps = *o.max_substeps;
    if (!o.step_filter.empty()) scene.step_filter = o.step_filter == "on";
    if (o.step_filter_graze) scene.step_filter_graze = *o.step_filter_graze;
    if (!o.start_search.empty()) scene.start_search = o.start_search == "on";
    if (o.start_sweeps) scene.start_sweeps = *o.start_sweeps;
    if (!o.rigid_shift.empty()) scene.rigid_shift = o.rigid_shift == "on";
    if (o.extra_sweeps_above) scene.extra_sweeps_above = *o.extra_sweeps_above;
    if (o.extra_sweeps) scene.extra_sweeps = *o.extra_sweeps;
    if (!o.extra_after_filter.empty()) scene.extra_sweeps_after_filter = o.extra_after_filter == "on";
    PB4U_CHECK(scene.substeps == 1 || scene.solver != pb4u::SolverKind::Network || scene.refine != 0,
               "--substeps divides the frames of --solver newton or vbd and of the network's refinement "
               "(--refine N); the network alone (--refine 0) steps whole frames.");
    PB4U_CHECK(!o.vbd_iterations || scene.solver == pb4u::SolverKind::BlockDescent,
               "--vbd-iters sets the iterations of --solver vbd; use --refine N to refine the network's steps.");
    PB4U_CHECK(scene.refine <= 0 || scene.solver == pb4u::SolverKind::Network, "--refine refines the network's "
               "steps; it cannot be combined with --solver ", pb4u::solver_name(scene.solver), ".");
    if (!o.scaling.empty()) scene.options.scaling = pb4u::parse_scaling(o.scaling);
    if (o.max_stretch) scene.options.divergence.max_stretch = *o.max_stretch;
    if (o.max_speed) scene.options.divergence.max_speed = *o.max_speed;
    if (o.drift_stretch) scene.options.divergence.drift_stretch = *o.drift_stretch;
    if (o.drift_frames) scene.options.divergence.drift_frames = *o.drift_frames;
    scene.measure = o.measure;
    return scene;
}

/// The run's summary line and the files it wrote, on stderr.
void print_summary(const pb4u::RunResult& result, const pb4u::RunSettings& settings) {
    std::vector<double> ms = result.frame_ms;
    std::sort(ms.begin(), ms.end());
    const double median = ms.empty() ? 0.0 : ms[ms.size() / 2];
    const double str = result.stretch.empty() ? 0 : *std::max_element(result.stretch.begin(), result.stretch.end());
    std::string measured = "energy and penetration not measured (--measure)";
    if (result.measured) {
        double total = 0;
        for (const auto& [term, v] : result.energy) {
            for (const double x : v) total += x;
        }
        const double pen =
            result.penetration.empty() ? 0 : *std::max_element(result.penetration.begin(), result.penetration.end());
        char text[128];
        std::snprintf(text, sizeof text, "energy %.4g J/frame, penetration max %.2f%%",
                      total / std::max(result.frames_done(), 1), 100.0 * pen);
        measured = text;
    }
    std::fprintf(stderr, "pb4u_sim: %d frames%s, %d vertices, K %d, %.1f ms/frame (median), %s, stretch max %.3f\n",
                 result.frames_done(), result.interrupted ? " (interrupted)" : "", result.vertices, result.k,
                 median, measured.c_str(), str);
    for (const fs::path& out : settings.outputs) std::fprintf(stderr, "pb4u_sim: wrote %s\n", out.string().c_str());
    if (!settings.stats_json.empty()) {
        std::fprintf(stderr, "pb4u_sim: wrote %s\n", settings.stats_json.string().c_str());
    }
}

int run(const Options& o, const char* argv0) {
    if (o.threads > 0) pb4u::set_num_threads(o.threads);
    const pb4u::RunSettings settings = settings_of(o);   // pb4u::run checks the outputs before anything runs
    // the shipped default is looked up only when the run names no weights
    const fs::path fallback = settings.weights_file.empty() ? default_weights(argv0) : fs::path();

    std::signal(SIGINT, on_interrupt);
    std::signal(SIGTERM, on_interrupt);
    const bool bar = !o.quiet && is_tty();
    const auto started = std::chrono::steady_clock::now();
    auto progress = [&](const pb4u::FrameReport& f) {
        if (bar) {
            const double elapsed =
                std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
            const double fps = f.frame / std::max(elapsed, 1e-9);
            const int width = 30, filled = width * f.frame / f.frames;
            std::fprintf(stderr, "\r[%s%s] frame %d/%d  %.1f frames/s  ETA %.0f s  ", std::string(filled, '#').c_str(),
                         std::string(width - filled, '.').c_str(), f.frame, f.frames, fps, (f.frames - f.frame) / fps);
            std::fflush(stderr);
        }
        return !g_stop.load();
    };
    const pb4u::RunResult result = pb4u::run(settings, fallback, progress);
    if (bar) std::fprintf(stderr, "\n");
    if (!o.quiet) print_summary(result, settings);
    return result.interrupted ? 130 : 0;
}

/// Checks of flag values that say what is expected in words (CLI11's range checks print the
/// largest double in full).
CLI::Validator whole_number(long long least, const std::string& words) {
    return CLI::Validator(
        [least, words](std::string& text) -> std::string {
            long long v = 0;
            size_t used = 0;
            try {
                v = std::stoll(text, &used);
            } catch (const std::exception&) {
                used = 0;
            }
            if (used != text.size() || text.empty() || v < least) return "must be " + words + ", not " + text;
            return {};
        },
        "");
}
CLI::Validator number(bool zero_allowed) {
    return CLI::Validator(
        [zero_allowed](std::string& text) -> std::string {
            double v = 0;
            size_t used = 0;
            try {
                v = std::stod(text, &used);
            } catch (const std::exception&) {
                used = 0;
            }
            const bool ok = used == text.size() && !text.empty() && std::isfinite(v) && (zero_allowed ? v >= 0 : v > 0);
            if (!ok) return std::string(zero_allowed ? "must be a number, 0 or more" : "must be a positive number") + ", not " + text;
            return {};
        },
        "");
}
/// A default in the help, as short as it reads (no trailing zeros).
std::string number_text(double v) {
    std::ostringstream out;
    out << v;
    return out.str();
}
/// The defaults the help states, read from the one description of a run.
const pb4u::RunSettings kRun;
const pb4u::DivergenceLimits kLimits;
const CLI::Validator kPositiveWhole = whole_number(1, "a positive whole number");
const CLI::Validator kWholeOrZero = whole_number(0, "a whole number, 0 or more");
const CLI::Validator kPositive = number(false);
const CLI::Validator kPositiveOrZero = number(true);

}  // namespace

int main(int argc, char** argv) {
    CLI::App app{"pb4u_sim " PB4U_VERSION_STRING " - resolution-adaptive garment simulation on the CPU"};
    Options o;
    app.add_option("--garment,-g", o.garment, "garment mesh (OBJ, PLY, STL, glTF/GLB, FBX, COLLADA)");
    app.add_option("--body,-b", o.body, "body mesh (optional; without it the garment is in free space)");
    app.add_option("--frames,-n", o.frames, "frames to simulate (default " + number_text(kRun.frames) + ", or the scene file's)")
        ->check(kPositiveWhole);
    app.add_option("--fps", o.fps, "frames per second (default " + number_text(kRun.fps) + ")")->check(kPositive);
    app.add_option("--weights,-w", o.weights, "weight file (default: the shipped pb4u_default.h5)");
    app.add_option("--scene,-s", o.scene, "scene file (TOML, see assets/scene.toml); flags override it");
    app.add_option("--body-motion", o.body_motion,
                   "static, skeleton (the body file's animation), " + join(pb4u::procedural_motion_names()) +
                       ", or a file: a PC2 cache or an OBJ sequence (folder or body_####.obj)");
    app.add_flag("--loop-motion", o.loop_motion, "repeat the body motion when the simulation outlasts it");
    app.add_option("--material,-m", o.material,
                   "cotton, silk, denim, leather, or values: mu=...,lambda=...,bending=...,density=... (after a preset)");
    app.add_option("--pin", o.pins,
                   "pinned vertices: highest, lowest, loop=N, box=x0,y0,z0,x1,y1,z1 or indices=i,j,...; "
                   "append @body to follow the body (repeatable)");
    app.add_option("--gravity", o.gravity, "gravity X,Y,Z in m/s² (default 0,-9.81,0)");
    app.add_option("--wind", o.wind, "wind as an acceleration X,Y,Z in m/s² (default none)");
    app.add_option("--friction", o.friction,
                   "garment-body friction coefficient (default " + number_text(pb4u::defaults::kFriction) +
                       "; 0 turns it off)")
        ->check(kPositiveOrZero);
    app.add_option("--threads", o.threads, "threads (default: PB4U_NUM_THREADS or all processors)")
        ->check(kPositiveWhole);
    app.add_option("--k", o.k, "force the number of propagation steps K (default: from the mesh's edge length)")
        ->check(kPositiveWhole);
    app.add_option("--scaling", o.scaling, "update scaling: vertex, global, off or observed (log S_i a feature, the update unscaled; default: the weights')")
        ->check(CLI::IsMember({"vertex", "global", "off", "observed"}));
    app.add_option("--solver", o.solver,
                   "gnn (the network, default), newton (each frame's optimum of the same energy, by Newton's "
                   "method with CHOLMOD) or vbd (vertex block descent on that energy from the inertial prediction); "
                   "default: the scene file's, else gnn")
        ->check(CLI::IsMember({"gnn", "newton", "vbd"}));
    app.add_option("--newton-iters", o.newton_iterations, "cap on Newton iterations per frame (default " + number_text(kRun.newton_iterations) + ")")
        ->check(kPositiveWhole);
    app.add_option("--vbd-iters", o.vbd_iterations, "block descent iterations per frame with --solver vbd (default " +
                       number_text(kRun.vbd_iterations) + ")")
        ->check(kPositiveWhole);
    app.add_option("--refine", o.refine,
                   "block descent iterations on the energy after each network step (default: the weights' own, "
                   "those the network was trained with; 0: the network alone)")
        ->check(kWholeOrZero);
    app.add_option("--substeps", o.substeps,
                   "with --solver newton or vbd, or the network with --refine N: solves per frame, each over 1/N of "
                   "it with the body moved linearly between frames; refined, each substep starts from its share of "
                   "the network's step (default 1)")
        ->check(whole_number(1, "a positive whole number"));
    app.add_option("--substep-motion", o.substep_motion,
                   "automatic substeps for --solver newton or vbd and the refinement: each frame takes as many "
                   "substeps as keep every body vertex near the garment within this many metres of motion per "
                   "substep, at least --substeps and at most --max-substeps (0: off; default " +
                       number_text(kRun.substep_motion) + ")")
        ->check(kPositiveOrZero);
    app.add_option("--max-substeps", o.max_substeps,
                   "the most substeps a frame takes with --substep-motion, --substeps where that is more (default " +
                       number_text(kRun.max_substeps) + ")")
        ->check(whole_number(1, "a positive whole number"));
    app.add_option("--step-filter", o.step_filter,
                   "on (default) or off: after each Newton, block descent or refinement step, a garment vertex whose "
                   "path entered the body (continuous collision against its moving triangles) is put back on its surface")
        ->check(CLI::IsMember({"on", "off"}));
    app.add_option("--step-filter-graze", o.step_filter_graze,
                   "metres: the step filter leaves a path that comes out of the body again after cutting at most this "
                   "deep into it, a vertex that slid over a bump (a nose, a shoulder) within the step (default 0.002; 0 "
                   "corrects every entry)")
        ->check(CLI::Range(0.0, 0.1));
    app.add_option("--start-search", o.start_search,
                   "on (default) or off: with --refine, start the sweeps from whichever of the network's step and the "
                   "inertial prediction (with gravity too, clear of the body) has the lowest potential")
        ->check(CLI::IsMember({"on", "off"}));
    app.add_option("--start-sweeps", o.start_sweeps,
                   "N: with --refine and the start search, judge each start by the potential after N sweeps from it "
                   "rather than by its own (N more sweeps a start; default 0: by their own potentials)")
        ->check(CLI::Range(0, 1000));
    app.add_option("--rigid-shift", o.rigid_shift,
                   "on (default) or off: with --solver vbd or --refine, before each sweep move the whole garment by "
                   "the translation that lowers the potential most (not with pins)")
        ->check(CLI::IsMember({"on", "off"}));
    app.add_option("--extra-sweeps-above", o.extra_sweeps_above,
                   "with --solver vbd or --refine: a solve whose result has an edge stretched past this many times "
                   "its rest length gets --extra-sweeps more sweeps, once (default " +
                       number_text(kRun.extra_sweeps_above) + "; 0: off)")
        ->check(kPositiveOrZero);
    app.add_option("--extra-sweeps", o.extra_sweeps,
                   "the sweeps that --extra-sweeps-above adds (default: as many as the solve's own)")
        ->check(kWholeOrZero);
    app.add_option("--extra-sweeps-after-filter", o.extra_after_filter,
                   std::string("on or off (default ") + (kRun.extra_sweeps_after_filter ? "on" : "off") +
                       "): check --extra-sweeps-above once more on the step filter's result, and sweep on from there")
        ->check(CLI::IsMember({"on", "off"}));
    app.add_option("--max-stretch", o.max_stretch,
                   "stop with an error when an edge stretches past this many times its rest length (default " +
                       number_text(kLimits.max_stretch) + "; 0: off)")
        ->check(kPositiveOrZero);
    app.add_option("--max-speed", o.max_speed, "stop with an error when a vertex moves faster, in m/s (default " + number_text(kLimits.max_speed) +
                       "; 0: off)")
        ->check(kPositiveOrZero);
    app.add_option("--drift-stretch", o.drift_stretch,
                   "stop with an error when the largest edge stays stretched past this many times its rest length "
                   "for --drift-frames frames in a row (default " + number_text(kLimits.drift_stretch) + "; 0: off)")
        ->check(kPositiveOrZero);
    app.add_option("--drift-frames", o.drift_frames, "frames in a row for --drift-stretch (default " + number_text(kLimits.drift_frames) + "; 0: off)")
        ->check(kWholeOrZero);
    app.add_option("--out,-o", o.out,
                   "output: a folder or name_####.obj (OBJ sequence), .pc2 (point cache, first frame as .obj "
                   "beside it) or .h5 (everything); repeat it to write several");
    app.add_option("--stats-json", o.stats_json, "write a summary of the run as JSON");
    app.add_option("--scale", o.scale, "unit scale of the input meshes (0.01 for centimetres)")
        ->check(kPositive);
    app.add_option("--up", o.up, "up axis of the input files")->check(CLI::IsMember({"y", "z"}));
    app.add_flag("--quiet,-q", o.quiet, "print nothing but errors");
    app.add_flag("--measure", o.measure, "measure every frame's energies and penetration for the summary line (on "
                 "with --stats-json and .h5 outputs)");
    app.set_version_flag("--version", PB4U_VERSION_STRING);
    try {
        app.parse(argc, argv);
    } catch (const CLI::CallForHelp& e) {
        return app.exit(e);
    } catch (const CLI::CallForAllHelp& e) {
        return app.exit(e);
    } catch (const CLI::CallForVersion& e) {
        return app.exit(e);
    } catch (const CLI::ParseError& e) {
        std::fprintf(stderr, "pb4u_sim: error: %s (see --help)\n", e.what());
        return 2;
    }
    try {
        return run(o, argv[0]);
    } catch (const std::exception& e) {
        std::fprintf(stderr, "pb4u_sim: error: %s\n", e.what());
        return 1;
    }
}
