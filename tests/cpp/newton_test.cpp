// Newton's method on the incremental potential: it converges, respects pins, never ends above its
// start, and is never above the network's energy from the same frame start.
#include <catch2/catch.hpp>

#include "fixtures.hpp"
#include "pb4u/newton.hpp"
#include "pb4u/simulator.hpp"
#include "pb4u/weights.hpp"

#include <cmath>
#include <limits>
#include <utility>

using namespace pb4u;

TEST_CASE("Newton converges on a pinned sheet falling onto a sphere", "[newton]") {
    MatX3 rest, sphere_v;
    MatX3i faces, sphere_f;
    test::grid(20, 0.6, rest, faces);
    test::sphere_under_sheet(0.25, 0.005, 16, 32, sphere_v, sphere_f);
    const BodyQuery body(sphere_v, sphere_f);
    NewtonSolver newton(rest, faces);
    std::vector<std::uint8_t> pinned(static_cast<size_t>(rest.rows()), 0);
    for (Index i = 0; i <= 20; ++i) pinned[static_cast<size_t>(i)] = 1;   // one edge
    const MatX3d targets = rest.cast<double>();
    MatX3d x_t = rest.cast<double>(), v_t = MatX3d::Zero(rest.rows(), 3), x;
    v_t.col(1).array() = -0.01;   // falling onto the sphere
    const double dt = 1.0 / 30.0;
    const Material cotton;
    EnergyConfig config;                  // the training's penalty: the evaluation's (w = 1) lets cloth sink
    config.collision_weight = 5e5;
    for (int frame = 0; frame < 5; ++frame) {
        const NewtonReport r = newton.step(x_t, v_t, cotton, dt, Vec3d(0, -9.81, 0), config, &body, nullptr, pinned,
                                           &targets, NewtonOptions{}, x);
        INFO("frame " << frame << ": iterations " << r.iterations << ", |g| " << r.gradient_norm << " (tolerance "
                      << r.tolerance << ")");
        CHECK(r.converged);
        CHECK(r.energy <= r.start_energy);
        CHECK(x.allFinite());
        for (Index i = 0; i <= 20; ++i) CHECK((x.row(i) - targets.row(i)).norm() == 0.0);
        v_t = x - x_t;
        x_t = x;
    }
    CHECK(x.col(1).minCoeff() < -0.05);    // it fell ...
    const Eigen::RowVector3d centre(0.3, -0.255, 0.3);
    double closest = 1e9;
    for (Index i = 0; i < x.rows(); ++i) closest = std::min(closest, (x.row(i) - centre).norm());
    CHECK(closest > 0.25 - 0.003);         // ... onto the sphere and around it, not through it
}

TEST_CASE("Newton's energy is never above the network's from the same frame start", "[newton]") {
    const Weights weights = load_weights(PB4U_SOURCE_DIR "/assets/pb4u_default.h5");
    MatX3 rest;
    MatX3i faces;
    test::grid(16, 0.5, rest, faces);
    Simulator sim(weights, rest, faces);
    NewtonSolver newton(rest, faces);
    MatX3 x_t = rest, x_prev = rest, gnn(rest.rows(), 3);
    x_prev.col(1).array() += 0.004f;   // moving down
    FrameParams params;
    sim.step(x_t, x_prev, params, BodyFrame(), gnn);
    const MatX3d xt = x_t.cast<double>(), vt = (x_t - x_prev).cast<double>();
    EnergyConfig config = EnergyConfig::evaluation();
    const double gnn_energy = newton.energy()
                                  .terms(gnn.cast<double>(), xt, vt, params.material, params.dt, params.acceleration,
                                         config, nullptr, nullptr, nullptr)
                                  .total();
    MatX3d x;
    const NewtonReport r = newton.step(xt, vt, params.material, params.dt, params.acceleration, config, nullptr,
                                       nullptr, {}, nullptr, NewtonOptions{}, x);
    CHECK(r.converged);
    CHECK(r.energy <= gnn_energy);
}

