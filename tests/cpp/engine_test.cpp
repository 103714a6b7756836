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
    Simulator forced(default_weights(), s.v, s.f, SimulatorOptions{3, UpdateScaling::Global, {}});
    CHECK(forced.steps() == 3);
    CHECK(forced.scaling() == UpdateScaling::Global);
    CHECK_THROWS_WITH(parse_scaling("sideways"), Catch::Contains("choose vertex, global, off or observed"));
    CHECK_THROWS_WITH(parse_propagation("sideways"), Catch::Contains("choose gated, edge_mlp or none"));
    CHECK(parse_scaling(scaling_name(UpdateScaling::Off)) == UpdateScaling::Off);
    CHECK(parse_scaling(scaling_name(UpdateScaling::Observed)) == UpdateScaling::Observed);
    CHECK(parse_propagation(propagation_name(Propagation::EdgeMlp)) == Propagation::EdgeMlp);
    CHECK_THROWS_AS(Simulator(default_weights(), s.v, s.f, SimulatorOptions{-2, std::nullopt, {}}), Error);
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
    // the pins, not the network's stability: the guard off
    Simulator sim(default_weights(), s.v, s.f, SimulatorOptions{0, std::nullopt, DivergenceLimits{0.0, 0.0, 0.0, 0}});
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

TEST_CASE("the divergence guard measures every step and stops at its limits", "[engine][guard]") {
    const Sheet s(6, 0.5);
    const Topology topo = build_topology(static_cast<Index>(s.v.rows()), s.f);
    const GuardEdges guard = GuardEdges::of(s.v, topo);
    CHECK(guard.edges.rows() == topo.edges.rows());   // a regular sheet: every edge is measured
    const double dt = 1.0 / 30.0;
    const DivergenceLimits limits;

    SECTION("a still result is healthy") {
        const StepHealth h = measure_step(guard, s.v, s.v, dt);
        CHECK(h.max_stretch == Approx(1.0));
        CHECK(h.max_speed == 0.0);
        CHECK_NOTHROW(check_step(h, limits));
    }
    SECTION("an edge stretched past the limit names its vertex") {
        MatX3 x = s.v;
        x.row(0) += Vec3(5.0f * 0.5f / 6.0f, 0.0f, 0.0f).transpose() * -1.0f;   // vertex 0 pulled 5 edges away
        const StepHealth h = measure_step(guard, x, x, dt);
        CHECK(h.max_stretch > 4.0);
        try {
            check_step(h, limits);
            FAIL("no divergence reported");
        } catch (const DivergenceError& e) {
            CHECK(e.reason == DivergenceError::Reason::Stretch);
            CHECK(e.vertex == 0);
            CHECK(e.limit == 4.0);
            CHECK_THAT(e.what(), Catch::Contains("stretched to") && Catch::Contains("(limit 4)"));
        }
        CHECK_NOTHROW(check_step(h, DivergenceLimits{0.0, 50.0}));   // 0 turns the limit off
    }
    SECTION("a vertex faster than the limit") {
        MatX3 x = s.v;
        x.row(7) += Vec3(0.0f, 0.0f, 2.0f).transpose();   // 2 m in one frame: 60 m/s
        const StepHealth h = measure_step(guard, x, s.v, dt);
        CHECK(h.max_speed == Approx(60.0).epsilon(1e-5));
        CHECK(h.speed_vertex == 7);
        CHECK_THROWS_MATCHES(check_step(h, DivergenceLimits{0.0, 50.0}), DivergenceError,
                             Catch::Matchers::Message("The simulation diverged: vertex 7 moved at 60 m/s (limit 50 m/s)."));
    }
    SECTION("non-finite positions are caught even with every limit off") {
        MatX3 x = s.v;
        x(3, 1) = std::numeric_limits<Scalar>::quiet_NaN();
        const StepHealth h = measure_step(guard, x, s.v, dt);
        CHECK(h.nonfinite_vertex == 3);
        CHECK_THROWS_AS(check_step(h, DivergenceLimits{0.0, 0.0}), DivergenceError);
    }
    SECTION("edges shorter than 1% of the mean (duplicates, slivers) are not measured") {
        MatX3 v(4, 3);
        v << 0, 0, 0, 0.1f, 0, 0, 0, 0.1f, 0, 0.1f, 1e-6f, 0;   // vertex 3 sits on top of vertex 1
        MatX3i f(2, 3);
        f << 0, 1, 2, 1, 3, 2;
        const Topology t = build_topology(4, f);
        CHECK(GuardEdges::of(v, t).edges.rows() == t.edges.rows() - 1);
    }
}

