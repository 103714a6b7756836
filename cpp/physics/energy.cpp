#include "pb4u/energy.hpp"

#include <algorithm>
#include <cmath>

#include <Eigen/Eigenvalues>
#include <unsupported/Eigen/AutoDiff>

#include "pb4u/error.hpp"

namespace pb4u {
namespace {

Vec3d at(const MatX3& x, Index i) { return x.row(i).transpose().cast<double>(); }
Vec3d at(ConstRef<MatX3> x, Index i) { return x.row(i).transpose().cast<double>(); }
Vec3d at(const MatX3d& x, Index i) { return x.row(i).transpose(); }

template <class T>
using V3 = Eigen::Matrix<T, 3, 1>;

double value_of(double v) { return v; }
template <class D>
double value_of(const Eigen::AutoDiffScalar<D>& v) { return value_of(v.value()); }   // nested: the innermost value

/// StVK membrane energy of one face: A·h·(μ‖G‖² + ½λ tr(G)²), G = ½(FᵀF − I), F = Ds·Dm⁻¹.
template <class T>
T stretch_element(const V3<T>& a, const V3<T>& b, const V3<T>& c, const Eigen::Matrix2d& dm_inverse, double mu,
                  double lambda, double area) {
    Eigen::Matrix<T, 3, 2> ds;
    ds.col(0) = b - a;
    ds.col(1) = c - a;
    const Eigen::Matrix<T, 3, 2> F = ds * dm_inverse.cast<T>();
    const Eigen::Matrix<T, 2, 2> G = T(0.5) * (F.transpose() * F - Eigen::Matrix<T, 2, 2>::Identity());
    const T tr = G(0, 0) + G(1, 1);
    const T g2 = G(0, 0) * G(0, 0) + G(0, 1) * G(0, 1) + G(1, 0) * G(1, 0) + G(1, 1) * G(1, 1);
    return T(area * kThickness) * (T(mu) * g2 + T(0.5 * lambda) * tr * tr);
}

/// The signed dihedral angle of a hinge, for any scalar type (see dihedral_angle).
template <class T>
T dihedral(const V3<T>& x0, const V3<T>& x1, const V3<T>& x2, const V3<T>& x3) {
    const V3<T> e = x1 - x0;
    const V3<T> n0 = e.cross(x2 - x0);
    const V3<T> n1 = (x3 - x0).cross(e);
    T len = e.norm();
    if (value_of(len) < 1e-30) len = T(1e-30);
    const T s = n0.cross(n1).dot(e) / len;
    const T c = n0.dot(n1);
    if (value_of(s) * value_of(s) + value_of(c) * value_of(c) <= 1e-40) return T(0.0);
    using std::atan2;
    return atan2(s, c);
}

/// Bending energy of one hinge: k_b·w·½·δ², δ = θ − θ₀ wrapped to (−π, π].
template <class T>
T bend_element(const V3<T>& x0, const V3<T>& x1, const V3<T>& x2, const V3<T>& x3, double rest_angle, double weight,
               double kb) {
    using std::atan2;
    using std::cos;
    using std::sin;
    T d = dihedral(x0, x1, x2, x3) - T(rest_angle);
    d = atan2(sin(d), cos(d));
    return T(kb * weight * 0.5) * d * d;
}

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
    for (Index h = 0; h < H; ++h) {
        const Vec3d x0 = at(rest, hinges_(h, 0)), x1 = at(rest, hinges_(h, 1));
        hinge_rest_angle_[h] = dihedral_angle(x0, x1, at(rest, hinges_(h, 2)), at(rest, hinges_(h, 3)));
        const double pair = face_area_[topo.hinge_faces(h, 0)] + face_area_[topo.hinge_faces(h, 1)];
        hinge_weight_[h] = pair > 0 ? (x1 - x0).squaredNorm() / (4.0 * pair) : 0.0;
    }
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
                                            at(x, hinges_(h, 3)), hinge_rest_angle_[h], hinge_weight_[h], m.bending);
            continue;
        }
        std::array<V3<Ad12>, 4> p;
        for (int c = 0; c < 4; ++c) {
            for (int k = 0; k < 3; ++k) p[static_cast<size_t>(c)][k] = Ad12(x(hinges_(h, c), k), 12, 3 * c + k);
        }
        const Ad12 e = bend_element<Ad12>(p[0], p[1], p[2], p[3], hinge_rest_angle_[h], hinge_weight_[h], m.bending);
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

/// Second derivatives of an element energy of N scalar inputs by nested forward-mode AD.
template <int N, class Fn>
Eigen::Matrix<double, N, N> element_hessian(const Eigen::Matrix<double, N, 1>& q, Fn&& energy) {
    using Inner = Eigen::AutoDiffScalar<Eigen::Matrix<double, N, 1>>;
    using Outer = Eigen::AutoDiffScalar<Eigen::Matrix<Inner, N, 1>>;
    Eigen::Matrix<Outer, N, 1> v;
    for (int i = 0; i < N; ++i) {
        v[i].value() = Inner(q[i], N, i);
        v[i].derivatives() = Eigen::Matrix<Inner, N, 1>::Unit(N, i);
        for (int j = 0; j < N; ++j) v[i].derivatives()[j].derivatives().setZero();
    }
    const Outer e = energy(v);
    Eigen::Matrix<double, N, N> h;
    for (int i = 0; i < N; ++i) {
        for (int j = 0; j < N; ++j) h(i, j) = e.derivatives()[i].derivatives()[j];
    }
    return 0.5 * (h + h.transpose());
}