namespace {

/// A 16×16 sheet pinned along one edge, moving down, over a sphere just below it: the frame start
/// of the cases below (x_t, v_t per frame, the pins, the body).
struct PinnedSheet {
    MatX3 rest, sphere_v;
    MatX3i faces, sphere_f;
    std::vector<std::uint8_t> pinned;
    MatX3d targets, x_t, v_t;
    EnergyConfig config;
    const Material cotton;
    const double dt = 1.0 / 30.0;
    const Vec3d gravity{0.0, -9.81, 0.0};

    PinnedSheet() {
        test::grid(16, 0.6, rest, faces);
        test::sphere_under_sheet(0.25, 0.004, 16, 32, sphere_v, sphere_f);
        pinned.assign(static_cast<size_t>(rest.rows()), 0);
        for (Index i = 0; i <= 16; ++i) pinned[static_cast<size_t>(i)] = 1;
        targets = rest.cast<double>();
        x_t = rest.cast<double>();
        v_t = MatX3d::Zero(rest.rows(), 3);
        v_t.col(1).array() = -0.008;
        config.collision_weight = 5e5;
    }
    NewtonReport step(NewtonSolver& n, const BodyQuery* body, const NewtonOptions& o, MatX3d& x,
                      const MatX3d* start = nullptr) const {
        return n.step(x_t, v_t, cotton, dt, gravity, config, body, nullptr, pinned, &targets, o, x, start);
    }
};

/// A smooth displacement of up to `amplitude` metres, zero on the pinned edge.
MatX3d displaced(const MatX3d& x, const MatX3& rest, double amplitude) {
    MatX3d out = x;
    for (Index i = 0; i < x.rows(); ++i) {
        const double u = rest(i, 0) / 0.6, w = rest(i, 2) / 0.6;
        out(i, 1) += amplitude * w * std::sin(3.0 * u + 1.0);
        out(i, 0) += 0.5 * amplitude * w * std::cos(2.0 * w);
    }
    return out;
}

}  // namespace

TEST_CASE("Newton started at its own optimum stays there", "[newton][start]") {
    const PinnedSheet s;
    const BodyQuery body(s.sphere_v, s.sphere_f);
    for (const BodyQuery* b : {static_cast<const BodyQuery*>(nullptr), &body}) {
        NewtonOptions o;   // free: far below the default; on the body: the default, above the float32 contact floor
        o.tolerance = b ? NewtonOptions{}.tolerance : 1e-4;
        NewtonSolver newton(s.rest, s.faces);
        MatX3d optimum, again;
        const NewtonReport first = s.step(newton, b, o, optimum);
        REQUIRE(first.converged);
        const NewtonReport r = s.step(newton, b, o, again, &optimum);
        INFO((b ? "on the sphere" : "free") << ": " << first.iterations << " iterations to the optimum, then "
                                              << r.iterations << "; energy " << first.energy << " then " << r.energy);
        CHECK(r.iterations <= 1);
        CHECK(r.converged);
        // on the body the contacts are queried afresh at the start: the same energy up to that query
        const double same = b ? 1e-6 : 1e-12;
        CHECK(r.start_energy == Approx(first.energy).epsilon(same));
        CHECK(r.energy == Approx(first.energy).epsilon(same));
        CHECK((again - optimum).cwiseAbs().maxCoeff() < 1e-6);
    }
}

