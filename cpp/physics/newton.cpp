#include "pb4u/newton.hpp"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>

#include <Eigen/Eigenvalues>
#include <unsupported/Eigen/AutoDiff>

#include "../core/clock.hpp"
#include "pb4u/error.hpp"
#include "pb4u/threads.hpp"
#include "../core/parallel.hpp"
#include "elements.hpp"

namespace pb4u {
namespace {

using detail::Clock;
using detail::ms_since;
using detail::project_psd;

// The element formulas are those of the energy (cpp/physics/elements.hpp); the tests check the
// gradient and Hessian assembled here against Energy entry by entry.
using detail::bend_delta;
using detail::dihedral;
using detail::dihedral_gradient;
using detail::bend_hessian;
using detail::hinge_fade_gradient;
using detail::hinge_has_area;
using detail::hinge_fade_value;
using detail::V3;
using detail::value_of;

/// The closest PSD matrix to a hinge Hessian (12×12). A hinge's energy does not change when its
/// four vertices translate together, so its Hessian maps those 3 directions to zero and lives on
/// their 9-dimensional complement: with Q (12×9) an orthonormal basis of it, proj(H) = Q·proj(QᵀHQ)·Qᵀ,
/// a 9×9 eigenproblem instead of a 12×12 one (half the time, measured).
Eigen::Matrix<double, 12, 12> project_hinge_psd(const Eigen::Matrix<double, 12, 12>& h) {
    static const Eigen::Matrix<double, 12, 9> Q = [] {
        // Helmert contrasts of the 4 vertices, each times I₃
        Eigen::Matrix<double, 4, 3> c;
        c << 1, 1, 1, -1, 1, 1, 0, -2, 1, 0, 0, -3;
        c.col(0) /= std::sqrt(2.0);
        c.col(1) /= std::sqrt(6.0);
        c.col(2) /= std::sqrt(12.0);
        Eigen::Matrix<double, 12, 9> q = Eigen::Matrix<double, 12, 9>::Zero();
        for (int v = 0; v < 4; ++v)
            for (int k = 0; k < 3; ++k)
                for (int i = 0; i < 3; ++i) q(3 * v + i, 3 * k + i) = c(v, k);
        return q;
    }();
    const Eigen::Matrix<double, 9, 9> reduced = Q.transpose() * h * Q;
    return Q * project_psd<9>(0.5 * (reduced + reduced.transpose())) * Q.transpose();
}

/// F = Ds·Dm⁻¹ (3×2) of a face and its corner vectors d_c (F = Σ_c x_c d_cᵀ).
struct FaceDeformation {
    Eigen::Matrix<double, 3, 2> F;
    Eigen::Matrix<double, 2, 3> d;

