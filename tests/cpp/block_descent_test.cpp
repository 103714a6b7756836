// Vertex block descent: a valid colouring, an energy that falls every sweep, convergence to
// Newton's optimum, pins held exactly, no vertex pushed into the body, zero sweeps doing nothing,
// the same result on any number of threads.
#include <catch2/catch.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <vector>

#include "fixtures.hpp"
#include "pb4u/block_descent.hpp"
#include "pb4u/error.hpp"
#include "pb4u/newton.hpp"
#include "pb4u/threads.hpp"
#include "pb4u/topology.hpp"
#include "../../cpp/physics/elements.hpp"

using namespace pb4u;

namespace {

/// A 20×20 sheet, 0.6 m wide, one edge pinned, falling onto a sphere 5 mm below it.
struct PinnedSheet {
    MatX3 rest, sphere_v;
    MatX3i faces, sphere_f;
    std::vector<std::uint8_t> pinned;
    MatX3d targets;
    EnergyConfig config;
    Material cotton;
    double dt = 1.0 / 30.0;
    Vec3d gravity{0.0, -9.81, 0.0};

    PinnedSheet() {
        test::grid(20, 0.6, rest, faces);
        test::sphere_under_sheet(0.25, 0.005, 16, 32, sphere_v, sphere_f);
        pinned.assign(static_cast<size_t>(rest.rows()), 0);
        for (Index i = 0; i <= 20; ++i) pinned[static_cast<size_t>(i)] = 1;
        targets = rest.cast<double>();
        config.collision_weight = 5e5;   // the training's penalty
    }
};

/// The sheet at its rest shape with every vertex moving 1 cm a frame downwards.
struct FallingStart {
    MatX3d x_t, v_t;
    explicit FallingStart(const PinnedSheet& s)
        : x_t(s.rest.cast<double>()), v_t(MatX3d::Zero(s.rest.rows(), 3)) {
        v_t.col(1).array() = -0.01;
    }
};

/// The pinned sheet over its sphere, falling, and a solver for it.
struct FallingSheet {
    const PinnedSheet s;
    const BodyQuery body{s.sphere_v, s.sphere_f};
    BlockDescent vbd{s.rest, s.faces};
    const FallingStart start{s};
};

/// The incremental potential at x with the body contacts found at x (as both solvers see them), of
/// the sheet's cotton or of `material`.
double potential(const Energy& energy, const BodyQuery* body, const PinnedSheet& s, const MatX3d& x,
                 const MatX3d& x_t, const MatX3d& v_t, const Material* material = nullptr) {
    std::vector<SurfacePoint> points;
    if (body != nullptr) body->closest(x.cast<Scalar>(), 0.03f, points);
    const VertexContacts next = vertex_contacts(points, static_cast<Index>(x.rows()));
    return energy.terms(x, x_t, v_t, material != nullptr ? *material : s.cotton, s.dt, s.gravity, s.config,
                        body != nullptr ? &next : nullptr, nullptr, nullptr)
        .total();
}

}  // namespace

TEST_CASE("Block descent colours vertices so that no face or hinge has a colour twice", "[block-descent][colouring]") {
    MatX3 rest;
    MatX3i faces;
    test::grid(12, 0.5, rest, faces);
    const Topology topo = build_topology(static_cast<Index>(rest.rows()), faces);
    const BlockDescent vbd(rest, faces);
    const std::vector<int>& colour = vbd.colours();
    REQUIRE(colour.size() == static_cast<size_t>(rest.rows()));
    auto distinct = [&](const Index* v, int n) {
        for (int a = 0; a < n; ++a)
            for (int b = a + 1; b < n; ++b)
                if (colour[static_cast<size_t>(v[a])] == colour[static_cast<size_t>(v[b])]) return false;
        return true;
    };
    for (Index f = 0; f < faces.rows(); ++f) {
        const Index v[3] = {faces(f, 0), faces(f, 1), faces(f, 2)};
        CHECK(distinct(v, 3));
    }
    for (Index h = 0; h < topo.num_hinges(); ++h) {
        const Index v[4] = {topo.hinges(h, 0), topo.hinges(h, 1), topo.hinges(h, 2), topo.hinges(h, 3)};
        CHECK(distinct(v, 4));
    }
    // a hinge's four vertices need four colours; a regular grid needs no more
    CHECK(vbd.num_colours() == 4);
}