TEST_CASE("Newton reaches the same optimum from another start point", "[newton][start]") {
    const PinnedSheet s;
    const BodyQuery body(s.sphere_v, s.sphere_f);
    NewtonOptions o;
    o.tolerance = 1e-5;
    o.max_iterations = 200;
    for (const BodyQuery* b : {static_cast<const BodyQuery*>(nullptr), &body}) {
        NewtonSolver newton(s.rest, s.faces);
        MatX3d from_prediction, from_elsewhere;
        const NewtonReport a = s.step(newton, b, o, from_prediction);
        const MatX3d start = displaced(s.x_t + s.v_t, s.rest, 0.01);   // 1 cm off, as a network's guess might be
        const NewtonReport c = s.step(newton, b, o, from_elsewhere, &start);
        INFO((b ? "on the sphere" : "free") << ": " << a.iterations << " and " << c.iterations << " iterations");
        REQUIRE(a.converged);
        REQUIRE(c.converged);
        CHECK(std::abs(c.start_energy - a.start_energy) > 1e-3 * std::abs(a.start_energy));   // it really started elsewhere
        CHECK(c.energy == Approx(a.energy).epsilon(1e-7));
        CHECK((from_elsewhere - from_prediction).cwiseAbs().maxCoeff() < 1e-5);
        for (Index i = 0; i <= 16; ++i) CHECK((from_elsewhere.row(i) - s.targets.row(i)).norm() == 0.0);
    }
}

TEST_CASE("Newton's kept analysis and buffers give what a fresh solver gives, frame after frame", "[newton][reuse]") {
    PinnedSheet s;
    const BodyQuery body(s.sphere_v, s.sphere_f);
    for (const BendingProjection mode : {BendingProjection::Eigen, BendingProjection::GaussNewton}) {
        NewtonOptions o;
        o.max_iterations = 3;   // the teacher's few iterations: projected Hessians
        o.bending_projection = mode;
        NewtonSolver kept(s.rest, s.faces);
        s.x_t = s.rest.cast<double>();
        s.v_t.setZero();
        s.v_t.col(1).array() = -0.008;
        for (int frame = 0; frame < 4; ++frame) {
            NewtonSolver fresh(s.rest, s.faces);
            MatX3d a, b;
            const MatX3d start = displaced(s.x_t + s.v_t, s.rest, 0.002 * frame);
            const NewtonReport ra = s.step(kept, &body, o, a, frame % 2 ? &start : nullptr);
            const NewtonReport rb = s.step(fresh, &body, o, b, frame % 2 ? &start : nullptr);
            INFO("frame " << frame << ", largest difference " << (a - b).cwiseAbs().maxCoeff());
            CHECK(ra.iterations == rb.iterations);
            CHECK(ra.energy_history == rb.energy_history);
            CHECK((a - b).cwiseAbs().maxCoeff() == 0.0);
            s.v_t = a - s.x_t;
            s.x_t = a;
        }
        CHECK(kept.analyses() == 1);
    }
}

TEST_CASE("Newton's step solves the system of the energy's Hessian and gradient", "[newton][hessian]") {
    // one full step from the start is x0 − H⁻¹g with Energy's own Hessian and gradient: the solver's
    // kept lower-triangle assembly and closed-form gradient agree with them
    const PinnedSheet s;
    // squeeze 0.97: every triangle compressed, so that its membrane Hessian is indefinite
    // squeeze 0.2: every face under a quarter of its rest area, every hinge's bending fading (the
    // membrane left out there: so compressed, its full step would not be taken)
    for (const auto& [project, squeeze] :
         {std::pair{false, 1.0}, {false, 0.97}, {false, 0.2}, {true, 1.0}, {true, 0.97}, {true, 0.2}}) {
        Material m = s.cotton;
        if (squeeze < 0.5) m.mu = m.lambda = 0.0;
        NewtonSolver newton(s.rest, s.faces);
        NewtonOptions o;
        o.max_iterations = 1;
        o.tolerance = 1e-12;
        o.exact_below = project ? 0.0 : 1e300;
        MatX3d x;
        MatX3d start = displaced(s.x_t + s.v_t, s.rest, 0.003);
        start.col(0) *= squeeze;
        const NewtonReport r = newton.step(s.x_t, s.v_t, m, s.dt, s.gravity, s.config, nullptr, nullptr, {}, nullptr,
                                           o, x, &start);
        REQUIRE(r.iterations == 1);
        MatX3d g;
        newton.energy().terms(start, s.x_t, s.v_t, m, s.dt, s.gravity, s.config, nullptr, nullptr, &g);
        CHECK(r.gradient_history[0] == Approx(g.cwiseAbs().maxCoeff()).epsilon(1e-10));
        const auto total = [&](const MatX3d& at) {
            return newton.energy().terms(at, s.x_t, s.v_t, m, s.dt, s.gravity, s.config, nullptr, nullptr, nullptr);
        };
        CHECK(r.start_energy == Approx(total(start).total()).epsilon(1e-12));
        for (size_t k = 0; k < kEnergyTerms.size(); ++k) {
            CHECK(r.terms.value[k] == Approx(total(x).value[k]).epsilon(1e-12).margin(1e-15));
        }
        Eigen::SparseMatrix<double> H =
            newton.energy().hessian(start, s.x_t, s.v_t, m, s.dt, s.config, nullptr, nullptr, project);
        H.makeCompressed();
        SparseCholesky chol;
        chol.factorize(H);
        const Eigen::VectorXd step = chol.solve(Eigen::Map<const Eigen::VectorXd>(g.data(), g.size()));
        const MatX3d expected = start - Eigen::Map<const MatX3d>(step.data(), start.rows(), 3);
        INFO((project ? "projected" : "exact") << ", squeeze " << squeeze << ": step " << step.cwiseAbs().maxCoeff() << ", difference "
                                              << (x - expected).cwiseAbs().maxCoeff());
        CHECK(r.energy < r.start_energy);
        CHECK((x - expected).cwiseAbs().maxCoeff() <= 1e-9 * step.cwiseAbs().maxCoeff());
    }
}

