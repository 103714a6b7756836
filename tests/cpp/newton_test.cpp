// Newton's method on the incremental potential: it converges, respects pins, never ends above its
// start, and is never above the network's energy from the same frame start.
#include <catch2/catch.hpp>

#include "fixtures.hpp"
#include "pb4u/newton.hpp"
#include "pb4u/simulator.hpp"
#include "pb4u/weights.hpp"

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