TEST_CASE("Block descent lowers the potential every sweep and reaches Newton's optimum", "[block-descent][newton]") {
    const PinnedSheet s;
    const BodyQuery sphere(s.sphere_v, s.sphere_f);
    // on the sphere, the penetrating prediction makes E0 large; hanging in free space, E0 − E* is
    // all gravity, stretching and bending
    const bool on_sphere = GENERATE(true, false);
    const BodyQuery* body = on_sphere ? &sphere : nullptr;
    NewtonSolver newton(s.rest, s.faces);
    BlockDescent vbd(s.rest, s.faces);
    MatX3d x_t = s.rest.cast<double>(), v_t = MatX3d::Zero(s.rest.rows(), 3), x_newton, x_vbd;
    v_t.col(1).array() = -0.01;
    NewtonOptions nopt;
    nopt.tolerance = 1e-3;
    nopt.max_iterations = 200;
    // plain Gauss–Seidel sweeps are monotone but slow on the hanging sheet's long modes;
    // Chebyshev acceleration (the default) reaches the optimum
    const double rho = GENERATE(0.0, BlockDescentOptions{}.chebyshev_rho);
    BlockDescentOptions options;
    options.iterations = 200;
    options.record_energy = true;
    options.chebyshev_rho = rho;
    for (int frame = 0; frame < 3; ++frame) {
        const NewtonReport rn = newton.step(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, body, nullptr, s.pinned,
                                            &s.targets, nopt, x_newton);
        REQUIRE(rn.converged);
        const BlockDescentReport rv = vbd.step(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, body, nullptr, s.pinned,
                                               &s.targets, options, x_vbd);
        REQUIRE(rv.iterations == 200);
        REQUIRE(rv.energy_history.size() == 201);
        for (size_t k = 1; k < rv.energy_history.size(); ++k) {
            INFO("frame " << frame << ", sweep " << k);
            CHECK(rv.energy_history[k] <= rv.energy_history[k - 1]);
        }
        const Energy& e = vbd.energy();
        const double e0 = potential(e, body, s, x_t + v_t, x_t, v_t);
        const double e_opt = potential(e, body, s, x_newton, x_t, v_t);
        const double e_vbd = potential(e, body, s, x_vbd, x_t, v_t);
        const double gap = (e_vbd - e_opt) / (e0 - e_opt);
        INFO((on_sphere ? "on the sphere" : "in free space") << ", Chebyshev rho " << rho << ", frame " << frame
                                                              << ": E0 " << e0 << ", E* " << e_opt << ", VBD " << e_vbd
                                                              << ", relative gap " << gap);
        CHECK(e0 > e_opt);
        CHECK(gap <= (rho > 0 ? 1e-3 : 5e-2));
        CHECK(gap >= -1e-6);   // not below the optimum beyond the optimum's own tolerance
        v_t = x_newton - x_t;
        x_t = x_newton;
    }
}

