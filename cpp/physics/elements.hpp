#pragma once
// Per-element formulas of the incremental potential (internal), shared by the energy with its
// global gradient and Hessian (energy.cpp) and the per-vertex solves of block descent
// (block_descent.cpp): StVK membrane and dihedral bending, values and derivatives.
#include <algorithm>
#include <array>
#include <cmath>

#include <Eigen/Eigenvalues>
#include <unsupported/Eigen/AutoDiff>

#include "pb4u/energy.hpp"

namespace pb4u::detail {

template <class T>
using V3 = Eigen::Matrix<T, 3, 1>;

inline double value_of(double v) { return v; }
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

/// atan(u)/u = 1 − u²/3 + u⁴/5 − … to the term in u^(Last−1)/Last (Last odd), in Horner's form
/// with u2 = u²; unrolled, so that it vectorises in a lane loop.
template <int Last>
inline double atan_series(double u2) {
    static_assert(Last % 2 == 1 && Last > 0, "the series' last denominator is odd");
    double p = (((Last - 1) / 2) % 2 ? -1.0 : 1.0) / Last;
#pragma GCC unroll 16
    for (int k = Last - 2; k >= 1; k -= 2) p = p * u2 + (((k - 1) / 2) % 2 ? -1.0 : 1.0) / k;
    return p;
}

/// atan2(y, x) in (−π, π] (−π for y = −0 and x < 0, as std::atan2) without branches, for loops
/// that run in vector lanes; 0 where both are 0. |y/x| or its inverse t ∈ [0, 1] is moved next to
/// the nearest of tan 0, tan π/8 and tan π/4 by atan t = c + atan((t − tan c)/(1 + t tan c)), so
/// that |u| ≤ tan π/16 and the series of atan u to u²⁵ leaves a remainder below 1e-18 of it.
inline double lane_atan2(double y, double x) {
    constexpr double pi = 3.14159265358979323846, tan_pi_8 = 0.41421356237309504880;
    const double ax = std::abs(x), ay = std::abs(y);
    const bool swap = ay > ax;
    const double num = swap ? ax : ay, den = swap ? ay : ax;
    const double t = num / (den > 0.0 ? den : 1.0);
    const bool high = t > 0.66817863791929891999, middle = !high && t > 0.19891236737965800691;
    const double tc = high ? 1.0 : middle ? tan_pi_8 : 0.0;
    const double base = high ? 0.25 * pi : middle ? 0.125 * pi : 0.0;
    const double u = (t - tc) / (1.0 + t * tc);
    double r = base + u * atan_series<25>(u * u);           // atan t, in [0, π/4]
    r = swap ? 0.5 * pi - r : r;       // atan of |y|/|x|, in [0, π/2]
    r = std::copysign(1.0, x) < 0.0 ? pi - r : r;   // x's sign bit, −0 too (std::signbit kept the lanes scalar)
    return std::copysign(r, y);
}

/// The share of its rest area below which a face fades the bending of its hinges out.
constexpr double kBendFadeArea = 0.25;   // python/pb4u/graph.py BEND_FADE_AREA

/// A hinge's fade constants (see hinge_fade): 1/|n_f|² for each wing f at kBendFadeArea of its rest
/// area, n0 = e × (x2 − x0), n1 = (x3 − x0) × e, e = x1 − x0, from the rest positions; 0 for a
/// wing without area at rest (such a hinge has no bending weight).
inline HingeFade hinge_fade_constants(const Vec3d& x0, const Vec3d& x1, const Vec3d& x2, const Vec3d& x3) {
    const Vec3d e = x1 - x0;
    const double a0 = e.cross(x2 - x0).squaredNorm(), a1 = (x3 - x0).cross(e).squaredNorm();
    const double f2 = kBendFadeArea * kBendFadeArea;
    return {a0 > 0.0 ? 1.0 / (f2 * a0) : 0.0, a1 > 0.0 ? 1.0 / (f2 * a1) : 0.0};
}

/// The smoothstep s(r) = 3r² − 2r³ below r = 1, 1 above it, and its slope 6r(1 − r).
template <class T>
T fade_step(const T& r) {
    if (value_of(r) >= 1.0) return T(1.0);
    return r * r * (T(3.0) - T(2.0) * r);
}
template <class T>
T fade_slope(const T& r) {
    if (value_of(r) >= 1.0) return T(0.0);
    return T(6.0) * r * (T(1.0) - r);
}

/// The factor s = s(r0)·s(r1), r_f = |n_f|²·c_f, by which a hinge's bending energy fades as one
/// of its faces collapses. A face passing through zero area turns its hinges' dihedral angle by
/// π at once; without the fade the energy jumps there and a collapsed face cannot unfold. s is 1
/// wherever both faces keep more than kBendFadeArea of their rest area.
template <class T>
T hinge_fade(const V3<T>& x0, const V3<T>& x1, const V3<T>& x2, const V3<T>& x3, const HingeFade& c) {
    const V3<T> e = x1 - x0;
    return fade_step<T>(e.cross(x2 - x0).squaredNorm() * T(c[0])) * fade_step<T>((x3 - x0).cross(e).squaredNorm() * T(c[1]));
}

/// ∇s (12, vertex-major) in closed form: with n = (b − a) × (c − a), ∂|n|²/∂a = 2n × (c − b),
/// ∂|n|²/∂b = 2n × (a − c), ∂|n|²/∂c = 2n × (b − a); wing 0 is (x0, x1, x2), wing 1 (x0, x3, x1).
template <class T>
Eigen::Matrix<T, 12, 1> hinge_fade_gradient(const V3<T>& x0, const V3<T>& x1, const V3<T>& x2, const V3<T>& x3,
                                            const HingeFade& c) {
    const V3<T> n0 = (x1 - x0).cross(x2 - x0), n1 = (x3 - x0).cross(x1 - x0);
    const T r0 = n0.squaredNorm() * T(c[0]), r1 = n1.squaredNorm() * T(c[1]);
    const T w0 = T(2.0 * c[0]) * fade_slope<T>(r0) * fade_step<T>(r1);
    const T w1 = T(2.0 * c[1]) * fade_slope<T>(r1) * fade_step<T>(r0);
    Eigen::Matrix<T, 12, 1> g;
    g.template segment<3>(0) = w0 * n0.cross(x2 - x1) + w1 * n1.cross(x1 - x3);
    g.template segment<3>(3) = w0 * n0.cross(x0 - x2) + w1 * n1.cross(x3 - x0);
    g.template segment<3>(6) = w0 * n0.cross(x1 - x0);
    g.template segment<3>(9) = w1 * n1.cross(x0 - x1);
    return g;
}

/// A hinge's fade s (hinge_fade) with the faces' areas computed once; `whole` is set when neither
/// face is below kBendFadeArea of its rest area (then s = 1 and ∇s = 0).
inline double hinge_fade_value(const Vec3d& x0, const Vec3d& x1, const Vec3d& x2, const Vec3d& x3, const HingeFade& c,
                               bool& whole) {
    const Vec3d e = x1 - x0;
    const double r0 = e.cross(x2 - x0).squaredNorm() * c[0], r1 = (x3 - x0).cross(e).squaredNorm() * c[1];
    whole = r0 >= 1.0 && r1 >= 1.0;
    return whole ? 1.0 : fade_step<double>(r0) * fade_step<double>(r1);
}

/// True when neither face of the hinge is below kBendFadeArea of its rest area (s = 1, ∇s = 0).
inline bool hinge_unfaded(const Vec3d& x0, const Vec3d& x1, const Vec3d& x2, const Vec3d& x3, const HingeFade& c) {
    bool whole = false;
    hinge_fade_value(x0, x1, x2, x3, c, whole);
    return whole;
}

/// δ = θ − θ₀ of a hinge wrapped to (−π, π] through atan2(sin δ, cos δ) (smooth for AD types).
template <class T>
T bend_angle_wrapped(const V3<T>& x0, const V3<T>& x1, const V3<T>& x2, const V3<T>& x3, double rest_angle) {
    using std::atan2;
    using std::cos;
    using std::sin;
    const T d = dihedral(x0, x1, x2, x3) - T(rest_angle);
    return atan2(sin(d), cos(d));
}

/// Bending energy of one hinge whose faces keep their area (s = 1): k_b·w·½·δ²; the same value as
/// bend_element there, without the fade's arithmetic.
template <class T>
T bend_element_whole(const V3<T>& x0, const V3<T>& x1, const V3<T>& x2, const V3<T>& x3, double rest_angle,
                     double weight, double kb) {
    const T d = bend_angle_wrapped<T>(x0, x1, x2, x3, rest_angle);
    return T(kb * weight * 0.5) * d * d;
}

/// Bending energy of one hinge: k_b·w·½·s·δ², δ = θ − θ₀ wrapped to (−π, π], s its fade.
template <class T>
T bend_element(const V3<T>& x0, const V3<T>& x1, const V3<T>& x2, const V3<T>& x3, double rest_angle, double weight,
               double kb, const HingeFade& fade) {
    const T d = bend_angle_wrapped<T>(x0, x1, x2, x3, rest_angle);
    return T(kb * weight * 0.5) * hinge_fade<T>(x0, x1, x2, x3, fade) * d * d;
}

/// ∇θ of the dihedral angle (12, vertex-major) in closed form: the wings move along their face
/// normals, ∇θ_2 = −|e| n0/|n0|², ∇θ_3 = −|e| n1/|n1|², the edge vertices share the rest by
/// where the wings project onto the edge, and the four sum to zero.
template <class T>
Eigen::Matrix<T, 12, 1> dihedral_gradient(const V3<T>& x0, const V3<T>& x1, const V3<T>& x2, const V3<T>& x3) {
    const V3<T> e = x1 - x0;
    const T len2 = e.squaredNorm();
    using std::sqrt;
    const T len = sqrt(len2);
    const V3<T> n0 = e.cross(x2 - x0), n1 = (x3 - x0).cross(e);
    const V3<T> g2 = -len * n0 / n0.squaredNorm(), g3 = -len * n1 / n1.squaredNorm();
    const V3<T> g0 = ((x2 - x1).dot(e) / len2) * g2 + ((x3 - x1).dot(e) / len2) * g3;
    Eigen::Matrix<T, 12, 1> g;   // by fixed-size segments: through the comma initialiser GCC 12 warns of reads past a Vec3d
    g.template segment<3>(0) = g0;
    g.template segment<3>(3) = -g0 - g2 - g3;
    g.template segment<3>(6) = g2;
    g.template segment<3>(9) = g3;
    return g;
}

/// True when both faces of the hinge have area (relative to the edge): only then are the
/// dihedral angle's derivatives defined.
/// The closest positive semi-definite matrix to a symmetric one (negative eigenvalues to zero).
template <int N>
Eigen::Matrix<double, N, N> project_psd(const Eigen::Matrix<double, N, N>& h) {
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, N, N>> eig(h);
    const Eigen::Matrix<double, N, 1> clamped = eig.eigenvalues().cwiseMax(0.0);
    return eig.eigenvectors() * clamped.asDiagonal() * eig.eigenvectors().transpose();
}

inline bool hinge_has_area(const Vec3d& x0, const Vec3d& x1, const Vec3d& x2, const Vec3d& x3) {
    const Vec3d e = x1 - x0;
    const double a0 = e.cross(x2 - x0).squaredNorm(), a1 = (x3 - x0).cross(e).squaredNorm();
    const double scale = std::max(e.squaredNorm(), 1e-30);
    return a0 > 1e-24 * scale * scale && a1 > 1e-24 * scale * scale;
}

/// The deformation of one face: F = Ds·Dm⁻¹ (3×2), G = ½(FᵀF − I) and the second Piola–Kirchhoff
/// stress S = 2μG + λ tr(G) I, so that ∂ψ/∂F = F·S.
struct StvkState {
    Eigen::Matrix<double, 3, 2> F;
    Eigen::Matrix2d G, S;
};

inline StvkState stvk_state(const Vec3d& x0, const Vec3d& x1, const Vec3d& x2, const Eigen::Matrix2d& dmi,
                            double mu, double lambda) {
    Eigen::Matrix<double, 3, 2> ds;
    ds.col(0) = x1 - x0;
    ds.col(1) = x2 - x0;
    StvkState s;
    s.F = ds * dmi;
    s.G = 0.5 * (s.F.transpose() * s.F - Eigen::Matrix2d::Identity());
    s.S = 2.0 * mu * s.G + lambda * s.G.trace() * Eigen::Matrix2d::Identity();
    return s;
}

/// ∂P/∂F of the StVK membrane (6×6, blocks K_ij, i, j the columns of F): K_ij = S_ji I +
/// μ(f_j f_iᵀ + δ_ij F Fᵀ) + λ f_i f_jᵀ (f_i the columns of F).
inline Eigen::Matrix<double, 6, 6> stvk_stress_derivative(const StvkState& s, double mu, double lambda) {
    const Eigen::Matrix<double, 3, 2>& F = s.F;
    const Eigen::Matrix3d FFt = F * F.transpose();
    Eigen::Matrix<double, 6, 6> K;
    for (int i = 0; i < 2; ++i) {
        for (int j = 0; j < 2; ++j) {
            Eigen::Matrix3d k = s.S(j, i) * Eigen::Matrix3d::Identity() + mu * F.col(j) * F.col(i).transpose() +
                                lambda * F.col(i) * F.col(j).transpose();
            if (i == j) k += mu * FFt;
            K.block<3, 3>(3 * i, 3 * j) = k;
        }
    }
    return K;
}

/// The membrane energy A·h·(μ‖G‖² + ½λ tr(G)²) of a face in its deformation state.
inline double stvk_energy(const StvkState& s, double mu, double lambda, double area) {
    const double tr = s.G(0, 0) + s.G(1, 1);
    return area * kThickness * (mu * s.G.squaredNorm() + 0.5 * lambda * tr * tr);
}

/// The diagonal block of one corner in a face's StVK Hessian (3×3): the contraction
/// A·h·Σ_ij d[i] d[j] K_ij of stvk_stress_derivative with the corner's vector d, which is
/// A·h·((dᵀSd) I + (μ + λ)(Fd)(Fd)ᵀ + μ|d|² FFᵀ).
inline Eigen::Matrix3d stvk_corner_hessian(const StvkState& s, const Eigen::Vector2d& d, double mu, double lambda,
                                           double area) {
    const Vec3d fd = s.F * d;
    const Eigen::Matrix3d h = d.dot(s.S * d) * Eigen::Matrix3d::Identity() + (mu + lambda) * fd * fd.transpose() +
                              (mu * d.squaredNorm()) * (s.F * s.F.transpose());
    return (area * kThickness) * h;
}

/// δ = θ − θ₀ of a hinge wrapped to (−π, π] by whole turns: the δ that bend_element wraps through
/// atan2(sin δ, cos δ), equal to rounding, without its three extra transcendental calls.
inline double bend_delta(const Vec3d& x0, const Vec3d& x1, const Vec3d& x2, const Vec3d& x3, double rest_angle) {
    constexpr double pi = 3.14159265358979323846;
    double d = dihedral<double>(x0, x1, x2, x3) - rest_angle;
    if (d > pi) d -= 2.0 * pi;
    else if (d <= -pi) d += 2.0 * pi;
    return d;
}

/// The vectors d_c (2×3, one column per corner) with F = x0 d0ᵀ + x1 d1ᵀ + x2 d2ᵀ.
inline Eigen::Matrix<double, 2, 3> corner_vectors(const Eigen::Matrix2d& dmi) {
    Eigen::Matrix<double, 2, 3> d;
    d.col(1) = dmi.row(0).transpose();
    d.col(2) = dmi.row(1).transpose();
    d.col(0) = -d.col(1) - d.col(2);
    return d;
}

/// The 3×3 Hessian of vertex i's own terms at x_i: inertia m/dt², the body collision penalty (its
/// contact at t+1 in `next`, may be null) and the smoothed friction (its contact at t in `now`,
/// used when `friction_on`).
inline Eigen::Matrix3d vertex_hessian(Index i, double mass, double dt, const Vec3d& xi, const Vec3d& xt,
                                      const VertexContacts* next, const VertexContacts* now, bool friction_on,
                                      const EnergyConfig& config) {
    const auto at = [i](const MatX3& m) -> Vec3d { return m.row(i).transpose().cast<double>(); };
    Eigen::Matrix3d h = (mass / (dt * dt)) * Eigen::Matrix3d::Identity();
    if (next != nullptr && next->active[static_cast<size_t>(i)]) {
        const Vec3d n = at(next->normal);
        const double depth = std::max(config.collision_epsilon - (xi - at(next->point)).dot(n), 0.0);
        h += 6.0 * config.collision_weight * depth * n * n.transpose();
    }
    if (friction_on && now->active[static_cast<size_t>(i)]) {
        const Vec3d n = at(now->normal);
        if ((xt - at(now->point)).dot(n) < config.friction_radius) {
            const Vec3d slip = xi - (xt + at(now->body_motion));
            const Eigen::Matrix3d P = Eigen::Matrix3d::Identity() - n * n.transpose();
            const Vec3d tangential = P * slip;
            const double s = config.slip_smoothing;
            const double smooth = std::sqrt(tangential.squaredNorm() + s * s);
            h += config.friction * kGravity * mass *
                 (P / smooth - tangential * tangential.transpose() / (smooth * smooth * smooth));
        }
    }
    return h;
}

/// The exact bending Hessian of one hinge (12×12): with E = ½ k w s δ², ∇²E = k w (s(∇θ∇θᵀ + δ∇²θ)
/// + δ(∇θ∇sᵀ + ∇s∇θᵀ) + ½δ²∇²s), ∇²θ and ∇²s by forward-mode AD of their closed-form gradients
/// (symmetrised). The hinge's faces must have area (hinge_has_area).
inline Eigen::Matrix<double, 12, 12> bend_hessian(const std::array<Vec3d, 4>& p, double rest_angle, double kw,
                                                  const HingeFade& fade) {
    using Ad = Eigen::AutoDiffScalar<Eigen::Matrix<double, 12, 1>>;
    std::array<V3<Ad>, 4> q;
    for (int c = 0; c < 4; ++c) {
        for (int k = 0; k < 3; ++k) q[static_cast<size_t>(c)][k] = Ad(p[static_cast<size_t>(c)][k], 12, 3 * c + k);
    }
    const auto values = [](const Eigen::Matrix<Ad, 12, 1>& g, Eigen::Matrix<double, 12, 1>& v,
                           Eigen::Matrix<double, 12, 12>& J) {
        for (int i = 0; i < 12; ++i) {
            v[i] = g[i].value();
            J.row(i) = g[i].derivatives().transpose();
        }
    };
    Eigen::Matrix<double, 12, 1> gv;
    Eigen::Matrix<double, 12, 12> J;
    values(dihedral_gradient<Ad>(q[0], q[1], q[2], q[3]), gv, J);
    const double d = bend_delta(p[0], p[1], p[2], p[3], rest_angle);
    bool whole = false;
    const double s = hinge_fade_value(p[0], p[1], p[2], p[3], fade, whole);
    if (whole) return kw * (gv * gv.transpose() + d * 0.5 * (J + J.transpose()));
    Eigen::Matrix<double, 12, 1> sv;
    Eigen::Matrix<double, 12, 12> S;
    values(hinge_fade_gradient<Ad>(q[0], q[1], q[2], q[3], fade), sv, S);
    return kw * (s * (gv * gv.transpose() + d * 0.5 * (J + J.transpose())) + d * (gv * sv.transpose() + sv * gv.transpose()) +
                 (0.25 * d * d) * (S + S.transpose()));
}

}  // namespace pb4u::detail
