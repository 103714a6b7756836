// The inference engine on its own: shapes, K, stages that run or not, thread-count invariance,
// pins, and errors. Parity with torch is tested from Python (tests/python/test_parity.py).
#include <catch2/catch.hpp>

#include "fixtures.hpp"
#include "pb4u/error.hpp"
#include "pb4u/simulator.hpp"
#include "pb4u/threads.hpp"
#include "pb4u/weights.hpp"

using namespace pb4u;

namespace {

const Weights& default_weights() {
    static const Weights w = load_weights(PB4U_SOURCE_DIR "/assets/pb4u_default.h5");
    return w;
}

struct Sheet {
    MatX3 v;
    MatX3i f;
    Sheet(int n = 24, double size = 0.5) { test::grid(n, size, v, f); }
};

MatX3 run(Simulator& sim, const MatX3& x0, int frames, const BodyFrame& body = {}) {
    MatX3 prev = x0, x = x0, next(x0.rows(), 3);
    const FrameParams p;
    for (int t = 0; t < frames; ++t) {
        sim.step(x, prev, p, body, next);
        prev.swap(x);
        x.swap(next);
    }
    return x;
}

}  // namespace

TEST_CASE("the engine steps a sheet: K from the formula, finite positions, absent stages absent") {
    const Sheet s;
    Simulator sim(default_weights(), s.v, s.f);
    const ModelConfig& c = default_weights().config;
    const double mean = sim.rest_geometry().mean_edge_length;
    CHECK(sim.steps() == std::max(1, static_cast<int>(std::floor(c.k_base * c.l_base / mean + 1e-9))));
    const MatX3 x = run(sim, s.v, 3);
    CHECK(x.allFinite());
    // free fall: the sheet moves down under gravity
    CHECK(x.col(1).mean() < 0.0f);
    const StageTimes& t = sim.last_timings();
    CHECK_FALSE(t.ran(Stage::Contact));   // no body: no contact stage at all
    CHECK(t.ran(Stage::Features));
    CHECK(t.ran(Stage::Propagation));
    CHECK(t.ran(Stage::Mgn));
    CHECK(sim.last_world_edges() == 0);
}

TEST_CASE("forced K and update scaling override the weights") {
    const Sheet s;
    Simulator forced(default_weights(), s.v, s.f, SimulatorOptions{3, "global"});
    CHECK(forced.steps() == 3);
    CHECK(forced.scaling() == "global");
    CHECK_THROWS_AS(Simulator(default_weights(), s.v, s.f, SimulatorOptions{0, "sideways"}), Error);
    CHECK_THROWS_AS(Simulator(default_weights(), s.v, s.f, SimulatorOptions{-2, ""}), Error);
}

TEST_CASE("results do not depend on the number of threads") {
    const Sheet s(30);
    MatX3 sphere_v;
    MatX3i sphere_f;
    test::sphere(0.2, 16, 32, sphere_v, sphere_f);
    sphere_v.col(1).array() -= 0.21f;   // just under the sheet: contact everywhere near the middle
    sphere_v.col(0).array() += 0.25f;
    sphere_v.col(2).array() += 0.25f;
    const BodyQuery body(sphere_v, sphere_f);
    const BodyFrame frame(&body, sphere_v.data(), static_cast<Index>(sphere_v.rows()));
    const int before = num_threads();
    set_num_threads(1);
    Simulator one(default_weights(), s.v, s.f);
    const MatX3 a = run(one, s.v, 2, frame);
    CHECK(one.last_world_edges() > 0);
    set_num_threads(2);
    Simulator two(default_weights(), s.v, s.f);
    const MatX3 b = run(two, s.v, 2, frame);
    set_num_threads(before);
    CHECK((a - b).cwiseAbs().maxCoeff() == 0.0f);
    CHECK(one.last_timings().ran(Stage::Contact));
}

TEST_CASE("pinned vertices follow their targets exactly") {
    const Sheet s;
    Simulator sim(default_weights(), s.v, s.f);
    std::vector<std::uint8_t> mask(static_cast<size_t>(s.v.rows()), 0);
    for (Index i = 0; i <= 24; ++i) mask[static_cast<size_t>(i)] = 1;   // one edge of the sheet
    MatX3 targets = s.v;
    targets.col(1).array() += 0.01f;
    sim.set_pins(mask, targets);
    CHECK(sim.has_pins());
    const MatX3 x = run(sim, s.v, 4);
    for (Index i = 0; i <= 24; ++i) CHECK((x.row(i) - targets.row(i)).norm() == 0.0f);
    CHECK(x.row(s.v.rows() - 1)[1] < 0.0f);   // a free corner falls
}

TEST_CASE("bad input to the engine gets a sentence") {
    const Sheet s;
    Simulator sim(default_weights(), s.v, s.f);
    MatX3 wrong(5, 3), next(s.v.rows(), 3);
    wrong.setZero();
    CHECK_THROWS_WITH(sim.step(wrong, wrong, {}, {}, next), Catch::Contains("vertices"));
    FrameParams p;
    p.dt = 0;
    CHECK_THROWS_WITH(sim.step(s.v, s.v, p, {}, next), Catch::Contains("time step"));
    const MatX3 empty(0, 3);
    const MatX3i no_faces(0, 3);
    CHECK_THROWS_AS(Simulator(default_weights(), empty, no_faces), Error);
    std::vector<std::uint8_t> short_mask(3, 1);
    CHECK_THROWS_WITH(sim.set_pins(short_mask, s.v), Catch::Contains("pin mask"));
}