TEST_CASE("Block descent reaches Newton's optimum around a vertex of many faces and hinges", "[block-descent][newton]") {
    // a disc of two rings around a centre shared by 16 faces and 16 hinges, so that its faces and
    // hinges fill more than one block of the solve's vector lanes; the outer ring is pinned and
    // the centre is pushed down 3 cm a frame
    constexpr int n = 16;
    const double pi = 3.14159265358979323846;
    MatX3 rest(1 + 2 * n, 3);
    rest.row(0).setZero();
    for (int k = 0; k < n; ++k) {
        const double a = 2.0 * pi * k / n;
        for (int ring = 1; ring <= 2; ++ring) {
            rest.row(ring * n - n + 1 + k) << static_cast<Scalar>(0.1 * ring * std::cos(a)), 0.0f,
                static_cast<Scalar>(0.1 * ring * std::sin(a));
        }
    }
    MatX3i faces(3 * n, 3);
    for (int k = 0; k < n; ++k) {
        const int a1 = 1 + k, b1 = 1 + (k + 1) % n, a2 = 1 + n + k, b2 = 1 + n + (k + 1) % n;
        faces.row(3 * k) << 0, b1, a1;
        faces.row(3 * k + 1) << a1, b2, a2;
        faces.row(3 * k + 2) << a1, b1, b2;
    }
    std::vector<std::uint8_t> pinned(static_cast<size_t>(rest.rows()), 0);
    for (int k = 0; k < n; ++k) pinned[static_cast<size_t>(1 + n + k)] = 1;
    const MatX3d targets = rest.cast<double>();
    const Material cotton;
    EnergyConfig config;
    const double dt = 1.0 / 30.0;
    const Vec3d gravity(0.0, -9.81, 0.0);
    NewtonSolver newton(rest, faces);
    BlockDescent vbd(rest, faces);
    MatX3d x_t = rest.cast<double>(), v_t = MatX3d::Zero(rest.rows(), 3), x_newton, x_vbd;
    v_t(0, 1) = -0.03;
    NewtonOptions nopt;
    nopt.tolerance = 1e-3;
    nopt.max_iterations = 200;
    BlockDescentOptions options;
    options.iterations = 200;
    options.record_energy = true;
    const NewtonReport rn = newton.step(x_t, v_t, cotton, dt, gravity, config, nullptr, nullptr, pinned, &targets, nopt,
                                        x_newton);
    REQUIRE(rn.converged);
    const BlockDescentReport rv = vbd.step(x_t, v_t, cotton, dt, gravity, config, nullptr, nullptr, pinned, &targets,
                                           options, x_vbd);
    // the sweeps lower each vertex's own energy; the whole potential, summed in another order,
    // may show a converged sweep's change as a rise at its rounding
    for (size_t k = 1; k < rv.energy_history.size(); ++k) {
        INFO("sweep " << k << ": " << rv.energy_history[k - 1] << " -> " << rv.energy_history[k] << " (change "
                      << rv.energy_history[k] - rv.energy_history[k - 1] << ")");
        CHECK(rv.energy_history[k] <= rv.energy_history[k - 1] + 1e-13 * std::abs(rv.energy_history[k - 1]));
    }
    auto potential_at = [&](const MatX3d& x) {
        return vbd.energy().terms(x, x_t, v_t, cotton, dt, gravity, config, nullptr, nullptr, nullptr).total();
    };
    const double e0 = potential_at(x_t + v_t), e_opt = potential_at(x_newton), e_vbd = potential_at(x_vbd);
    const double gap = (e_vbd - e_opt) / (e0 - e_opt);
    INFO("E0 " << e0 << ", E* " << e_opt << ", VBD " << e_vbd << ", relative gap " << gap);
    CHECK(e0 > e_opt);
    CHECK(gap <= 1e-3);
    CHECK(gap >= -1e-6);
    CHECK((x_vbd - x_newton).cwiseAbs().maxCoeff() < 1e-4);
}