TEST_CASE("the drift guard stops a garment that stays stretched, not one frame's spike", "[engine][guard]") {
    DivergenceLimits limits;
    limits.drift_stretch = 1.5;
    limits.drift_frames = 3;
    DivergenceGuard guard(limits);
    StepHealth stretched, fine;
    stretched.max_stretch = 1.8;   // past the drift limit, well within max_stretch
    stretched.stretch_vertex = 12;
    fine.max_stretch = 1.2;
    CHECK_NOTHROW(guard.check(stretched));
    CHECK_NOTHROW(guard.check(stretched));
    CHECK(guard.streak() == 2);
    CHECK_NOTHROW(guard.check(fine));   // a healthy step breaks the streak
    CHECK(guard.streak() == 0);
    CHECK_NOTHROW(guard.check(stretched));
    CHECK_NOTHROW(guard.check(stretched));
    try {
        guard.check(stretched);
        FAIL("no drift reported");
    } catch (const DivergenceError& e) {
        CHECK(e.reason == DivergenceError::Reason::Drift);
        CHECK(e.steps == 3);
        CHECK(e.vertex == 12);
        CHECK(e.value == 1.8);
        CHECK(std::string(e.what()) ==
              "The simulation diverged: the garment has stayed stretched past 1.5 times its rest length for 3 frames in a "
              "row (now 1.8 at vertex 12).");
    }
    guard.reset();
    CHECK(guard.streak() == 0);
    DivergenceLimits off = limits;
    off.drift_frames = 0;   // 0 turns it off
    DivergenceGuard lenient(off);
    for (int i = 0; i < 20; ++i) CHECK_NOTHROW(lenient.check(stretched));
    CHECK(lenient.streak() == 0);
    limits.drift_stretch = 0.5;   // a stretch limit below 1 would stop every garment at rest
    CHECK_THROWS_WITH(DivergenceGuard(limits), Catch::Contains("at least 1"));
    limits.drift_frames = -1;
    CHECK_THROWS_WITH(DivergenceGuard(limits), Catch::Contains("must not be negative"));
}

TEST_CASE("the simulator throws DivergenceError past its limits and reports its health", "[engine][guard]") {
    const Sheet s;
    SimulatorOptions strict;
    strict.divergence.max_speed = 1e-3;   // m/s: gravity alone breaks it at the first step
    Simulator sim(default_weights(), s.v, s.f, strict);
    MatX3 next(s.v.rows(), 3);
    CHECK_THROWS_AS(sim.step(s.v, s.v, FrameParams{}, BodyFrame{}, next), DivergenceError);
    CHECK(sim.last_health().max_speed > 1e-3);
    CHECK(next.allFinite());   // the result is there for a caller that wants to look at it
    SimulatorOptions bad;
    bad.divergence.max_stretch = -1;
    CHECK_THROWS_WITH(Simulator(default_weights(), s.v, s.f, bad), Catch::Contains("must not be negative"));
    Simulator relaxed(default_weights(), s.v, s.f);
    CHECK_NOTHROW(relaxed.step(s.v, s.v, FrameParams{}, BodyFrame{}, next));
    CHECK(relaxed.last_health().max_stretch >= 1.0);
}