    FaceDeformation(const Vec3d& x0, const Vec3d& x1, const Vec3d& x2, const Eigen::Matrix2d& dmi) {
        Eigen::Matrix<double, 3, 2> ds;
        ds.col(0) = x1 - x0;
        ds.col(1) = x2 - x0;
        F = ds * dmi;
        d.col(1) = dmi.row(0).transpose();
        d.col(2) = dmi.row(1).transpose();
        d.col(0) = -d.col(1) - d.col(2);
    }
    Eigen::Matrix2d green() const { return 0.5 * (F.transpose() * F - Eigen::Matrix2d::Identity()); }
};

/// The StVK gradient of one face (9, vertex-major): A·h·F·S·d_c, S = 2μG + λ tr(G) I.
Eigen::Matrix<double, 9, 1> stretch_gradient(const FaceDeformation& def, double mu, double lambda, double scale) {
    const Eigen::Matrix2d G = def.green();
    const Eigen::Matrix2d S = 2.0 * mu * G + lambda * G.trace() * Eigen::Matrix2d::Identity();
    const Eigen::Matrix<double, 3, 2> P = scale * (def.F * S);
    Eigen::Matrix<double, 9, 1> g;
    for (int c = 0; c < 3; ++c) g.segment<3>(3 * c) = P * def.d.col(c);
    return g;
}

/// ∂²ψ/∂F² of the StVK membrane (6×6, blocks by the columns of F), projected to PSD in closed form.
/// With F = U·diag(s₁, s₂)·Vᵀ (u₁, u₂ and n = u₁×u₂ the left directions) and S_i = μ(s_i² − 1) +
/// ½λ Σ_j(s_j² − 1), the second variation splits into three uncoupled parts: n·v_jᵀ with eigenvalue
/// S_j; {u₁v₁ᵀ, u₂v₂ᵀ} with [[S₁ + (2μ+λ)s₁², λs₁s₂], [λs₁s₂, S₂ + (2μ+λ)s₂²]]; and {u₁v₂ᵀ, u₂v₁ᵀ}
/// with [[S₂ + μs₁², μs₁s₂], [μs₁s₂, S₁ + μs₂²]]. Returns false (K untouched) where F is too
/// degenerate for its singular vectors.
bool project_stvk(const Eigen::Matrix<double, 3, 2>& F, double mu, double lambda, Eigen::Matrix<double, 6, 6>& K) {
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> c(F.transpose() * F, Eigen::ComputeEigenvectors);
    const Eigen::Vector2d e = c.eigenvalues();   // ascending
    if (!(e[0] > 1e-12)) return false;
    const Eigen::Vector2d s = e.cwiseSqrt();
    const Eigen::Matrix2d V = c.eigenvectors();
    const Vec3d u0 = F * V.col(0) / s[0], u1 = F * V.col(1) / s[1];
    const Vec3d n = u0.cross(u1);
    const double trace = 0.5 * lambda * (e[0] + e[1] - 2.0);
    const double S0 = mu * (e[0] - 1.0) + trace, S1 = mu * (e[1] - 1.0) + trace;
    Eigen::Matrix2d stretch, shear;
    stretch << S0 + (2.0 * mu + lambda) * e[0], lambda * s[0] * s[1], lambda * s[0] * s[1],
        S1 + (2.0 * mu + lambda) * e[1];
    shear << S1 + mu * e[0], mu * s[0] * s[1], mu * s[0] * s[1], S0 + mu * e[1];   // (u₀v₁ᵀ, u₁v₀ᵀ)
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> a(stretch, Eigen::ComputeEigenvectors);
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> b(shear, Eigen::ComputeEigenvectors);
    if (S0 >= 0.0 && S1 >= 0.0 && a.eigenvalues()[0] >= 0.0 && b.eigenvalues()[0] >= 0.0) return true;   // PSD already
    // vec(x·yᵀ) in K's layout: column j of F is entries 3j..3j+2
    auto mode = [](const Vec3d& x, const Eigen::Vector2d& y) {
        Eigen::Matrix<double, 6, 1> m;   // fixed-size segments, not the comma initialiser (GCC 12 -Warray-bounds)
        m.segment<3>(0) = y[0] * x;
        m.segment<3>(3) = y[1] * x;
        return m;
    };
    Eigen::Matrix<double, 6, 6> out = Eigen::Matrix<double, 6, 6>::Zero();
    auto add = [&out](double value, const Eigen::Matrix<double, 6, 1>& m) {
        if (value > 0.0) out.noalias() += value * m * m.transpose();
    };
    add(S0, mode(n, V.col(0)));
    add(S1, mode(n, V.col(1)));
    for (int k = 0; k < 2; ++k) {
        const Eigen::Vector2d ca = a.eigenvectors().col(k), cb = b.eigenvectors().col(k);
        add(a.eigenvalues()[k], ca[0] * mode(u0, V.col(0)) + ca[1] * mode(u1, V.col(1)));
        add(b.eigenvalues()[k], cb[0] * mode(u0, V.col(1)) + cb[1] * mode(u1, V.col(0)));
    }
    K = out;
    return true;
}

/// The StVK Hessian of one face (9×9, vertex-major): H_ab = A·h Σ_ij d_a[i] d_b[j] K_ij with
/// K = ∂P/∂F (6×6), projected to PSD when asked (in closed form: 0.6 µs against 1.7 µs for a 6×6
/// eigensolve, the two within 3e-14, measured).
Eigen::Matrix<double, 9, 9> stretch_hessian(const FaceDeformation& def, double mu, double lambda, double scale,
                                            bool project) {
    const Eigen::Matrix<double, 3, 2>& F = def.F;
    const Eigen::Matrix2d G = def.green();
    const Eigen::Matrix2d S = 2.0 * mu * G + lambda * G.trace() * Eigen::Matrix2d::Identity();
    const Eigen::Matrix3d FFt = F * F.transpose();
    Eigen::Matrix<double, 6, 6> K;
    for (int i = 0; i < 2; ++i) {
        for (int j = 0; j < 2; ++j) {
            Eigen::Matrix3d k = S(j, i) * Eigen::Matrix3d::Identity() + mu * F.col(j) * F.col(i).transpose() +
                                lambda * F.col(i) * F.col(j).transpose();
            if (i == j) k += mu * FFt;
            K.block<3, 3>(3 * i, 3 * j) = k;
        }
    }
    if (project && !project_stvk(F, mu, lambda, K)) K = project_psd<6>(0.5 * (K + K.transpose()));
    Eigen::Matrix<double, 9, 9> h;
    for (int a = 0; a < 3; ++a) {
        for (int b = 0; b < 3; ++b) {
            Eigen::Matrix3d blk = Eigen::Matrix3d::Zero();
            for (int i = 0; i < 2; ++i) {
                for (int j = 0; j < 2; ++j) blk += (def.d(i, a) * def.d(j, b)) * K.block<3, 3>(3 * i, 3 * j);
            }
            h.block<3, 3>(3 * a, 3 * b) = scale * blk;
        }
    }
    return h;
}

/// Adds an element Hessian (vertex-major) into `values` at its slots; slot −1 (above the diagonal) is skipped.
template <int N>
void accumulate(double* values, const int* slot, const Eigen::Matrix<double, N, N>& h) {
    int k = 0;
    for (int a = 0; a < N / 3; ++a)
        for (int b = 0; b < N / 3; ++b)
            for (int i = 0; i < 3; ++i)
                for (int j = 0; j < 3; ++j, ++k) {
                    if (slot[k] >= 0) values[slot[k]] += h(3 * a + i, 3 * b + j);
                }
}

Vec3d row(const MatX3d& x, Index i) { return x.row(i).transpose(); }
Vec3d row(const MatX3& x, Index i) { return x.row(i).transpose().cast<double>(); }

/// Throws pb4u::Error with a sentence for any input a Newton step cannot use.
void check_step_inputs(Index V, const MatX3d& x_t, const MatX3d& v_t, const std::vector<std::uint8_t>& pinned,
                       const MatX3d* pin_targets, const MatX3d* start, const MatX3d& x) {
    PB4U_CHECK(x_t.rows() == V && v_t.rows() == V, "Newton needs positions and velocities of ", V, " vertices.");
    const bool has_pins = !pinned.empty();
    PB4U_CHECK(!has_pins || (static_cast<Index>(pinned.size()) == V && pin_targets != nullptr),
               "Pinned vertices need a mask of ", V, " entries and their targets.");
    PB4U_CHECK(!has_pins || pin_targets->rows() == V, "Pin targets need one row for each of the ", V, " vertices.");
    PB4U_CHECK(start == nullptr || start->rows() == V, "The start point needs positions of ", V, " vertices; got ",
               start == nullptr ? 0 : start->rows(), ".");
    PB4U_CHECK(start == nullptr || start->allFinite(), "The start point has coordinates that are not finite.");
    PB4U_CHECK(&x != &x_t && &x != &v_t, "Newton writes its result into x, which must not be x_t or v_t.");
}

}  // namespace

/// The rest constants of the garment (copied from its Energy), the lower triangle of the
/// Hessian's pattern with each element entry's slot in it, and the buffers of one step.
struct NewtonSolver::Workspace {
    MatX3i faces;
    MatX4i hinges;
    VecXd face_area, hinge_rest_angle, hinge_weight;
    std::vector<HingeFade> fades;                ///< (H) Energy::hinge_fade
    std::vector<Eigen::Matrix2d> dm_inverse;
    Eigen::SparseMatrix<double> H;               ///< lower triangle, values overwritten each iteration
    std::vector<int> face_slots, hinge_slots, vertex_slots;   ///< 81, 144, 9 per element; −1 above the diagonal
    std::vector<std::vector<double>> partial;    ///< per-thread value arrays when assembling on several threads
    std::vector<SurfacePoint> surface;
    MatX3 query;                                 ///< float32 positions for the body query
    VertexContacts next;
    MatX3d g, trial, dx;
    Eigen::VectorXd rhs;