TEST_CASE("Block descent reaches Newton's optimum where the hinges' bending fades", "[block-descent][newton][fade]") {
    // the pinned sheet squeezed to 15% of its width and bent: most faces under a quarter of
    // their rest area, so most hinges' bending is faded (Energy::hinge_fade), and the fade's own
    // gradient enters each vertex's solve; a thousand times cotton's density, so that inertia
    // keeps the step near its start (one optimum) and the faces stay collapsed
    const PinnedSheet s;
    Material heavy = s.cotton;
    heavy.density *= 1000.0;
    heavy.bending *= 1000.0;   // folds that bending resists as much as the membrane
    MatX3d x_t = s.rest.cast<double>();
    x_t.col(0) *= 0.15;
    for (Index i = 0; i < x_t.rows(); ++i) x_t(i, 1) += 0.004 * std::sin(100.0 * x_t(i, 0));
    const MatX3d targets = x_t, v_t = MatX3d::Zero(x_t.rows(), 3);
    NewtonSolver newton(s.rest, s.faces);
    BlockDescent vbd(s.rest, s.faces);
    const Energy& e = vbd.energy();
    const auto faded_share = [&](const MatX3d& x) {
        Index faded = 0;
        for (Index h = 0; h < e.hinges().rows(); ++h) {
            const auto p = [&](int c) -> Vec3d { return x.row(e.hinges()(h, c)).transpose(); };
            faded += detail::hinge_unfaded(p(0), p(1), p(2), p(3), e.hinge_fade()[static_cast<size_t>(h)]) ? 0 : 1;
        }
        return static_cast<double>(faded) / static_cast<double>(e.hinges().rows());
    };
    REQUIRE(faded_share(x_t) > 0.5);
    NewtonOptions nopt;
    nopt.tolerance = 1e-3;
    nopt.max_iterations = 200;
    MatX3d x_newton, x_vbd;
    const NewtonReport rn = newton.step(x_t, v_t, heavy, s.dt, s.gravity, s.config, nullptr, nullptr, s.pinned,
                                        &targets, nopt, x_newton);
    REQUIRE(rn.converged);
    BlockDescentOptions options;
    options.iterations = 200;
    options.record_energy = true;
    const BlockDescentReport rv = vbd.step(x_t, v_t, heavy, s.dt, s.gravity, s.config, nullptr, nullptr, s.pinned,
                                           &targets, options, x_vbd);
    for (size_t k = 1; k < rv.energy_history.size(); ++k) {
        INFO("sweep " << k);
        CHECK(rv.energy_history[k] <= rv.energy_history[k - 1] + 1e-13 * std::abs(rv.energy_history[k - 1]));
    }
    const double e0 = potential(e, nullptr, s, x_t + v_t, x_t, v_t, &heavy);
    const double e_opt = potential(e, nullptr, s, x_newton, x_t, v_t, &heavy);
    const double e_vbd = potential(e, nullptr, s, x_vbd, x_t, v_t, &heavy);
    const double gap = (e_vbd - e_opt) / (e0 - e_opt);
    INFO("E0 " << e0 << ", E* " << e_opt << ", VBD " << e_vbd << ", relative gap " << gap << ", faded at the optimum "
               << faded_share(x_newton));
    // the lanes' sum of the faded energy is the energy's
    CHECK(rv.energy_history[0] == Approx(e0).epsilon(1e-10));
    CHECK(faded_share(x_newton) > 0.5);
    CHECK(gap <= 1e-3);
    CHECK(gap >= -1e-6);
    CHECK((x_vbd - x_newton).cwiseAbs().maxCoeff() < 1e-5);
}

TEST_CASE("Block descent holds pins exactly and moves the free vertices", "[block-descent][pins]") {
    PinnedSheet s;
    for (Index i = 0; i <= 20; ++i) s.targets(i, 1) += 0.003;   // lifted pins, so that holding them is not staying put
    BlockDescent vbd(s.rest, s.faces);
    const MatX3d x_t = s.rest.cast<double>(), v_t = MatX3d::Zero(s.rest.rows(), 3);
    BlockDescentOptions options;
    options.iterations = 10;
    MatX3d x;
    vbd.step(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, nullptr, nullptr, s.pinned, &s.targets, options, x);
    for (Index i = 0; i < x.rows(); ++i) {
        if (s.pinned[static_cast<size_t>(i)]) {
            CHECK(x(i, 0) == s.targets(i, 0));
            CHECK(x(i, 1) == s.targets(i, 1));
            CHECK(x(i, 2) == s.targets(i, 2));
        }
    }
    CHECK(x.col(1).minCoeff() < -1e-3);   // the rest fell
}

