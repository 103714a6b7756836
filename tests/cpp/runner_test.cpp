// The whole run (pb4u::run_simulation): what it measures only when asked, frames streamed to the
// writers as they are simulated, outputs whole or not at all, pins, interruption and errors.
#include <catch2/catch.hpp>

#include <filesystem>

#include "fixtures.hpp"
#include "pb4u/error.hpp"
#include "pb4u/motion.hpp"
#include "pb4u/outputs.hpp"
#include "pb4u/runner.hpp"
#include "pb4u/scene.hpp"
#include "pb4u/weights.hpp"

using namespace pb4u;
namespace fs = std::filesystem;

namespace {

/// A 0.5 m sheet just above a sphere, with the default weights and the network alone.
RunSettings sheet_on_sphere(int frames) {
    static const Weights w = load_weights(PB4U_SOURCE_DIR "/assets/pb4u_default.h5");
    RunSettings s;
    test::grid(12, 0.5, s.garment.vertices, s.garment.faces);
    s.garment.vertices.col(1).array() += 0.01f;
    Mesh body;
    test::sphere_under_sheet(0.2, 0.0, 12, 16, body.vertices, body.faces);
    s.body = body;
    s.weights = w;
    s.frames = frames;
    s.refine = 0;
    // the run, not the network's quality, is under test: no guard
    s.options.divergence.max_stretch = 0;
    s.options.divergence.max_speed = 0;
    s.options.divergence.drift_frames = 0;
    return s;
}

/// Keeps what a writer is given.
class Recorder : public FrameWriter {
public:
    std::vector<MatX3> garment, body;
    bool finished = false;
    void frame(const MatX3& g, const MatX3* b) override {
        garment.push_back(g);
        if (b != nullptr) body.push_back(*b);
    }
    void finish(const RunResult&) override { finished = true; }
};

bool no_files_but(const fs::path& dir, size_t expected) {
    size_t n = 0;
    for (const auto& entry : fs::directory_iterator(dir)) {
        (void)entry;
        ++n;
    }
    return n == expected;
}

}  // namespace

TEST_CASE("a run measures energy and penetration only when asked") {
    RunSettings s = sheet_on_sphere(4);
    const RunResult plain = run_simulation(s);
    CHECK_FALSE(plain.measured);
    CHECK(plain.energy.empty());
    CHECK(plain.penetration.empty());
    CHECK(plain.timing.count("energy") == 0);
    CHECK(plain.stretch.size() == 4);
    s.measure = true;
    const RunResult measured = run_simulation(s);
    CHECK(measured.measured);
    CHECK(measured.penetration.size() == 4);
    REQUIRE(measured.energy.count("stretching") == 1);
    CHECK(measured.energy.at("stretching").size() == 4);
    CHECK(measured.energy.count("collision") == 1);
    CHECK(measured.timing.at("energy").size() == 4);
    // measuring changes nothing that is simulated
    REQUIRE(measured.garment.size() == plain.garment.size());
    for (size_t t = 0; t < plain.garment.size(); ++t) CHECK(measured.garment[t] == plain.garment[t]);
}

TEST_CASE("the writers get every frame as it is simulated, the same as the kept frames") {
    RunSettings s = sheet_on_sphere(5);
    const RunResult kept = run_simulation(s);
    CHECK(kept.frames_done() == 5);
    REQUIRE(kept.garment.size() == 6);
    CHECK(kept.body.size() == 6);
    s.keep_frames = false;
    Recorder rec;
    const RunResult streamed = run_simulation(s, nullptr, {&rec});
    CHECK(streamed.garment.empty());
    CHECK(streamed.frames_done() == 5);
    CHECK(rec.finished);
    REQUIRE(rec.garment.size() == 6);
    CHECK(rec.body.size() == 6);
    for (size_t t = 0; t < rec.garment.size(); ++t) CHECK(rec.garment[t] == kept.garment[t]);
    CHECK_THROWS_AS(write_result(streamed, fs::temp_directory_path() / "pb4u_never.pc2", s, "w"), Error);
}

TEST_CASE("streamed outputs equal the ones written at the end, and only finished runs leave files") {
    const fs::path dir = test::temp_dir("runner_outputs");
    RunSettings s = sheet_on_sphere(3);
    const RunResult kept = run_simulation(s);
    write_result(kept, dir / "end.pc2", s, "w");
    s.keep_frames = false;
    std::unique_ptr<FrameWriter> pc2 = open_output(dir / "streamed.pc2", s, "w");
    std::unique_ptr<FrameWriter> seq = open_output(dir / "seq", s, "w");
    run_simulation(s, nullptr, {pc2.get(), seq.get()});
    const PointCache a = read_pc2(dir / "end.pc2"), b = read_pc2(dir / "streamed.pc2");
    REQUIRE(a.frames.size() == 4);
    REQUIRE(b.frames.size() == 4);
    for (size_t t = 0; t < a.frames.size(); ++t) CHECK(a.frames[t] == b.frames[t]);
    CHECK(read_obj_sequence((dir / "seq" / "frame_####.obj").string()).size() == 4);
    CHECK(fs::exists(dir / "streamed.obj"));   // the topology beside the cache

    // a run that throws (here: a divergence at once) leaves nothing behind, not even temporary files
    const fs::path failed = test::temp_dir("runner_failed");
    RunSettings bad = sheet_on_sphere(3);
    bad.keep_frames = false;
    bad.options.divergence.max_stretch = 1.0 + 1e-9;
    {
        std::unique_ptr<FrameWriter> p = open_output(failed / "x.pc2", bad, "w");
        std::unique_ptr<FrameWriter> h = open_output(failed / "x.h5", bad, "w");
        std::unique_ptr<FrameWriter> o = open_output(failed / "seq", bad, "w");
        CHECK_THROWS_AS(run_simulation(bad, nullptr, {p.get(), h.get(), o.get()}), Error);
    }
    CHECK(no_files_but(failed, 1));   // the sequence's folder, empty
    CHECK(no_files_but(failed / "seq", 0));
}

