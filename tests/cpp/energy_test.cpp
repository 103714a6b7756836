// The C++ energy: zero where it should be, invariant under rigid motion, and its gradient against
// central finite differences of the energy itself. Parity with torch: tests/python/test_energy_cpp.py.
#include <catch2/catch.hpp>

#include <random>

#include <Eigen/Eigenvalues>

#include "fixtures.hpp"
#include "pb4u/body_query.hpp"
#include "pb4u/cholesky.hpp"
#include "pb4u/energy.hpp"

using namespace pb4u;

namespace {

struct Scene {
    MatX3 rest;
    MatX3i faces;
    MatX3d x, x_t, v_t;
    VertexContacts next, now;
    Material material;
    EnergyConfig config;

    /// `squeeze` scales the positions x along x: below 0.25, every face is under a quarter of its
    /// rest area and every hinge's bending fades (Energy::hinge_fade).
    explicit Scene(double squeeze = 1.0) {
        test::grid(8, 0.4, rest, faces);
        std::mt19937 rng(7);
        std::normal_distribution<double> noise(0.0, 4e-3);
        x_t = rest.cast<double>();
        for (Index i = 0; i < x_t.rows(); ++i) x_t(i, 1) += 0.02 * std::sin(8.0 * x_t(i, 0));   // a bent sheet
        v_t = MatX3d::Zero(rest.rows(), 3);
        x = x_t;
        for (Index i = 0; i < x.rows(); ++i) {
            for (int k = 0; k < 3; ++k) {
                v_t(i, k) = 0.5 * noise(rng);
                x(i, k) += noise(rng);
            }
        }
        x.col(0) *= squeeze;
        // a body plane just under the sheet: every vertex in contact, some of them inside
        const Index n = static_cast<Index>(rest.rows());
        for (VertexContacts* c : {&next, &now}) {
            c->point = MatX3::Zero(n, 3);
            c->normal = MatX3::Zero(n, 3);
            c->body_motion = MatX3::Zero(n, 3);
            c->active.assign(static_cast<size_t>(n), 1);
            for (Index i = 0; i < n; ++i) {
                c->point.row(i) = Vec3(static_cast<float>(x(i, 0)), 0.015f, static_cast<float>(x(i, 2))).transpose();
                c->normal.row(i) = Vec3(0.f, 1.f, 0.f).transpose();
                c->body_motion.row(i) = Vec3(0.002f, 0.f, -0.001f).transpose();
            }
        }
        material.density = 0.3;
        config.collision_weight = 5e4;
        config.collision_epsilon = 4e-3;
        config.friction = 0.6;
        config.friction_radius = 0.05;
    }
};

}  // namespace

namespace {
/// The largest difference between columns of `dense` (the Hessian at s.x) and central differences
/// of the gradient with step `h`, over the coordinates of every `stride`-th vertex.
double fd_hessian_error(const Energy& energy, const Scene& s, const Material& m, const EnergyConfig& config,
                        const Vec3d& acceleration, const VertexContacts* next, const VertexContacts* now,
                        const Eigen::MatrixXd& dense, double h, Index stride) {
    const double dt = 1.0 / 30.0;
    double worst = 0;
    for (Index i = 0; i < s.x.rows(); i += stride) {
        for (int k = 0; k < 3; ++k) {
            MatX3d plus = s.x, minus = s.x, gp, gm;
            plus(i, k) += h;
            minus(i, k) -= h;
            energy.terms(plus, s.x_t, s.v_t, m, dt, acceleration, config, next, now, &gp);
            energy.terms(minus, s.x_t, s.v_t, m, dt, acceleration, config, next, now, &gm);
            const MatX3d column = (gp - gm) / (2 * h);
            const Eigen::VectorXd fd = Eigen::Map<const Eigen::VectorXd>(column.data(), column.size());
            worst = std::max(worst, (fd - dense.col(3 * i + k)).cwiseAbs().maxCoeff());
        }
    }
    return worst;
}
}  // namespace

TEST_CASE("energy gradient matches central differences of every term", "[energy]") {
    const double squeeze = GENERATE(1.0, 0.2);   // 0.2: every hinge's bending fading
    const Scene s(squeeze);
    const Energy energy(s.rest, s.faces);
    const Vec3d acc(0.4, -9.81, 0.2);
    MatX3d grad;
    const EnergyTerms at = energy.terms(s.x, s.x_t, s.v_t, s.material, 1.0 / 30.0, acc, s.config, &s.next, &s.now, &grad);
    for (const double v : at.value) CHECK(v != 0.0);   // every term is exercised
    const double h = 1e-6;
    double worst = 0, scale = grad.cwiseAbs().maxCoeff();
    for (Index i = 0; i < s.x.rows(); i += 3) {
        for (int k = 0; k < 3; ++k) {
            MatX3d plus = s.x, minus = s.x;
            plus(i, k) += h;
            minus(i, k) -= h;
            const double fd = (energy.terms(plus, s.x_t, s.v_t, s.material, 1.0 / 30.0, acc, s.config, &s.next, &s.now,
                                            nullptr).total() -
                               energy.terms(minus, s.x_t, s.v_t, s.material, 1.0 / 30.0, acc, s.config, &s.next, &s.now,
                                            nullptr).total()) /
                              (2 * h);
            worst = std::max(worst, std::abs(fd - grad(i, k)));
        }
    }
    INFO("squeeze " << squeeze << ": largest gradient " << scale << ", largest difference " << worst);
    CHECK(worst <= 1e-5 * scale);
}