TEST_CASE("Block descent never moves a vertex from outside the body to inside", "[block-descent][collision]") {
    const PinnedSheet s;
    const BodyQuery body(s.sphere_v, s.sphere_f);
    BlockDescent vbd(s.rest, s.faces);
    // fast enough that the inertial prediction lies 1.5 cm inside the sphere
    const MatX3d x_t = s.rest.cast<double>();
    MatX3d v_t = MatX3d::Zero(s.rest.rows(), 3);
    v_t.col(1).array() = -0.02;
    MatX3d x = x_t + v_t;
    BlockDescentOptions one;
    one.iterations = 1;
    auto signed_distances = [&](const MatX3d& p) {
        std::vector<SurfacePoint> out;
        body.closest(p.cast<Scalar>(), 1.0f, out);
        return out;
    };
    int inside_at_start = 0;
    for (const SurfacePoint& p : signed_distances(x)) inside_at_start += p.distance < 0 ? 1 : 0;
    REQUIRE(inside_at_start > 0);
    for (int sweep = 0; sweep < 30; ++sweep) {
        const std::vector<SurfacePoint> before = signed_distances(x);
        vbd.refine(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, &body, nullptr, s.pinned, &s.targets, one, x);
        const std::vector<SurfacePoint> after = signed_distances(x);
        for (size_t i = 0; i < after.size(); ++i) {
            if (before[i].distance >= 0) {
                INFO("sweep " << sweep << ", vertex " << i);
                CHECK(after[i].distance >= 0);
            }
        }
    }
    int inside_at_end = 0;
    for (const SurfacePoint& p : signed_distances(x)) inside_at_end += p.distance < 0 ? 1 : 0;
    CHECK(inside_at_end == 0);   // the penalty pushed the predicted penetrations out
    // whole steps with Chebyshev's extrapolation: what starts outside ends outside
    const MatX3d start = x_t + v_t;
    const std::vector<SurfacePoint> at_start = signed_distances(start);
    for (const int sweeps : {2, 3, 5, 8, 13, 21}) {
        BlockDescentOptions options;
        options.iterations = sweeps;
        MatX3d y = start;
        const BlockDescentReport r =
            vbd.refine(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, &body, nullptr, s.pinned, &s.targets, options, y);
        const std::vector<SurfacePoint> at_end = signed_distances(y);
        for (size_t i = 0; i < at_end.size(); ++i) {
            if (at_start[i].distance >= 0) {
                INFO(sweeps << " sweeps (" << r.accelerated << " accelerated), vertex " << i);
                CHECK(at_end[i].distance >= 0);
            }
        }
    }
}

TEST_CASE("Zero block descent sweeps change nothing", "[block-descent]") {
    const PinnedSheet s;
    const BodyQuery body(s.sphere_v, s.sphere_f);
    BlockDescent vbd(s.rest, s.faces);
    const MatX3d x_t = s.rest.cast<double>();
    MatX3d v_t = MatX3d::Random(s.rest.rows(), 3) * 0.01;
    for (Index i = 0; i <= 20; ++i) v_t.row(i).setZero();   // pinned vertices do not move
    BlockDescentOptions none;
    none.iterations = 0;
    MatX3d guess = x_t + 2.0 * v_t, x = guess;
    const BlockDescentReport r =
        vbd.refine(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, &body, nullptr, s.pinned, &s.targets, none, x);
    CHECK(r.iterations == 0);
    CHECK((x.array() == guess.array()).all());
    vbd.step(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, &body, nullptr, {}, nullptr, none, x);
    const MatX3d predicted = x_t + v_t;
    CHECK((x.array() == predicted.array()).all());
}

TEST_CASE("The start search keeps a good guess and drops one worse than coasting", "[block-descent][start]") {
    FallingSheet sheet;
    const PinnedSheet& s = sheet.s;
    const BodyQuery& body = sheet.body;
    BlockDescent& vbd = sheet.vbd;
    const MatX3d &x_t = sheet.start.x_t, &v_t = sheet.start.v_t;
    BlockDescentOptions options;
    options.iterations = 5;
    options.start_search = true;
    // a torn guess (every vertex thrown 5 cm): the sweeps start at the inertial prediction, and
    // the result is block descent's own step, to the bit
    MatX3d torn = x_t + v_t + 0.05 * MatX3d::Random(s.rest.rows(), 3), x = torn, plain;
    const BlockDescentReport searched =
        vbd.refine(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, &body, nullptr, s.pinned, &s.targets, options, x);
    CHECK(searched.start == BlockDescentStart::Inertial);
    BlockDescentOptions step_options = options;
    step_options.start_search = false;
    vbd.step(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, &body, nullptr, s.pinned, &s.targets, step_options, plain);
    CHECK((x.array() == plain.array()).all());
    // the frame's optimum as the guess: kept
    NewtonSolver newton(s.rest, s.faces);
    NewtonOptions nopt;
    nopt.tolerance = 1e-6;
    nopt.max_iterations = 100;
    MatX3d optimum;
    REQUIRE(newton.step(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, &body, nullptr, s.pinned, &s.targets, nopt,
                        optimum)
                .converged);
    x = optimum;
    CHECK(vbd.refine(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, &body, nullptr, s.pinned, &s.targets, options, x)
              .start == BlockDescentStart::Guess);
    // without the search the torn guess is where the sweeps start
    x = torn;
    CHECK(vbd.refine(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, &body, nullptr, s.pinned, &s.targets,
                     step_options, x)
              .start == BlockDescentStart::Guess);
    CHECK_FALSE((x.array() == plain.array()).all());
    // in free space with no pins, the inertial prediction moved by gravity is the frame's optimum
    x = torn;
    const BlockDescentReport falling =
        vbd.refine(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, nullptr, nullptr, {}, nullptr, options, x);
    CHECK(falling.start == BlockDescentStart::Accelerated);
    const MatX3d fallen = (x_t + v_t).rowwise() + (s.dt * s.dt * s.gravity).transpose();
    CHECK((x - fallen).cwiseAbs().maxCoeff() < 1e-9);
}

