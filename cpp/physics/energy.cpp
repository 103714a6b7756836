#include "pb4u/energy.hpp"

#include <algorithm>
#include <cmath>

#include <Eigen/Eigenvalues>

#include "pb4u/error.hpp"
#include "pb4u/threads.hpp"
#include "../core/parallel.hpp"
#include "elements.hpp"

namespace pb4u {
namespace {

using detail::V3;
using detail::project_psd;
using detail::bend_element;
using detail::dihedral;
using detail::hinge_has_area;
using detail::stretch_element;
using detail::stvk_state;
using detail::stvk_stress_derivative;
using detail::corner_vectors;

Vec3d at(const MatX3& x, Index i) { return x.row(i).transpose().cast<double>(); }
Vec3d at(ConstRef<MatX3> x, Index i) { return x.row(i).transpose().cast<double>(); }
Vec3d at(const MatX3d& x, Index i) { return x.row(i).transpose(); }

}  // namespace

VertexContacts vertex_contacts(const std::vector<SurfacePoint>& points, Index n) {
    VertexContacts c;
    c.point = MatX3::Zero(n, 3);
    c.normal = MatX3::Zero(n, 3);
    c.body_motion = MatX3::Zero(n, 3);
    c.active.assign(static_cast<size_t>(n), 0);
    for (Index i = 0; i < n && i < static_cast<Index>(points.size()); ++i) {
        const SurfacePoint& p = points[static_cast<size_t>(i)];
        if (!p.found()) continue;
        c.active[static_cast<size_t>(i)] = 1;
        c.point.row(i) = p.point.transpose();
        c.normal.row(i) = p.normal.transpose();
    }
    return c;
}

VertexContacts vertex_contacts(const std::vector<SurfacePoint>& points, Index n, const BodyQuery& query_start,
                               const MatX3& body_start, const MatX3& body_end) {
    VertexContacts c = vertex_contacts(points, n);
    for (Index i = 0; i < n && i < static_cast<Index>(points.size()); ++i) {
        const SurfacePoint& p = points[static_cast<size_t>(i)];
        if (!p.found()) continue;
        c.body_motion.row(i) = (query_start.interpolate(body_end, p) - query_start.interpolate(body_start, p)).transpose();
    }
    return c;
}

double EnergyTerms::total() const {
    double t = 0;
    for (const double v : value) t += v;
    return t;
}

double EnergyTerms::operator[](const std::string& name) const {
    for (size_t i = 0; i < kEnergyTerms.size(); ++i) {
        if (name == kEnergyTerms[i]) return value[i];
    }
    fail("There is no energy term '", name, "'.");
}

double dihedral_angle(const Vec3d& x0, const Vec3d& x1, const Vec3d& x2, const Vec3d& x3) {
    // faces (v0, v1, v2) and (v1, v0, v3), wound the same way
    return dihedral<double>(x0, x1, x2, x3);
}

Energy::Energy(ConstRef<MatX3> rest, ConstRef<MatX3i> faces) : faces_(faces) {
    const Topology topo = build_topology(static_cast<Index>(rest.rows()), faces);
    hinges_ = topo.hinges;
    const Index F = static_cast<Index>(faces.rows());
    face_area_ = VecXd::Zero(F);
    dm_inverse_.assign(static_cast<size_t>(F), Eigen::Matrix2d::Zero());
    vertex_area_ = VecXd::Zero(rest.rows());
    for (Index f = 0; f < F; ++f) {
        const Vec3d a = at(rest, faces(f, 0)), u = at(rest, faces(f, 1)) - a, w = at(rest, faces(f, 2)) - a;
        const Vec3d cross = u.cross(w);
        const double double_area = cross.norm(), lu = u.norm();
        if (!(double_area > 1e-12 * std::max(lu * lu, 1e-30)) || !(lu > 0)) continue;  // degenerate: no energy
        const Vec3d e1 = u / lu, n = cross / double_area, e2 = n.cross(e1);
        Eigen::Matrix2d dm;
        dm << lu, w.dot(e1), 0.0, w.dot(e2);
        dm_inverse_[static_cast<size_t>(f)] = dm.inverse();
        face_area_[f] = 0.5 * double_area;
        for (int c = 0; c < 3; ++c) vertex_area_[faces(f, c)] += face_area_[f] / 3.0;
    }
    const Index H = topo.num_hinges();
    hinge_rest_angle_.resize(H);
    hinge_weight_.resize(H);
    hinge_fade_.assign(static_cast<size_t>(H), HingeFade{0.0, 0.0});
    for (Index h = 0; h < H; ++h) {
        const Vec3d x0 = at(rest, hinges_(h, 0)), x1 = at(rest, hinges_(h, 1));
        hinge_rest_angle_[h] = dihedral_angle(x0, x1, at(rest, hinges_(h, 2)), at(rest, hinges_(h, 3)));
        hinge_fade_[static_cast<size_t>(h)] = detail::hinge_fade_constants(x0, x1, at(rest, hinges_(h, 2)), at(rest, hinges_(h, 3)));
        const double pair = face_area_[topo.hinge_faces(h, 0)] + face_area_[topo.hinge_faces(h, 1)];
        hinge_weight_[h] = pair > 0 ? (x1 - x0).squaredNorm() / (4.0 * pair) : 0.0;
    }
    // the Hessian's sparsity: every face couples its 3 vertices, every hinge its 4, and each vertex
    // itself; each element entry's index into the value array is kept
    const Index V = static_cast<Index>(rest.rows());
    std::vector<Eigen::Triplet<double>> t;
    t.reserve(static_cast<size_t>(81 * F + 144 * H + 9 * V));
    auto block = [&t](const Index* v, int n) {
        for (int a = 0; a < n; ++a)
            for (int b = 0; b < n; ++b)
                for (int i = 0; i < 3; ++i)
                    for (int j = 0; j < 3; ++j) t.emplace_back(3 * v[a] + i, 3 * v[b] + j, 0.0);
    };
    for (Index f = 0; f < F; ++f) {
        const Index v[3] = {faces(f, 0), faces(f, 1), faces(f, 2)};
        block(v, 3);
    }
    for (Index h = 0; h < H; ++h) {
        const Index v[4] = {hinges_(h, 0), hinges_(h, 1), hinges_(h, 2), hinges_(h, 3)};
        block(v, 4);
    }
    for (Index i = 0; i < V; ++i) block(&i, 1);
    pattern_.resize(3 * V, 3 * V);
    pattern_.setFromTriplets(t.begin(), t.end());
    pattern_.makeCompressed();
    const int* outer = pattern_.outerIndexPtr();
    const int* inner = pattern_.innerIndexPtr();
    auto slot = [&](Index row, Index col) {
        const int* first = inner + outer[col];
        const int* last = inner + outer[col + 1];
        return static_cast<int>(std::lower_bound(first, last, row) - inner);
    };
    auto slots = [&](std::vector<int>& out, const Index* v, int n) {
        for (int a = 0; a < n; ++a)
            for (int b = 0; b < n; ++b)
                for (int i = 0; i < 3; ++i)
                    for (int j = 0; j < 3; ++j) out.push_back(slot(3 * v[a] + i, 3 * v[b] + j));
    };
    face_slots_.reserve(static_cast<size_t>(81 * F));
    for (Index f = 0; f < F; ++f) {
        const Index v[3] = {faces(f, 0), faces(f, 1), faces(f, 2)};
        slots(face_slots_, v, 3);
    }
    hinge_slots_.reserve(static_cast<size_t>(144 * H));
    for (Index h = 0; h < H; ++h) {
        const Index v[4] = {hinges_(h, 0), hinges_(h, 1), hinges_(h, 2), hinges_(h, 3)};
        slots(hinge_slots_, v, 4);
    }
    vertex_slots_.reserve(static_cast<size_t>(9 * V));
    for (Index i = 0; i < V; ++i) slots(vertex_slots_, &i, 1);
}

EnergyTerms Energy::terms(ConstRef<MatX3> x, ConstRef<MatX3> x_t, ConstRef<MatX3> v_t, const Material& m, double dt,
                          const Vec3d& acceleration, const EnergyConfig& config, const VertexContacts* next,
                          const VertexContacts* now) const {
    const MatX3d xd = x.cast<double>(), xtd = x_t.cast<double>(), vtd = v_t.cast<double>();
    return terms(xd, xtd, vtd, m, dt, acceleration, config, next, now, nullptr);
}

EnergyTerms Energy::terms(const MatX3d& x, const MatX3d& x_t, const MatX3d& v_t, const Material& m, double dt,
                          const Vec3d& acceleration, const EnergyConfig& config, const VertexContacts* next,
                          const VertexContacts* now, MatX3d* gradient) const {
    const Index V = num_vertices();
    PB4U_CHECK(x.rows() == V && x_t.rows() == V && v_t.rows() == V, "The energy needs positions of ", V,
               " vertices; got ", x.rows(), ", ", x_t.rows(), " and ", v_t.rows(), " rows.");
    PB4U_CHECK(dt > 0, "The time step must be positive.");
    if (gradient != nullptr) *gradient = MatX3d::Zero(V, 3);
    EnergyTerms out;
    double stretching = 0;
    using Ad9 = Eigen::AutoDiffScalar<Eigen::Matrix<double, 9, 1>>;
    using Ad12 = Eigen::AutoDiffScalar<Eigen::Matrix<double, 12, 1>>;
    for (Index f = 0; f < static_cast<Index>(faces_.rows()); ++f) {
        if (face_area_[f] == 0.0) continue;
        const Eigen::Matrix2d& dmi = dm_inverse_[static_cast<size_t>(f)];
        if (gradient == nullptr) {
            stretching += stretch_element<double>(at(x, faces_(f, 0)), at(x, faces_(f, 1)), at(x, faces_(f, 2)), dmi,
                                                  m.mu, m.lambda, face_area_[f]);
            continue;
        }
        std::array<V3<Ad9>, 3> p;
        for (int c = 0; c < 3; ++c) {
            for (int k = 0; k < 3; ++k) p[static_cast<size_t>(c)][k] = Ad9(x(faces_(f, c), k), 9, 3 * c + k);
        }
        const Ad9 e = stretch_element<Ad9>(p[0], p[1], p[2], dmi, m.mu, m.lambda, face_area_[f]);
        stretching += e.value();
        for (int c = 0; c < 3; ++c) gradient->row(faces_(f, c)) += e.derivatives().segment<3>(3 * c).transpose();
    }
    double bending = 0;
    for (Index h = 0; h < static_cast<Index>(hinges_.rows()); ++h) {
        if (gradient == nullptr) {
            bending += bend_element<double>(at(x, hinges_(h, 0)), at(x, hinges_(h, 1)), at(x, hinges_(h, 2)),
                                            at(x, hinges_(h, 3)), hinge_rest_angle_[h], hinge_weight_[h], m.bending,
                                            hinge_fade_[static_cast<size_t>(h)]);
            continue;
        }
        std::array<V3<Ad12>, 4> p;
        for (int c = 0; c < 4; ++c) {
            for (int k = 0; k < 3; ++k) p[static_cast<size_t>(c)][k] = Ad12(x(hinges_(h, c), k), 12, 3 * c + k);
        }
        // the fade's derivatives only where a face is below its threshold (elsewhere s = 1, ∇s = 0)
        const HingeFade& fade = hinge_fade_[static_cast<size_t>(h)];
        const Ad12 e = detail::hinge_unfaded(at(x, hinges_(h, 0)), at(x, hinges_(h, 1)), at(x, hinges_(h, 2)),
                                             at(x, hinges_(h, 3)), fade)
                           ? detail::bend_element_whole<Ad12>(p[0], p[1], p[2], p[3], hinge_rest_angle_[h],
                                                              hinge_weight_[h], m.bending)
                           : bend_element<Ad12>(p[0], p[1], p[2], p[3], hinge_rest_angle_[h], hinge_weight_[h],
                                                m.bending, fade);
        bending += e.value();
        for (int c = 0; c < 4; ++c) gradient->row(hinges_(h, c)) += e.derivatives().segment<3>(3 * c).transpose();
    }
    const double inv_dt2 = 1.0 / (dt * dt);
    const bool friction_on = now != nullptr && config.friction > 0;
    double gravity = 0, inertia = 0, collision = 0, friction = 0;
    for (Index i = 0; i < V; ++i) {
        const double mass = m.density * vertex_area_[i];
        const Vec3d xi = at(x, i), xt = at(x_t, i);
        const Vec3d predicted = xt + at(v_t, i);
        gravity -= mass * (xi - xt).dot(acceleration);
        inertia += mass * (xi - predicted).squaredNorm();
        Vec3d g = -mass * acceleration + mass * inv_dt2 * (xi - predicted);
        if (next != nullptr && next->active[static_cast<size_t>(i)]) {
            const Vec3d n = at(next->normal, i);
            const double d = (xi - at(next->point, i)).dot(n);
            const double depth = std::max(config.collision_epsilon - d, 0.0);
            collision += depth * depth * depth;
            g -= 3.0 * config.collision_weight * depth * depth * n;
        }
        if (friction_on && now->active[static_cast<size_t>(i)]) {
            const Vec3d n = at(now->normal, i);
            if ((xt - at(now->point, i)).dot(n) < config.friction_radius) {
                const Vec3d slip = xi - (xt + at(now->body_motion, i));
                const Vec3d tangential = slip - slip.dot(n) * n;
                const double s = config.slip_smoothing;
                const double smooth = std::sqrt(tangential.squaredNorm() + s * s);
                friction += mass * (smooth - s);
                g += config.friction * kGravity * mass * tangential / smooth;
            }
        }
        if (gradient != nullptr) gradient->row(i) += g.transpose();
    }
    out.value = {stretching, bending, gravity, inertia * 0.5 * inv_dt2, config.collision_weight * collision,
                 friction_on ? config.friction * kGravity * friction : 0.0};
    return out;
}

namespace {

/// Adds an element Hessian (vertex-major blocks) into a value array at its slots, in the order
/// the slots were recorded: vertex a, vertex b, then row and column within the 3×3 block.
template <int N>
void accumulate(std::vector<double>& out, const int* slot, const Eigen::Matrix<double, N, N>& h) {
    int k = 0;
    for (int a = 0; a < N / 3; ++a)
        for (int b = 0; b < N / 3; ++b)
            for (int i = 0; i < 3; ++i)
                for (int j = 0; j < 3; ++j) out[static_cast<size_t>(slot[k++])] += h(3 * a + i, 3 * b + j);
}



/// The StVK stretching Hessian of one face (9×9, vertex-major) in closed form: with F = Σ_c x_c d_cᵀ
/// and P = F·S, S = 2μG + λ tr(G) I, the blocks of ∂P/∂F are K_ij = S_ji I + μ(f_j f_iᵀ + δ_ij F Fᵀ)
/// + λ f_i f_jᵀ (f_i the columns of F), and H_ab = A·h Σ_ij d_a[i] d_b[j] K_ij.
Eigen::Matrix<double, 9, 9> stretch_hessian(const Vec3d& x0, const Vec3d& x1, const Vec3d& x2,
                                            const Eigen::Matrix2d& dmi, double mu, double lambda, double area,
                                            bool project) {
    Eigen::Matrix<double, 6, 6> K = stvk_stress_derivative(stvk_state(x0, x1, x2, dmi, mu, lambda), mu, lambda);
    if (project) {
        const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 6, 6>> eig(0.5 * (K + K.transpose()));
        K = eig.eigenvectors() * eig.eigenvalues().cwiseMax(0.0).asDiagonal() * eig.eigenvectors().transpose();
    }
    const Eigen::Matrix<double, 2, 3> d = corner_vectors(dmi);
    Eigen::Matrix<double, 9, 9> h;
    const double scale = area * kThickness;
    for (int a = 0; a < 3; ++a) {
        for (int b = 0; b < 3; ++b) {
            Eigen::Matrix3d blk = Eigen::Matrix3d::Zero();
            for (int i = 0; i < 2; ++i) {
                for (int j = 0; j < 2; ++j) blk += (d(i, a) * d(j, b)) * K.block<3, 3>(3 * i, 3 * j);
            }
            h.block<3, 3>(3 * a, 3 * b) = scale * blk;
        }
    }
    return h;
}

}  // namespace

Eigen::SparseMatrix<double> Energy::hessian(const MatX3d& x, const MatX3d& x_t, const MatX3d& /*v_t*/,
                                            const Material& m, double dt, const EnergyConfig& config,
                                            const VertexContacts* next, const VertexContacts* now,
                                            bool project) const {
    const Index V = num_vertices();
    PB4U_CHECK(x.rows() == V && x_t.rows() == V, "The Hessian needs positions of ", V, " vertices.");
    Eigen::SparseMatrix<double> H = pattern_;
    const Index nnz = static_cast<Index>(H.nonZeros());
    const int threads = std::max(1, num_threads());
    // one value array per thread, summed at the end: elements sharing a vertex need no locks
    std::vector<std::vector<double>> partial(static_cast<size_t>(threads));
    const Index F = static_cast<Index>(faces_.rows()), Hn = static_cast<Index>(hinges_.rows());
    const Index chunks = std::max<Index>(1, std::min<Index>(threads, (F + Hn) / 256 + 1));
    detail::parallel_for(chunks, [&](Index chunk, int tid) {
        std::vector<double>& out = partial[static_cast<size_t>(tid)];
        if (out.empty()) out.assign(static_cast<size_t>(nnz), 0.0);
        const Index f0 = F * chunk / chunks, f1 = F * (chunk + 1) / chunks;
        for (Index f = f0; f < f1; ++f) {
            if (face_area_[f] == 0.0) continue;
            const Eigen::Matrix<double, 9, 9> h =
                stretch_hessian(at(x, faces_(f, 0)), at(x, faces_(f, 1)), at(x, faces_(f, 2)),
                                dm_inverse_[static_cast<size_t>(f)], m.mu, m.lambda, face_area_[f], project);
            accumulate<9>(out, &face_slots_[static_cast<size_t>(81 * f)], h);
        }
        if (m.bending == 0.0) return;
        const Index h0 = Hn * chunk / chunks, h1 = Hn * (chunk + 1) / chunks;
        for (Index e = h0; e < h1; ++e) {
            if (hinge_weight_[e] == 0.0) continue;
            std::array<Vec3d, 4> q;
            for (int c = 0; c < 4; ++c) q[static_cast<size_t>(c)] = x.row(hinges_(e, c)).transpose();
            if (!hinge_has_area(q[0], q[1], q[2], q[3])) continue;   // degenerate: no derivatives
            Eigen::Matrix<double, 12, 12> h = detail::bend_hessian(q, hinge_rest_angle_[e], m.bending * hinge_weight_[e],
                                                                   hinge_fade_[static_cast<size_t>(e)]);
            if (project) h = project_psd<12>(h);
            accumulate<12>(out, &hinge_slots_[static_cast<size_t>(144 * e)], h);
        }
    });
    double* values = H.valuePtr();
    for (const std::vector<double>& p : partial) {
        if (p.empty()) continue;
        for (Index k = 0; k < nnz; ++k) values[k] += p[static_cast<size_t>(k)];
    }
    const bool friction_on = now != nullptr && config.friction > 0;
    for (Index i = 0; i < V; ++i) {
        const double mass = m.density * vertex_area_[i];
        const Eigen::Matrix3d h =
            detail::vertex_hessian(i, mass, dt, at(x, i), at(x_t, i), next, now, friction_on, config);
        const int* slot = &vertex_slots_[static_cast<size_t>(9 * i)];
        for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b) values[slot[3 * a + b]] += h(a, b);
    }
    return H;
}

}  // namespace pb4u