template <int N>
Eigen::Matrix<double, N, N> project_psd(const Eigen::Matrix<double, N, N>& h) {
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, N, N>> eig(h);
    const Eigen::Matrix<double, N, 1> clamped = eig.eigenvalues().cwiseMax(0.0);
    return eig.eigenvectors() * clamped.asDiagonal() * eig.eigenvectors().transpose();
}

template <int N>
void scatter(std::vector<Eigen::Triplet<double>>& out, const Eigen::Matrix<double, N, N>& h, const Index* vertices) {
    for (int a = 0; a < N / 3; ++a) {
        for (int b = 0; b < N / 3; ++b) {
            for (int i = 0; i < 3; ++i) {
                for (int j = 0; j < 3; ++j) {
                    out.emplace_back(3 * vertices[a] + i, 3 * vertices[b] + j, h(3 * a + i, 3 * b + j));
                }
            }
        }
    }
}

}  // namespace

Eigen::SparseMatrix<double> Energy::hessian(const MatX3d& x, const MatX3d& x_t, const MatX3d& /*v_t*/,
                                            const Material& m, double dt, const EnergyConfig& config,
                                            const VertexContacts* next, const VertexContacts* now,
                                            bool project) const {
    const Index V = num_vertices();
    PB4U_CHECK(x.rows() == V && x_t.rows() == V, "The Hessian needs positions of ", V, " vertices.");
    std::vector<Eigen::Triplet<double>> t;
    t.reserve(static_cast<size_t>(81 * faces_.rows() + 144 * hinges_.rows() + 9 * V));
    for (Index f = 0; f < static_cast<Index>(faces_.rows()); ++f) {
        if (face_area_[f] == 0.0) continue;
        Eigen::Matrix<double, 9, 1> q;
        for (int c = 0; c < 3; ++c) q.segment<3>(3 * c) = x.row(faces_(f, c)).transpose();
        const Eigen::Matrix2d& dmi = dm_inverse_[static_cast<size_t>(f)];
        const double area = face_area_[f];
        auto fn = [&](const auto& v) {
            using T = typename std::decay_t<decltype(v)>::Scalar;
            return stretch_element<T>(v.template segment<3>(0), v.template segment<3>(3), v.template segment<3>(6), dmi,
                                      m.mu, m.lambda, area);
        };
        Eigen::Matrix<double, 9, 9> h = element_hessian<9>(q, fn);
        if (project) h = project_psd<9>(h);
        const Index vs[3] = {faces_(f, 0), faces_(f, 1), faces_(f, 2)};
        scatter<9>(t, h, vs);
    }
    for (Index e = 0; e < static_cast<Index>(hinges_.rows()); ++e) {
        if (hinge_weight_[e] == 0.0 || m.bending == 0.0) continue;
        Eigen::Matrix<double, 12, 1> q;
        for (int c = 0; c < 4; ++c) q.segment<3>(3 * c) = x.row(hinges_(e, c)).transpose();
        const double rest = hinge_rest_angle_[e], weight = hinge_weight_[e];
        auto fn = [&](const auto& v) {
            using T = typename std::decay_t<decltype(v)>::Scalar;
            return bend_element<T>(v.template segment<3>(0), v.template segment<3>(3), v.template segment<3>(6),
                                   v.template segment<3>(9), rest, weight, m.bending);
        };
        Eigen::Matrix<double, 12, 12> h = element_hessian<12>(q, fn);
        if (project) h = project_psd<12>(h);
        const Index vs[4] = {hinges_(e, 0), hinges_(e, 1), hinges_(e, 2), hinges_(e, 3)};
        scatter<12>(t, h, vs);
    }
    const bool friction_on = now != nullptr && config.friction > 0;
    for (Index i = 0; i < V; ++i) {
        const double mass = m.density * vertex_area_[i];
        Eigen::Matrix3d h = (mass / (dt * dt)) * Eigen::Matrix3d::Identity();
        const Vec3d xi = at(x, i), xt = at(x_t, i);
        if (next != nullptr && next->active[static_cast<size_t>(i)]) {
            const Vec3d n = at(next->normal, i);
            const double depth = std::max(config.collision_epsilon - (xi - at(next->point, i)).dot(n), 0.0);
            h += 6.0 * config.collision_weight * depth * n * n.transpose();
        }
        if (friction_on && now->active[static_cast<size_t>(i)]) {
            const Vec3d n = at(now->normal, i);
            if ((xt - at(now->point, i)).dot(n) < config.friction_radius) {
                const Vec3d slip = xi - (xt + at(now->body_motion, i));
                const Eigen::Matrix3d P = Eigen::Matrix3d::Identity() - n * n.transpose();
                const Vec3d tangential = P * slip;
                const double s = config.slip_smoothing;
                const double smooth = std::sqrt(tangential.squaredNorm() + s * s);
                h += config.friction * kGravity * mass *
                     (P / smooth - tangential * tangential.transpose() / (smooth * smooth * smooth));
            }
        }
        for (int a = 0; a < 3; ++a) {
            for (int b = 0; b < 3; ++b) t.emplace_back(3 * i + a, 3 * i + b, h(a, b));
        }
    }
    Eigen::SparseMatrix<double> H(3 * V, 3 * V);
    H.setFromTriplets(t.begin(), t.end());
    return H;
}

}  // namespace pb4u