TEST_CASE("The rigid shift gives a whole garment its mean motion in one sweep, and not with pins", "[block-descent][shift]") {
    PinnedSheet s;
    NewtonSolver newton(s.rest, s.faces);
    BlockDescent vbd(s.rest, s.faces);
    const MatX3d x_t = s.rest.cast<double>();
    MatX3d v_t = 0.004 * MatX3d::Random(s.rest.rows(), 3);   // a crumpling motion, so that the optimum is not a translation
    NewtonOptions nopt;
    nopt.tolerance = 1e-6;
    nopt.max_iterations = 100;
    MatX3d optimum;
    REQUIRE(newton.step(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, nullptr, nullptr, {}, nullptr, nopt, optimum)
                .converged);
    // the optimum carried 5 cm away: the potential's translation part is quadratic in free space,
    // so one shift brings it back, and the sweep after it has nothing left to do
    const Vec3d offset(0.05, 0.03, -0.02);
    BlockDescentOptions options;
    options.iterations = 1;
    options.rigid_shift = true;
    options.chebyshev_rho = 0.0;
    options.record_energy = true;
    MatX3d x = optimum.rowwise() + offset.transpose();
    const BlockDescentReport shifted =
        vbd.refine(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, nullptr, nullptr, {}, nullptr, options, x);
    CHECK(shifted.shift == Approx(offset.norm()).epsilon(1e-6));
    CHECK((x - optimum).cwiseAbs().maxCoeff() < 1e-6);
    REQUIRE(shifted.energy_history.size() == 2);
    CHECK(shifted.energy_history[1] < shifted.energy_history[0]);
    // the sweeps alone move it back only slowly: a sweep's vertices each take a share of the offset
    options.rigid_shift = false;
    x = optimum.rowwise() + offset.transpose();
    const BlockDescentReport plain =
        vbd.refine(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, nullptr, nullptr, {}, nullptr, options, x);
    CHECK(plain.shift == 0.0);
    CHECK((x - optimum).rowwise().norm().maxCoeff() > 0.01);
    // on the sphere, the shift keeps every vertex outside that was outside, and lowers the potential
    const BodyQuery body(s.sphere_v, s.sphere_f);
    options.rigid_shift = true;
    options.iterations = 10;
    MatX3d falling_v = MatX3d::Zero(s.rest.rows(), 3);
    falling_v.col(1).array() = -0.02;
    x = x_t + falling_v;
    const BlockDescentReport on_body =
        vbd.refine(x_t, falling_v, s.cotton, s.dt, s.gravity, s.config, &body, nullptr, {}, nullptr, options, x);
    for (size_t k = 1; k < on_body.energy_history.size(); ++k) {
        INFO("sweep " << k);
        CHECK(on_body.energy_history[k] <= on_body.energy_history[k - 1]);
    }
    CHECK(on_body.shift > 0.0);
    // with friction: the sheet resting on the sphere, set sliding sideways. The shift prices the
    // friction of the vertices in contact as well as the whole garment's inertia, so the potential
    // still falls every sweep, and the sheet slides less than without friction
    std::vector<SurfacePoint> points;
    body.closest(x.cast<Scalar>(), 0.03f, points);
    const VertexContacts now = vertex_contacts(points, static_cast<Index>(x.rows()));
    const MatX3d resting = x;
    MatX3d sliding_v = MatX3d::Zero(s.rest.rows(), 3);
    sliding_v.col(0).array() = 0.02;
    EnergyConfig rubbing = s.config;
    rubbing.friction = 0.5;
    MatX3d rubbed_x = resting + sliding_v;
    const BlockDescentReport rubbed =
        vbd.refine(resting, sliding_v, s.cotton, s.dt, s.gravity, rubbing, &body, &now, {}, nullptr, options, rubbed_x);
    REQUIRE(std::count(now.active.begin(), now.active.end(), std::uint8_t{1}) > 10);
    for (size_t k = 1; k < rubbed.energy_history.size(); ++k) {
        INFO("with friction, sweep " << k);
        CHECK(rubbed.energy_history[k] <= rubbed.energy_history[k - 1]);
    }
    CHECK(rubbed.shift > 0.0);
    EnergyConfig slippery = s.config;
    slippery.friction = 0.0;
    MatX3d slid_x = resting + sliding_v;
    vbd.refine(resting, sliding_v, s.cotton, s.dt, s.gravity, slippery, &body, &now, {}, nullptr, options, slid_x);
    CHECK((rubbed_x - resting).col(0).mean() < (slid_x - resting).col(0).mean() - 1e-4);
    // with pins the garment is held in place: no shift
    MatX3d pinned_x = x_t + falling_v;
    const BlockDescentReport held = vbd.refine(x_t, falling_v, s.cotton, s.dt, s.gravity, s.config, &body, nullptr,
                                               s.pinned, &s.targets, options, pinned_x);
    CHECK(held.shift == 0.0);
}