TEST_CASE("a run stopped by its progress callback finishes its outputs with the frames done") {
    const fs::path dir = test::temp_dir("runner_interrupted");
    RunSettings s = sheet_on_sphere(50);
    s.keep_frames = false;
    std::unique_ptr<FrameWriter> out = open_output(dir / "x.pc2", s, "w");
    const RunResult r = run_simulation(s, [](const FrameReport& f) { return f.frame < 3; }, {out.get()});
    CHECK(r.interrupted);
    CHECK(r.frames_done() == 3);
    CHECK(read_pc2(dir / "x.pc2").frames.size() == 4);
}

TEST_CASE("pins hold in a run, and bad settings get a sentence") {
    RunSettings s = sheet_on_sphere(4);
    PinSpec pin;
    pin.indices = {0, 12};
    s.pins = {pin};
    const RunResult r = run_simulation(s);
    REQUIRE(r.garment.size() == 5);
    CHECK(r.garment.back().row(0) == r.garment.front().row(0));
    CHECK(r.garment.back().row(12) == r.garment.front().row(12));
    CHECK(std::find(r.effects.begin(), r.effects.end(), "pins") != r.effects.end());

    RunSettings none = sheet_on_sphere(0);
    CHECK_THROWS_WITH(run_simulation(none), Catch::Contains("at least 1"));
    PinSpec outside;
    outside.indices = {100000};
    s.pins = {outside};
    CHECK_THROWS_WITH(run_simulation(s), Catch::Contains("is not a vertex of the garment"));
}

TEST_CASE("with refinement the guard checks the refined result and a torn network step is not kept", "[runner][start]") {
    RunSettings s = sheet_on_sphere(6);
    s.options.divergence = DivergenceLimits{};   // the guard at its defaults
    s.weights.config.output_scale *= 1000.0;     // the network's step throws every vertex metres away
    s.refine = 0;
    CHECK_THROWS_WITH(run_simulation(s), Catch::Contains("diverged at frame 1"));
    s.refine = 3;
    const RunResult refined = run_simulation(s);
    CHECK(refined.frames == 6);
    REQUIRE(refined.starts.size() == 6);
    for (const BlockDescentStart start : refined.starts) CHECK(start != BlockDescentStart::Guess);
    for (const double stretch : refined.stretch) CHECK(stretch < 1.5);
    // without the search the sweeps start from the torn step and the refined result trips the guard
    s.start_search = false;
    CHECK_THROWS_WITH(run_simulation(s), Catch::Contains("diverged at frame 1"));
}

TEST_CASE("pb4u::run reads the files a scene names, streams its outputs and writes its summary", "[runner][scene]") {
    const fs::path dir = test::temp_dir("runner_run");
    MatX3 v;
    MatX3i f;
    test::grid(8, 0.4, v, f);
    save_obj(dir / "sheet.obj", v, f);
    RunSettings s = load_scene_text("[garment]\nmesh = \"sheet.obj\"\n[simulation]\nframes = 3\nrefine = 0\n"
                                    "[output]\npath = \"sheet.h5\"\nstats_json = \"stats.json\"\n",
                                    dir / "scene.toml");
    s.outputs.push_back(dir / "sheet.pc2");
    CHECK_THROWS_WITH(run(s), Catch::Contains("no default weights"));
    CHECK_FALSE(fs::exists(dir / "sheet.h5"));
    const RunResult r = run(s, PB4U_SOURCE_DIR "/assets/pb4u_default.h5");
    CHECK(r.frames_done() == 3);
    CHECK(r.garment.empty());   // streamed, not kept
    CHECK(r.measured);          // an .h5 and a summary ask for the energies
    CHECK(read_pc2(dir / "sheet.pc2").frames.size() == 4);
    CHECK(fs::file_size(dir / "sheet.h5") > 0);
    CHECK(fs::file_size(dir / "stats.json") > 0);

    // the same run given in memory is the same run
    RunSettings memory;
    memory.garment = load_mesh(dir / "sheet.obj");
    memory.weights = load_weights(PB4U_SOURCE_DIR "/assets/pb4u_default.h5");
    memory.frames = 3;
    memory.refine = 0;
    const RunResult kept = run_simulation(memory);
    CHECK(read_pc2(dir / "sheet.pc2").frames.back() == kept.garment.back());

    // an output that cannot be written is refused before anything runs
    s.outputs = {dir / "sheet.xyz"};
    CHECK_THROWS_AS(run(s, PB4U_SOURCE_DIR "/assets/pb4u_default.h5"), Error);
    // settings that mean nothing are refused with a sentence
    memory.solver = SolverKind::Newton;
    memory.refine = 3;
    CHECK_THROWS_WITH(run_simulation(memory), Catch::Contains("cannot be combined"));
}