TEST_CASE("stretching and bending vanish at rest and under rigid motion", "[energy]") {
    const Scene s;
    const Energy energy(s.rest, s.faces);
    const MatX3d rest = s.rest.cast<double>();
    const Eigen::Matrix3d r = Eigen::AngleAxisd(0.7, Vec3d(0.2, 1.0, -0.4).normalized()).toRotationMatrix();
    const MatX3d moved = (rest * r.transpose()).rowwise() + Eigen::RowVector3d(0.3, -1.0, 2.0);
    MatX3d grad;
    for (const MatX3d* x : {&rest, &moved}) {
        const EnergyTerms t = energy.terms(*x, *x, MatX3d::Zero(rest.rows(), 3), s.material, 1.0 / 30.0, Vec3d::Zero(),
                                           s.config, nullptr, nullptr, &grad);
        CHECK(std::abs(t["stretching"]) < 1e-14);
        CHECK(std::abs(t["bending"]) < 1e-14);
        CHECK(t["collision"] == 0.0);
        CHECK(t["friction"] == 0.0);
        CHECK(grad.cwiseAbs().maxCoeff() < 1e-9);
    }
}

TEST_CASE("energy Hessian matches differences of the gradient; the projected one is positive semi-definite",
          "[energy]") {
    const Scene s;
    const Energy energy(s.rest, s.faces);
    const Vec3d acc(0.0, -9.81, 0.0);
    const double dt = 1.0 / 30.0;
    const Eigen::SparseMatrix<double> H = energy.hessian(s.x, s.x_t, s.v_t, s.material, dt, s.config, &s.next, &s.now, false);
    const Eigen::MatrixXd dense = Eigen::MatrixXd(H);
    CHECK((dense - dense.transpose()).cwiseAbs().maxCoeff() < 1e-9 * dense.cwiseAbs().maxCoeff());
    const double worst = fd_hessian_error(energy, s, s.material, s.config, acc, &s.next, &s.now, dense, 1e-6, 4);
    INFO("largest entry " << dense.cwiseAbs().maxCoeff() << ", largest difference " << worst);
    CHECK(worst <= 1e-5 * dense.cwiseAbs().maxCoeff());
    const Eigen::MatrixXd projected =
        Eigen::MatrixXd(energy.hessian(s.x, s.x_t, s.v_t, s.material, dt, s.config, &s.next, &s.now, true));
    const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(projected);
    // positive definite: the element Hessians are PSD and inertia adds m/dt² on the diagonal
    CHECK(eig.eigenvalues().minCoeff() > 0.0);
    const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> raw(dense);
    INFO("smallest eigenvalue unprojected " << raw.eigenvalues().minCoeff() << ", projected " << eig.eigenvalues().minCoeff());
    CHECK(eig.eigenvalues().minCoeff() >= raw.eigenvalues().minCoeff() - 1e-9);
}

TEST_CASE("CHOLMOD solves Newton systems, keeps its analysis and shifts an indefinite matrix", "[energy][cholesky]") {
    const Scene s;
    const Energy energy(s.rest, s.faces);
    const double dt = 1.0 / 30.0;
    Eigen::SparseMatrix<double> H = energy.hessian(s.x, s.x_t, s.v_t, s.material, dt, s.config, &s.next, &s.now);
    H.makeCompressed();
    MatX3d g;
    energy.terms(s.x, s.x_t, s.v_t, s.material, dt, Vec3d(0, -9.81, 0), s.config, &s.next, &s.now, &g);
    const Eigen::VectorXd b = Eigen::Map<const Eigen::VectorXd>(g.data(), g.size());
    SparseCholesky chol;
    CHECK(chol.factorize(H) == 0.0);
    const Eigen::VectorXd x = chol.solve(b);
    CHECK((H * x - b).norm() <= 1e-10 * b.norm());
    CHECK(chol.supernodal());
    // the same pattern at another state: no new analysis
    Eigen::SparseMatrix<double> H2 = energy.hessian(s.x_t, s.x_t, s.v_t, s.material, dt, s.config, &s.next, &s.now);
    H2.makeCompressed();
    chol.factorize(H2);
    CHECK(chol.analyses() == 1);
    // a matrix with a negative eigenvalue is shifted until it factorises
    Eigen::SparseMatrix<double> D(3, 3);
    D.insert(0, 0) = 1.0;
    D.insert(1, 1) = 2.0;
    D.insert(2, 2) = -1e-6;
    D.makeCompressed();
    const double shift = chol.factorize(D);
    CHECK(shift > 1e-6);
    CHECK(shift < 1e-3);
    CHECK(chol.analyses() == 2);
}