TEST_CASE("Block descent gives the same result on one and two threads", "[block-descent][threads]") {
    FallingSheet f;
    BlockDescentOptions options;
    options.iterations = 15;
    const int before = num_threads();
    MatX3d one, two;
    auto solve = [&](int threads, MatX3d& x) {
        set_num_threads(threads);
        const PinnedSheet& s = f.s;
        f.vbd.step(f.start.x_t, f.start.v_t, s.cotton, s.dt, s.gravity, s.config, &f.body, nullptr, s.pinned,
                   &s.targets, options, x);
    };
    solve(1, one);
    solve(2, two);
    set_num_threads(before);
    CHECK((one.array() == two.array()).all());
}

TEST_CASE("Block descent refuses bad arguments with a sentence", "[block-descent][errors]") {
    const PinnedSheet s;
    BlockDescent vbd(s.rest, s.faces);
    const MatX3d x_t = s.rest.cast<double>(), v_t = MatX3d::Zero(s.rest.rows(), 3);
    MatX3d x;
    BlockDescentOptions bad;
    bad.iterations = -1;
    CHECK_THROWS_AS(vbd.step(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, nullptr, nullptr, {}, nullptr, bad, x),
                    Error);
    const MatX3d short_x = MatX3d::Zero(3, 3);
    CHECK_THROWS_WITH(vbd.step(short_x, short_x, s.cotton, s.dt, s.gravity, s.config, nullptr, nullptr, {}, nullptr,
                               BlockDescentOptions{}, x),
                      Catch::Contains("441 vertices"));
    const std::vector<std::uint8_t> wrong_mask(5, 1);
    CHECK_THROWS_AS(vbd.step(x_t, v_t, s.cotton, s.dt, s.gravity, s.config, nullptr, nullptr, wrong_mask, nullptr,
                             BlockDescentOptions{}, x),
                    Error);
}

