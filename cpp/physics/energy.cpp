#include "pb4u/energy.hpp"

#include <algorithm>
#include <cmath>

#include "pb4u/error.hpp"

namespace pb4u {
namespace {

Vec3d at(ConstRef<MatX3> x, Index i) { return x.row(i).transpose().cast<double>(); }

}  // namespace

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
    const Vec3d e = x1 - x0;
    const Vec3d n0 = e.cross(x2 - x0);   // face (v0, v1, v2)
    const Vec3d n1 = (x3 - x0).cross(e); // face (v1, v0, v3), wound the same way
    const double len = std::max(e.norm(), 1e-30);
    const double s = n0.cross(n1).dot(e / len);
    const double c = n0.dot(n1);
    if (s * s + c * c <= 1e-40) return 0.0;
    return std::atan2(s, c);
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
    const Index V = num_vertices();
    PB4U_CHECK(x.rows() == V && x_t.rows() == V && v_t.rows() == V, "The energy needs positions of ", V,
               " vertices; got ", x.rows(), ", ", x_t.rows(), " and ", v_t.rows(), " rows.");
    PB4U_CHECK(dt > 0, "The time step must be positive.");
    EnergyTerms out;
    double stretching = 0;
    for (Index f = 0; f < static_cast<Index>(faces_.rows()); ++f) {
        if (face_area_[f] == 0.0) continue;
        const Vec3d a = at(x, faces_(f, 0));
        Eigen::Matrix<double, 3, 2> ds;
        ds.col(0) = at(x, faces_(f, 1)) - a;
        ds.col(1) = at(x, faces_(f, 2)) - a;
        const Eigen::Matrix<double, 3, 2> F = ds * dm_inverse_[static_cast<size_t>(f)];
        const Eigen::Matrix2d G = 0.5 * (F.transpose() * F - Eigen::Matrix2d::Identity());
        const double tr = G.trace();
        stretching += face_area_[f] * kThickness * (m.mu * G.squaredNorm() + 0.5 * m.lambda * tr * tr);
    }
    double bending = 0;
    for (Index h = 0; h < static_cast<Index>(hinges_.rows()); ++h) {
        const double theta = dihedral_angle(at(x, hinges_(h, 0)), at(x, hinges_(h, 1)), at(x, hinges_(h, 2)),
                                            at(x, hinges_(h, 3)));
        double d = theta - hinge_rest_angle_[h];
        d = std::atan2(std::sin(d), std::cos(d));
        bending += m.bending * hinge_weight_[h] * 0.5 * d * d;
    }
    double gravity = 0, inertia = 0, collision = 0, friction = 0;
    for (Index i = 0; i < V; ++i) {
        const double mass = m.density * vertex_area_[i];
        const Vec3d xi = at(x, i), xt = at(x_t, i);
        gravity -= mass * (xi - xt).dot(acceleration);
        inertia += mass * (xi - (xt + at(v_t, i))).squaredNorm();
        if (next != nullptr && next->active[static_cast<size_t>(i)]) {
            const double d = (xi - at(next->point, i)).dot(at(next->normal, i));
            const double depth = std::max(config.collision_epsilon - d, 0.0);
            collision += depth * depth * depth;
        }
        if (now != nullptr && config.friction > 0 && now->active[static_cast<size_t>(i)]) {
            const Vec3d n = at(now->normal, i);
            if ((xt - at(now->point, i)).dot(n) < config.friction_radius) {
                const Vec3d slip = xi - (xt + at(now->body_motion, i));
                const Vec3d tangential = slip - slip.dot(n) * n;
                const double s = config.slip_smoothing;
                friction += mass * (std::sqrt(tangential.squaredNorm() + s * s) - s);
            }
        }
    }
    out.value = {stretching, bending, gravity, inertia / (2.0 * dt * dt), config.collision_weight * collision,
                 config.friction * kGravity * friction};
    if (now == nullptr || config.friction <= 0) out.value[5] = 0.0;
    return out;
}

}  // namespace pb4u