TEST_CASE("stretching and bending Hessians, each on its own, match differences of their gradients", "[energy]") {
    const double squeeze = GENERATE(1.0, 0.2);   // 0.2: the fade's own derivatives in the bending Hessian
    const Scene s(squeeze);
    const Energy energy(s.rest, s.faces);
    const double dt = 1.0 / 30.0;
    EnergyConfig none = s.config;
    none.friction = 0.0;
    for (const char* term : {"stretching", "bending"}) {
        Material m = s.material;
        m.density = 1e-12;   // no inertia to hide the term's entries
        if (std::string(term) == "stretching") {
            m.bending = 0.0;
        } else {
            m.mu = m.lambda = 0.0;
        }
        const Eigen::MatrixXd dense = Eigen::MatrixXd(energy.hessian(s.x, s.x_t, s.v_t, m, dt, none, nullptr, nullptr, false));
        const double worst = fd_hessian_error(energy, s, m, none, Vec3d::Zero(), nullptr, nullptr, dense, 1e-7, 3);
        INFO(term << ", squeeze " << squeeze << ": largest entry " << dense.cwiseAbs().maxCoeff() << ", largest difference "
                  << worst);
        CHECK(dense.cwiseAbs().maxCoeff() > 0);
        CHECK(worst <= 1e-5 * dense.cwiseAbs().maxCoeff());
    }
}

TEST_CASE("A hinge's bending fades out continuously as one of its faces collapses and flips", "[energy][fade]") {
    // two triangles on the edge x0–x1, folded by 0.6 rad at rest; the wing x2 slides across the
    // edge's line while x3 holds its fold, so face 0 shrinks to zero area and comes out flipped:
    // its dihedral angle jumps by π there, the faded energy does not
    MatX3 rest(4, 3);
    rest << 0, 0, 0, 1, 0, 0, 0.4f, 0.8f, 0, 0.6f, -0.8f * std::cos(0.6f), 0.8f * std::sin(0.6f);
    MatX3i faces(2, 3);
    faces << 0, 1, 2, 1, 0, 3;
    const Energy energy(rest, faces);
    REQUIRE(energy.hinges().rows() == 1);
    Material m;
    m.mu = m.lambda = 0.0;
    m.density = 1e-12;
    const EnergyConfig config;
    const MatX3d zero = MatX3d::Zero(4, 3);
    const auto at = [&](double height, double lift) {
        MatX3d x = rest.cast<double>();
        x(2, 1) = height;   // face 0's height over the edge, 0.8 at rest
        x(2, 2) = lift;     // out of its rest plane
        return x;
    };
    const auto bending = [&](double height, double lift = 0.0) {
        const MatX3d x = at(height, lift);
        return energy.terms(x, x, zero, m, 1.0 / 30.0, Vec3d::Zero(), config, nullptr, nullptr, nullptr).value[1];
    };
    const double w = energy.hinge_weight()[0];
    REQUIRE(m.bending > 0);
    REQUIRE(w > 0);
    // above a quarter of the rest area the energy is the plain ½ k w δ²
    {
        const MatX3d x = at(0.4, 0.1);
        const auto p = [&](int c) -> Vec3d { return x.row(energy.hinges()(0, c)).transpose(); };
        const double d = dihedral_angle(p(0), p(1), p(2), p(3)) - energy.hinge_rest_angle()[0];
        CHECK(std::abs(d) > 0.1);
        CHECK(bending(0.4, 0.1) == Approx(0.5 * m.bending * w * d * d).epsilon(1e-12));
    }
    // folded the other way at a fifth of the height: the dihedral angle turns by π, the fade is
    // s(r)² with r = (0.2 / 0.25)² for face 0 alone
    const double r = (0.2 / 0.25) * (0.2 / 0.25), s = r * r * (3 - 2 * r);
    const double flipped = bending(-0.2 * 0.8);
    CHECK(flipped > 0);
    const double delta = 3.14159265358979323846;
    CHECK(flipped == Approx(0.5 * m.bending * w * s * delta * delta).epsilon(1e-6));   // float rest: r to 1e-7
    // through zero area the energy goes to zero from both sides
    for (const double h : {1e-3, 1e-5, 1e-7}) {
        INFO("height " << h);
        CHECK(bending(h) <= 1e-6 * 0.5 * m.bending * w);
        CHECK(bending(-h) <= 1e-6 * 0.5 * m.bending * w * delta * delta);
    }
}