TEST_CASE("A corner's StVK block is the contraction of the face's stress derivative", "[block-descent][elements]") {
    const Vec3d x0(0.01, 0.002, -0.003), x1(1.3, 0.1, 0.05), x2(0.2, 0.9, 0.3);
    Eigen::Matrix2d dm;
    dm << 1.0, 0.3, 0.0, 0.8;
    const Eigen::Matrix2d dmi = dm.inverse();
    const double mu = 23600, lambda = 44400, area = 0.4;
    const detail::StvkState st = detail::stvk_state(x0, x1, x2, dmi, mu, lambda);
    const Eigen::Matrix<double, 6, 6> K = detail::stvk_stress_derivative(st, mu, lambda);
    const Eigen::Matrix<double, 2, 3> d = detail::corner_vectors(dmi);
    const std::array<Vec3d, 3> x = {x0, x1, x2};
    for (int c = 0; c < 3; ++c) {
        Eigen::Matrix3d contracted = Eigen::Matrix3d::Zero();
        for (int a = 0; a < 2; ++a)
            for (int b = 0; b < 2; ++b) contracted += (area * kThickness * d(a, c) * d(b, c)) * K.block<3, 3>(3 * a, 3 * b);
        const Eigen::Matrix3d block = detail::stvk_corner_hessian(st, d.col(c), mu, lambda, area);
        CHECK((block - contracted).norm() <= 1e-12 * contracted.norm());
        // and the corner's gradient A·h·F·S·d_c against central differences of the energy
        const Vec3d g = area * kThickness * (st.F * (st.S * d.col(c)));
        for (int k = 0; k < 3; ++k) {
            std::array<Vec3d, 3> plus = x, minus = x;
            plus[static_cast<size_t>(c)][k] += 1e-7;
            minus[static_cast<size_t>(c)][k] -= 1e-7;
            const double ep = detail::stvk_energy(detail::stvk_state(plus[0], plus[1], plus[2], dmi, mu, lambda), mu, lambda, area);
            const double em = detail::stvk_energy(detail::stvk_state(minus[0], minus[1], minus[2], dmi, mu, lambda), mu, lambda, area);
            CHECK((ep - em) / 2e-7 == Approx(g[k]).epsilon(1e-5));
        }
    }
    // the energy of the state is the energy's own per-face formula
    CHECK(detail::stvk_energy(st, mu, lambda, area) ==
          Approx(detail::stretch_element<double>(x0, x1, x2, dmi, mu, lambda, area)).epsilon(1e-14));
}

TEST_CASE("The bending angle wrapped by turns is the energy's atan2-wrapped one", "[block-descent][elements]") {
    const Vec3d x0(0, 0, 0), x1(1, 0, 0), x2(0.3, 1, 0);
    for (const double angle : {-3.1, -2.0, -0.5, 0.0, 0.4, 1.7, 3.1}) {
        const Vec3d x3(0.6, -std::cos(angle), std::sin(angle));
        for (const double rest : {-3.0, -1.0, 0.0, 2.5, 3.1}) {
            const double delta = detail::bend_delta(x0, x1, x2, x3, rest);
            const double e = detail::bend_element<double>(x0, x1, x2, x3, rest, 0.7, 2e-5,
                                                          detail::hinge_fade_constants(x0, x1, x2, x3));
            CHECK(0.5 * 2e-5 * 0.7 * delta * delta == Approx(e).epsilon(1e-12).margin(1e-30));
            CHECK(delta > -3.14159265358979323846);
            CHECK(delta <= 3.14159265358979323846);
        }
    }
}

TEST_CASE("The lanes' atan2 is std::atan2 to within a few units in the last place", "[block-descent][elements]") {
    constexpr double pi = 3.14159265358979323846;
    // every octant and the boundaries of its reduction (tan π/16, tan 3π/16), signed zeros, and
    // magnitudes far apart
    std::vector<double> values = {0.0, -0.0, 1.0, -1.0, 0.19891236737965800691, 0.66817863791929891999,
                                  0.41421356237309504880, 1e-300, -1e-300, 1e300, -1e300, 3.0, -7.5};
    std::uint64_t state = 12345;
    for (int k = 0; k < 20000; ++k) {
        state = state * 6364136223846793005ULL + 1442695040888963407ULL;
        const double unit = static_cast<double>(state >> 11) / 9007199254740992.0;   // [0, 1)
        const double magnitude = std::pow(10.0, 12.0 * unit - 6.0);
        values.push_back((state & 1) != 0 ? magnitude : -magnitude);
    }
    double worst = 0.0;
    for (size_t a = 0; a + 1 < values.size(); ++a) {
        const double y = values[a], x = values[a + 1];
        const double want = std::atan2(y, x), got = detail::lane_atan2(y, x);
        REQUIRE(std::signbit(got) == std::signbit(want));
        const double ulp = std::nextafter(std::abs(want), 4.0) - std::abs(want);
        worst = std::max(worst, std::abs(got - want) / ulp);
    }
    INFO("largest difference: " << worst << " units in the last place");
    CHECK(worst <= 4.0);
    CHECK(detail::lane_atan2(0.0, -1.0) == pi);
    CHECK(detail::lane_atan2(-0.0, -1.0) == -pi);
    CHECK(detail::lane_atan2(0.0, 0.0) == 0.0);
    CHECK(detail::lane_atan2(1.0, 0.0) == 0.5 * pi);
}