    explicit Workspace(const Energy& energy);
    /// The six terms at x (as Energy::terms computes them) and, with `out`, their gradient in one pass.
    EnergyTerms evaluate(const MatX3d& x, const MatX3d& x_t, const MatX3d& v_t, const Material& m, double dt,
                         const Vec3d& acceleration, const EnergyConfig& config, const VertexContacts* next_contacts,
                         const VertexContacts* now, const VecXd& vertex_area, MatX3d* out) const;
    void hessian(const MatX3d& x, const MatX3d& x_t, const Material& m, double dt, const EnergyConfig& config,
                 const VertexContacts* next_contacts, const VertexContacts* now, const VecXd& vertex_area,
                 bool project, BendingProjection bending);
    void contacts(const BodyQuery& body, const MatX3d& x, Scalar radius);
};

NewtonSolver::Workspace::Workspace(const Energy& energy)
    : faces(energy.faces()),
      hinges(energy.hinges()),
      face_area(energy.face_area()),
      hinge_rest_angle(energy.hinge_rest_angle()),
      hinge_weight(energy.hinge_weight()),
      fades(energy.hinge_fade()),
      dm_inverse(energy.dm_inverse()) {
    const Index V = energy.num_vertices(), F = static_cast<Index>(faces.rows()), Hn = static_cast<Index>(hinges.rows());
    const MatX3i& f = faces;
    // the lower triangle of the pattern: every face couples its 3 vertices, every hinge its 4
    std::vector<Eigen::Triplet<double>> t;
    t.reserve(static_cast<size_t>(45 * F + 78 * Hn + 6 * V));
    auto block = [&t](const Index* v, int n) {
        for (int a = 0; a < n; ++a)
            for (int b = 0; b < n; ++b)
                for (int i = 0; i < 3; ++i)
                    for (int j = 0; j < 3; ++j) {
                        if (3 * v[a] + i >= 3 * v[b] + j) t.emplace_back(3 * v[a] + i, 3 * v[b] + j, 0.0);
                    }
    };
    for (Index i = 0; i < F; ++i) {
        const Index v[3] = {f(i, 0), f(i, 1), f(i, 2)};
        block(v, 3);
    }
    for (Index h = 0; h < Hn; ++h) {
        const Index v[4] = {hinges(h, 0), hinges(h, 1), hinges(h, 2), hinges(h, 3)};
        block(v, 4);
    }
    for (Index i = 0; i < V; ++i) block(&i, 1);
    H.resize(3 * V, 3 * V);
    H.setFromTriplets(t.begin(), t.end());
    H.makeCompressed();
    const int* outer = H.outerIndexPtr();
    const int* inner = H.innerIndexPtr();
    auto slots = [&](std::vector<int>& out, const Index* v, int n) {
        for (int a = 0; a < n; ++a)
            for (int b = 0; b < n; ++b)
                for (int i = 0; i < 3; ++i)
                    for (int j = 0; j < 3; ++j) {
                        const Index r = 3 * v[a] + i, c = 3 * v[b] + j;
                        if (r < c) {
                            out.push_back(-1);
                            continue;
                        }
                        const int* first = inner + outer[c];
                        out.push_back(static_cast<int>(std::lower_bound(first, inner + outer[c + 1], r) - inner));
                    }
    };
    face_slots.reserve(static_cast<size_t>(81 * F));
    for (Index i = 0; i < F; ++i) {
        const Index v[3] = {f(i, 0), f(i, 1), f(i, 2)};
        slots(face_slots, v, 3);
    }
    hinge_slots.reserve(static_cast<size_t>(144 * Hn));
    for (Index h = 0; h < Hn; ++h) {
        const Index v[4] = {hinges(h, 0), hinges(h, 1), hinges(h, 2), hinges(h, 3)};
        slots(hinge_slots, v, 4);
    }
    vertex_slots.reserve(static_cast<size_t>(9 * V));
    for (Index i = 0; i < V; ++i) slots(vertex_slots, &i, 1);
    g.resize(V, 3);
    trial.resize(V, 3);
    dx.resize(V, 3);
    rhs.resize(3 * V);
}

EnergyTerms NewtonSolver::Workspace::evaluate(const MatX3d& x, const MatX3d& x_t, const MatX3d& v_t,
                                             const Material& m, double dt, const Vec3d& acceleration,
                                             const EnergyConfig& config, const VertexContacts* next_contacts,
                                             const VertexContacts* now, const VecXd& vertex_area, MatX3d* out) const {
    const Index V = static_cast<Index>(x.rows());
    if (out != nullptr) out->setZero(V, 3);
    double stretching = 0;
    for (Index f = 0; f < static_cast<Index>(faces.rows()); ++f) {
        if (face_area[f] == 0.0) continue;
        const FaceDeformation def(row(x, faces(f, 0)), row(x, faces(f, 1)), row(x, faces(f, 2)),
                                  dm_inverse[static_cast<size_t>(f)]);
        const Eigen::Matrix2d G = def.green();
        const double tr = G.trace(), scale = face_area[f] * kThickness;
        stretching += scale * (m.mu * G.squaredNorm() + 0.5 * m.lambda * tr * tr);
        if (out == nullptr) continue;
        const Eigen::Matrix<double, 9, 1> ge = stretch_gradient(def, m.mu, m.lambda, scale);
        for (int c = 0; c < 3; ++c) out->row(faces(f, c)) += ge.segment<3>(3 * c).transpose();
    }
    double bending = 0;
    for (Index h = 0; h < static_cast<Index>(hinges.rows()); ++h) {
        if (hinge_weight[h] == 0.0 || m.bending == 0.0) continue;
        const Vec3d x0 = row(x, hinges(h, 0)), x1 = row(x, hinges(h, 1)), x2 = row(x, hinges(h, 2)),
                    x3 = row(x, hinges(h, 3));
        const double d = bend_delta(x0, x1, x2, x3, hinge_rest_angle[h]);
        const double kw = m.bending * hinge_weight[h];
        const HingeFade& fade = fades[static_cast<size_t>(h)];
        bool whole = false;
        const double s = hinge_fade_value(x0, x1, x2, x3, fade, whole);
        bending += 0.5 * kw * s * d * d;
        if (out == nullptr || !hinge_has_area(x0, x1, x2, x3)) continue;
        // E = ½ k w s δ², so ∇E = k w s δ ∇θ + ½ k w δ² ∇s
        Eigen::Matrix<double, 12, 1> ge = (kw * s * d) * dihedral_gradient<double>(x0, x1, x2, x3);
        if (!whole) ge += (0.5 * kw * d * d) * hinge_fade_gradient<double>(x0, x1, x2, x3, fade);
        for (int c = 0; c < 4; ++c) out->row(hinges(h, c)) += ge.segment<3>(3 * c).transpose();
    }
    const double inv_dt2 = 1.0 / (dt * dt);
    const bool friction_on = now != nullptr && config.friction > 0;
    double gravity = 0, inertia = 0, collision = 0, friction = 0;
    for (Index i = 0; i < V; ++i) {
        const double mass = m.density * vertex_area[i];
        const Vec3d xi = row(x, i), xt = row(x_t, i);
        const Vec3d predicted = xt + row(v_t, i);
        gravity -= mass * (xi - xt).dot(acceleration);
        inertia += mass * (xi - predicted).squaredNorm();
        Vec3d gi = -mass * acceleration + mass * inv_dt2 * (xi - predicted);
        if (next_contacts != nullptr && next_contacts->active[static_cast<size_t>(i)]) {
            const Vec3d n = row(next_contacts->normal, i);
            const double depth = std::max(config.collision_epsilon - (xi - row(next_contacts->point, i)).dot(n), 0.0);
            collision += depth * depth * depth;
            gi -= 3.0 * config.collision_weight * depth * depth * n;
        }
        if (friction_on && now->active[static_cast<size_t>(i)]) {
            const Vec3d n = row(now->normal, i);
            if ((xt - row(now->point, i)).dot(n) < config.friction_radius) {
                const Vec3d slip = xi - (xt + row(now->body_motion, i));
                const Vec3d tangential = slip - slip.dot(n) * n;
                const double s = config.slip_smoothing;
                const double smooth = std::sqrt(tangential.squaredNorm() + s * s);
                friction += mass * (smooth - s);
                gi += config.friction * kGravity * mass * tangential / smooth;
            }
        }
        if (out != nullptr) out->row(i) += gi.transpose();
    }
    EnergyTerms terms;
    terms.value = {stretching, bending, gravity, inertia * 0.5 * inv_dt2, config.collision_weight * collision,
                   friction_on ? config.friction * kGravity * friction : 0.0};
    return terms;
}

void NewtonSolver::Workspace::hessian(const MatX3d& x, const MatX3d& x_t, const Material& m, double dt,
                                      const EnergyConfig& config, const VertexContacts* next_contacts,
                                      const VertexContacts* now, const VecXd& vertex_area, bool project,
                                      BendingProjection bending) {
    const Index nnz = static_cast<Index>(H.nonZeros());
    double* values = H.valuePtr();
    std::fill(values, values + nnz, 0.0);
    const Index F = static_cast<Index>(faces.rows()), Hn = static_cast<Index>(hinges.rows());
    const int threads = std::max(1, num_threads());
    const Index chunks = std::max<Index>(1, std::min<Index>(threads, (F + Hn) / 256 + 1));
    if (chunks > 1 && partial.size() < static_cast<size_t>(threads)) partial.resize(static_cast<size_t>(threads));
    // one thread writes straight into H; several each into their own array, summed after
    detail::parallel_for(chunks, [&](Index chunk, int tid) {
        double* out = values;
        if (chunks > 1) {
            std::vector<double>& p = partial[static_cast<size_t>(tid)];
            p.assign(static_cast<size_t>(nnz), 0.0);
            out = p.data();
        }
        for (Index f = F * chunk / chunks; f < F * (chunk + 1) / chunks; ++f) {
            if (face_area[f] == 0.0) continue;
            const FaceDeformation def(row(x, faces(f, 0)), row(x, faces(f, 1)), row(x, faces(f, 2)),
                                      dm_inverse[static_cast<size_t>(f)]);
            accumulate<9>(out, &face_slots[static_cast<size_t>(81 * f)],
                          stretch_hessian(def, m.mu, m.lambda, face_area[f] * kThickness, project));
        }
        if (m.bending == 0.0) return;
        for (Index e = Hn * chunk / chunks; e < Hn * (chunk + 1) / chunks; ++e) {
            if (hinge_weight[e] == 0.0) continue;
            const std::array<Vec3d, 4> p = {row(x, hinges(e, 0)), row(x, hinges(e, 1)), row(x, hinges(e, 2)),
                                            row(x, hinges(e, 3))};
            if (!hinge_has_area(p[0], p[1], p[2], p[3])) continue;
            const double kw = m.bending * hinge_weight[e];
            Eigen::Matrix<double, 12, 12> h;
            const HingeFade& fade = fades[static_cast<size_t>(e)];
            if (project && bending == BendingProjection::GaussNewton) {
                // the fade scales the Gauss–Newton part; its own derivatives are left out
                const Eigen::Matrix<double, 12, 1> gt = dihedral_gradient<double>(p[0], p[1], p[2], p[3]);
                bool whole = false;
                const double s = hinge_fade_value(p[0], p[1], p[2], p[3], fade, whole);
                h = (kw * s) * gt * gt.transpose();
            } else {
                h = bend_hessian(p, hinge_rest_angle[e], kw, fade);
                if (project) h = project_hinge_psd(h);
            }
            accumulate<12>(out, &hinge_slots[static_cast<size_t>(144 * e)], h);
        }
    });
    if (chunks > 1) {
        for (Index c = 0; c < chunks && c < static_cast<Index>(partial.size()); ++c) {
            const std::vector<double>& p = partial[static_cast<size_t>(c)];
            if (p.empty()) continue;
            for (Index k = 0; k < nnz; ++k) values[k] += p[static_cast<size_t>(k)];
        }
    }
    const bool friction_on = now != nullptr && config.friction > 0;
    for (Index i = 0; i < static_cast<Index>(vertex_area.size()); ++i) {
        const double mass = m.density * vertex_area[i];
        const Eigen::Matrix3d h =
            detail::vertex_hessian(i, mass, dt, row(x, i), row(x_t, i), next_contacts, now, friction_on, config);
        accumulate<3>(values, &vertex_slots[static_cast<size_t>(9 * i)], h);
    }
}

void NewtonSolver::Workspace::contacts(const BodyQuery& body, const MatX3d& x, Scalar radius) {
    const Index V = static_cast<Index>(x.rows());
    query = x.cast<Scalar>();
    body.closest(query, radius, surface);
    if (next.point.rows() != V) {
        next.point.setZero(V, 3);
        next.normal.setZero(V, 3);
        next.body_motion.setZero(V, 3);
    }
    next.active.assign(static_cast<size_t>(V), 0);
    for (Index i = 0; i < V; ++i) {
        const SurfacePoint& p = surface[static_cast<size_t>(i)];
        if (!p.found()) {
            next.point.row(i).setZero();
            next.normal.row(i).setZero();
            continue;
        }
        next.active[static_cast<size_t>(i)] = 1;
        next.point.row(i) = p.point.transpose();
        next.normal.row(i) = p.normal.transpose();
    }
}

NewtonSolver::NewtonSolver(ConstRef<MatX3> rest, ConstRef<MatX3i> faces)
    : energy_(rest, faces), work_(std::make_unique<Workspace>(energy_)) {}

NewtonSolver::~NewtonSolver() = default;

NewtonReport NewtonSolver::step(const MatX3d& x_t, const MatX3d& v_t, const Material& m, double dt,
                                const Vec3d& acceleration, const EnergyConfig& config, const BodyQuery* body_next,
                                const VertexContacts* contact_now, const std::vector<std::uint8_t>& pinned,
                                const MatX3d* pin_targets, const NewtonOptions& options, MatX3d& x,
                                const MatX3d* start) {
    const Clock::time_point step_start = Clock::now();
    Workspace& w = *work_;
    const Index V = energy_.num_vertices();
    check_step_inputs(V, x_t, v_t, pinned, pin_targets, start, x);
    const bool has_pins = !pinned.empty();
    NewtonReport r;
    NewtonTimings& time = r.timings;
    double heaviest = 0;
    for (Index i = 0; i < V; ++i) heaviest = std::max(heaviest, m.density * energy_.vertex_area()[i]);
    r.tolerance = options.tolerance * heaviest * kGravity;
    if (start != nullptr) {
        if (start != &x) x = *start;
    } else {
        x = x_t + v_t;   // the inertial prediction
    }
    if (has_pins) {
        for (Index i = 0; i < V; ++i) {
            if (pinned[static_cast<size_t>(i)]) x.row(i) = pin_targets->row(i);
        }
    }
    MatX3d& g = w.g;
    auto free_gradient = [&]() {
        if (!has_pins) return;
        for (Index i = 0; i < V; ++i) {
            if (pinned[static_cast<size_t>(i)]) g.row(i).setZero();
        }
    };
    const Scalar radius = static_cast<Scalar>(options.contact_radius);
    auto query = [&]() {
        const Clock::time_point t0 = Clock::now();
        w.contacts(*body_next, x, radius);
        time.contacts += ms_since(t0);
    };
    auto evaluate = [&]() {
        const Clock::time_point t0 = Clock::now();
        const VertexContacts* next = body_next != nullptr ? &w.next : nullptr;
        const EnergyTerms terms =
            w.evaluate(x, x_t, v_t, m, dt, acceleration, config, next, contact_now, energy_.vertex_area(), &g);
        time.gradient += ms_since(t0);
        return terms;
    };
    if (body_next != nullptr) query();
    const VertexContacts* next_ptr = body_next != nullptr ? &w.next : nullptr;
    EnergyTerms terms = evaluate();
    r.start_energy = terms.total();
    for (r.iterations = 0; r.iterations <= options.max_iterations; ++r.iterations) {
        free_gradient();
        r.gradient_norm = g.cwiseAbs().maxCoeff();
        r.energy_history.push_back(terms.total());
        r.gradient_history.push_back(r.gradient_norm);
        if (r.gradient_norm <= r.tolerance) {
            r.converged = true;
            break;
        }
        if (r.iterations == options.max_iterations) break;
        const bool project = r.gradient_norm > options.exact_below * r.tolerance;
        Clock::time_point t0 = Clock::now();
        w.hessian(x, x_t, m, dt, config, next_ptr, contact_now, energy_.vertex_area(), project,
                  options.bending_projection);
        if (has_pins) {
            // eliminate pinned coordinates: identity rows and columns
            Eigen::SparseMatrix<double>& H = w.H;
            for (int k = 0; k < H.outerSize(); ++k) {
                const bool col_pinned = pinned[static_cast<size_t>(k / 3)] != 0;
                for (Eigen::SparseMatrix<double>::InnerIterator it(H, k); it; ++it) {
                    if (col_pinned || pinned[static_cast<size_t>(it.row() / 3)] != 0) {
                        it.valueRef() = it.row() == it.col() ? 1.0 : 0.0;
                    }
                }
            }
        }
        time.hessian += ms_since(t0);
        t0 = Clock::now();
        r.largest_shift = std::max(r.largest_shift, cholesky_.factorize(w.H));
        time.factorize += ms_since(t0);
        t0 = Clock::now();
        w.rhs = Eigen::Map<const Eigen::VectorXd>(g.data(), g.size());
        const Eigen::VectorXd dv = -cholesky_.solve(w.rhs);
        Eigen::Map<Eigen::VectorXd>(w.dx.data(), w.dx.size()) = dv;
        const double slope = w.rhs.dot(dv);
        time.solve += ms_since(t0);
        t0 = Clock::now();
        const double e0 = terms.total();
        double alpha = 1.0;
        bool accepted = false;
        for (int ls = 0; ls < options.line_search_steps; ++ls, alpha *= 0.5) {
            w.trial = x + alpha * w.dx;
            // the current contacts, linearised: re-queried once the step is taken
            const EnergyTerms trial_terms = w.evaluate(w.trial, x_t, v_t, m, dt, acceleration, config, next_ptr,
                                                       contact_now, energy_.vertex_area(), nullptr);
            if (trial_terms.total() <= e0 + 1e-4 * alpha * slope) {
                accepted = true;
                break;
            }
        }
        time.line_search += ms_since(t0);
        if (!accepted) {   // no descent left at this precision: report as not converged
            r.line_search_failures = 1;
            break;
        }
        x.swap(w.trial);
        if (body_next != nullptr && r.iterations < options.requery_iterations) query();
        terms = evaluate();
    }
    r.terms = terms;
    r.energy = terms.total();
    time.total = ms_since(step_start);
    return r;
}

}  // namespace pb4u