TEST_CASE("Gauss-Newton bending descends as far as the eigenvalue projection in a few iterations", "[newton][bending]") {
    const PinnedSheet s;
    const BodyQuery body(s.sphere_v, s.sphere_f);
    NewtonOptions o;
    o.max_iterations = 3;
    o.tolerance = 1e-12;
    NewtonSolver newton(s.rest, s.faces);
    MatX3d a, b;
    const MatX3d start = displaced(s.x_t + s.v_t, s.rest, 0.01);
    const NewtonReport eigen = s.step(newton, &body, o, a, &start);
    o.bending_projection = BendingProjection::GaussNewton;
    const NewtonReport gn = s.step(newton, &body, o, b, &start);
    INFO("energy after 3 iterations: eigen " << eigen.energy << ", Gauss-Newton " << gn.energy << ", start "
                                             << eigen.start_energy);
    CHECK(gn.iterations == 3);
    CHECK(gn.energy < gn.start_energy);
    CHECK(gn.energy - eigen.energy <= 0.05 * (eigen.start_energy - eigen.energy));
}

TEST_CASE("Newton refuses a start point of the wrong size or with non-finite values, and x aliasing its inputs",
          "[newton][start]") {
    const PinnedSheet s;
    NewtonSolver newton(s.rest, s.faces);
    MatX3d x;
    const MatX3d short_start = MatX3d::Zero(s.rest.rows() - 1, 3);
    CHECK_THROWS_AS(s.step(newton, nullptr, NewtonOptions{}, x, &short_start), Error);
    CHECK_THROWS_WITH(s.step(newton, nullptr, NewtonOptions{}, x, &short_start),
                      Catch::Contains("start point needs positions of 289 vertices"));
    MatX3d bad = s.x_t;
    bad(3, 1) = std::numeric_limits<double>::quiet_NaN();
    CHECK_THROWS_WITH(s.step(newton, nullptr, NewtonOptions{}, x, &bad), Catch::Contains("not finite"));
    MatX3d same = s.x_t;
    CHECK_THROWS_WITH(newton.step(same, s.v_t, s.cotton, s.dt, s.gravity, s.config, nullptr, nullptr, {}, nullptr,
                                  NewtonOptions{}, same),
                      Catch::Contains("must not be x_t or v_t"));
    MatX3d from_x_t;   // starting at x_t itself is fine
    CHECK_NOTHROW(s.step(newton, nullptr, NewtonOptions{}, from_x_t, &s.x_t));
}
