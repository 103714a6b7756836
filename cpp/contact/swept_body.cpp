#include "pb4u/swept_body.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include <embree3/rtcore.h>

#include "../core/parallel.hpp"
#include "pb4u/error.hpp"

namespace pb4u {

namespace {

/// f(t) = c[0] + c[1] t + c[2] t² + c[3] t³.
double cubic_at(const double c[4], double t) { return c[0] + t * (c[1] + t * (c[2] + t * c[3])); }

/// The first t in [0, 1] where the cubic falls from above zero to zero or below (an entry), or -1.
double first_falling_root(const double c[4]) {
    // split [0, 1] at the critical points (roots of c1 + 2 c2 t + 3 c3 t²): f is monotone between
    double cuts[4] = {0.0, 1.0, 1.0, 1.0};
    int n = 1;
    const double qa = 3.0 * c[3], qb = 2.0 * c[2], qc = c[1];
    auto keep = [&](double t) {
        if (t > 0.0 && t < 1.0) cuts[n++] = t;
    };
    if (qa != 0.0) {
        const double disc = qb * qb - 4.0 * qa * qc;
        if (disc >= 0.0) {
            const double s = std::sqrt(disc);
            const double q = -0.5 * (qb + (qb >= 0 ? s : -s));   // stable roots
            if (q != 0.0) {
                keep(q / qa);
                keep(qc / q);
            } else {
                keep(0.0);
            }
        }
    } else if (qb != 0.0) {
        keep(-qc / qb);
    }
    if (n == 3 && cuts[2] < cuts[1]) std::swap(cuts[1], cuts[2]);   // at most two critical points, in order
    cuts[n++] = 1.0;
    for (int k = 0; k + 1 < n; ++k) {
        double lo = cuts[k], hi = cuts[k + 1];
        if (!(hi > lo) && k > 0) continue;
        const double flo = cubic_at(c, lo), fhi = cubic_at(c, hi);
        if (!(flo > 0.0 && fhi <= 0.0)) continue;
        for (int it = 0; it < 60 && hi - lo > 1e-12; ++it) {
            const double mid = 0.5 * (lo + hi);
            if (cubic_at(c, mid) > 0.0) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        return hi;
    }
    return -1.0;
}

/// Barycentric coordinates of p's projection onto the plane of (a, b, c); false for a degenerate triangle.
bool barycentric_of(const Vec3d& p, const Vec3d& a, const Vec3d& b, const Vec3d& c, Vec3d& out) {
    const Vec3d u = b - a, w = c - a, r = p - a;
    const double uu = u.dot(u), uw = u.dot(w), ww = w.dot(w), ru = r.dot(u), rw = r.dot(w);
    const double det = uu * ww - uw * uw;
    if (!(det > 1e-30 * uu * ww) || !(det > 0.0)) return false;
    const double s = (ww * ru - uw * rw) / det, t = (uu * rw - uw * ru) / det;
    out = Vec3d(1.0 - s - t, s, t);
    return true;
}

}  // namespace

SweptHit point_triangle_entry(const Vec3d& p0, const Vec3d& p1, const Vec3d& a0, const Vec3d& b0, const Vec3d& c0,
                              const Vec3d& a1, const Vec3d& b1, const Vec3d& c1) {
    // f(t) = e(t)·(u(t) × w(t)) with e = p − a, u = b − a, w = c − a, each linear in t
    const Vec3d e0 = p0 - a0, de = (p1 - a1) - e0;
    const Vec3d u0 = b0 - a0, du = (b1 - a1) - u0;
    const Vec3d w0 = c0 - a0, dw = (c1 - a1) - w0;
    const Vec3d n0 = u0.cross(w0), n1 = u0.cross(dw) + du.cross(w0), n2 = du.cross(dw);
    double coeff[4] = {e0.dot(n0), e0.dot(n1) + de.dot(n0), e0.dot(n2) + de.dot(n1), de.dot(n2)};
    SweptHit hit;
    // a path that ends within kShell of the plane enters too, so that a vertex put next to the
    // surface is not left inside it by the rounding of its coordinates to float; one that starts
    // within the shell enters where it crosses the plane itself
    constexpr double kShell = 1e-5;   // m
    const double shell = kShell * n0.norm();
    constexpr double kTolerance = 1e-9;   // a path through an edge is found by both of its triangles
    Vec3d bary;
    auto inside_at = [&](double r) {
        if (r < 0.0) return false;
        const Vec3d p = p0 + r * (p1 - p0), a = a0 + r * (a1 - a0), b = b0 + r * (b1 - b0), c = c0 + r * (c1 - c0);
        return barycentric_of(p, a, b, c, bary) && bary.minCoeff() >= -kTolerance;
    };
    double t = -1.0;
    if (coeff[0] > shell) {
        coeff[0] -= shell;
        t = first_falling_root(coeff);
        coeff[0] += shell;
        if (!inside_at(t)) t = -1.0;
    }
    if (t < 0.0) {   // the plane itself, only where the shell gave no entry
        t = first_falling_root(coeff);
        if (!inside_at(t)) return hit;
    }
    hit.time = t;
    hit.barycentric = bary.cwiseMax(0.0) / bary.cwiseMax(0.0).sum();
    hit.face = 0;   // the caller names the face
    return hit;
}

struct SweptBody::Impl {
    RTCDevice device = nullptr;
    RTCScene scene = nullptr;
    RTCGeometry geometry = nullptr;   ///< held by the scene
    MatX3i faces;
    MatX3 from, to;
    bool committed = false;
    std::vector<std::uint8_t> outcome;   ///< per vertex of a filter pass: 0 untouched, 1 corrected, 2 still entering
    std::vector<double> moved;           ///< per vertex: how far the filter moved it

    ~Impl() {
        if (scene) rtcReleaseScene(scene);
        if (device) rtcReleaseDevice(device);
    }

    Vec3d at(const MatX3& pose, Index face, int corner) const {
        return pose.row(faces(face, corner)).transpose().cast<double>();
    }
};

namespace {

void swept_bounds(const RTCBoundsFunctionArguments* args) {
    const auto* body = static_cast<const SweptBody::Impl*>(args->geometryUserPtr);
    const Index f = static_cast<Index>(args->primID);
    Eigen::Vector3f lo = Eigen::Vector3f::Constant(std::numeric_limits<float>::infinity()), hi = -lo;
    for (const MatX3* pose : {&body->from, &body->to}) {
        for (int c = 0; c < 3; ++c) {
            const Eigen::Vector3f v = pose->row(body->faces(f, c)).transpose();
            lo = lo.cwiseMin(v);
            hi = hi.cwiseMax(v);
        }
    }
    // float rounding of the query sphere and the boxes: a micrometre of slack
    constexpr float kPad = 1e-6f;
    RTCBounds* b = args->bounds_o;
    b->lower_x = lo.x() - kPad;
    b->lower_y = lo.y() - kPad;
    b->lower_z = lo.z() - kPad;
    b->upper_x = hi.x() + kPad;
    b->upper_y = hi.y() + kPad;
    b->upper_z = hi.z() + kPad;
}

/// One path's query, handed to Embree's callback: the earliest entry so far.
struct PathQuery {
    const SweptBody::Impl* body;
    Vec3d p0, p1;
    SweptHit best;
    bool reversed = false;   ///< the path and the body's motion run backwards (an exit, found as an entry)
    bool latest = false;     ///< keep the latest crossing instead of the earliest
};

bool visit_swept_triangle(RTCPointQueryFunctionArguments* args) {
    auto* q = static_cast<PathQuery*>(args->userPtr);
    const SweptBody::Impl& b = *q->body;
    const Index f = static_cast<Index>(args->primID);
    const MatX3& from = q->reversed ? b.to : b.from;
    const MatX3& to = q->reversed ? b.from : b.to;
    SweptHit hit = point_triangle_entry(q->p0, q->p1, b.at(from, f, 0), b.at(from, f, 1), b.at(from, f, 2),
                                        b.at(to, f, 0), b.at(to, f, 1), b.at(to, f, 2));
    const bool better = q->latest ? hit.time > q->best.time : hit.time < q->best.time;
    if (hit.found() && (!q->best.found() || better || (hit.time == q->best.time && f < q->best.face))) {
        hit.face = f;
        q->best = hit;
    }
    return false;   // the query sphere stays as it is: every candidate is visited
}

/// The (unit) normal of a triangle at the step's end, zero for a degenerate one.
Vec3d end_normal(const SweptBody::Impl& b, Index f) {
    const Vec3d a = b.at(b.to, f, 0), n = (b.at(b.to, f, 1) - a).cross(b.at(b.to, f, 2) - a);
    const double len = n.norm();
    return len > 0.0 ? Vec3d(n / len) : Vec3d::Zero();
}

}  // namespace

SweptBody::SweptBody(ConstRef<MatX3i> faces, Index num_vertices) : impl_(std::make_unique<Impl>()) {
    PB4U_CHECK(num_vertices > 0 && faces.rows() > 0, "A swept body needs vertices and triangles.");
    PB4U_CHECK(faces.minCoeff() >= 0 && faces.maxCoeff() < num_vertices, "A body triangle names a vertex the body does not have.");
    Impl& s = *impl_;
    s.faces = faces;
    s.from = MatX3::Zero(num_vertices, 3);
    s.to = s.from;
    s.device = rtcNewDevice("threads=1");
    PB4U_CHECK(s.device != nullptr, "Embree could not start (rtcNewDevice failed).");
    s.scene = rtcNewScene(s.device);
    rtcSetSceneFlags(s.scene, RTC_SCENE_FLAG_DYNAMIC);
    rtcSetSceneBuildQuality(s.scene, RTC_BUILD_QUALITY_LOW);
    RTCGeometry g = rtcNewGeometry(s.device, RTC_GEOMETRY_TYPE_USER);
    s.geometry = g;
    rtcSetGeometryUserPrimitiveCount(g, static_cast<unsigned>(faces.rows()));
    rtcSetGeometryUserData(g, &s);
    rtcSetGeometryBoundsFunction(g, swept_bounds, nullptr);
    rtcCommitGeometry(g);
    rtcAttachGeometry(s.scene, g);
    rtcReleaseGeometry(g);   // the scene holds it
}

SweptBody::~SweptBody() = default;
SweptBody::SweptBody(SweptBody&&) noexcept = default;
SweptBody& SweptBody::operator=(SweptBody&&) noexcept = default;

Index SweptBody::num_faces() const { return static_cast<Index>(impl_->faces.rows()); }

void SweptBody::set_motion(ConstRef<MatX3> from, ConstRef<MatX3> to) {
    Impl& s = *impl_;
    PB4U_CHECK(from.rows() == s.from.rows() && to.rows() == s.from.rows(), "The swept body has ", s.from.rows(),
               " vertices; its poses have ", from.rows(), " and ", to.rows(), ".");
    PB4U_CHECK(from.allFinite() && to.allFinite(), "The body has a non-finite vertex position.");
    if (s.committed && from == s.from && to == s.to) return;   // a still body: the BVH stands
    s.from = from;
    s.to = to;
    rtcCommitGeometry(s.geometry);   // marks the geometry modified: without it the scene keeps its old BVH
    rtcCommitScene(s.scene);         // calls swept_bounds for every triangle and rebuilds the BVH
    s.committed = true;
}

namespace {

/// The earliest (latest: the latest) entry of the path p0 → p1; reversed: of the path p1 → p0 with
/// the body's motion run backwards, whose entries are the forward path's exits, with the time
/// turned forward (the earliest reversed entry is the forward path's last exit).
SweptHit path_query(const SweptBody::Impl& body, const Vec3d& p0, const Vec3d& p1, bool reversed, bool latest) {
    PathQuery q{&body, reversed ? p1 : p0, reversed ? p0 : p1, SweptHit{}, reversed, latest};
    const Vec3d mid = 0.5 * (p0 + p1);
    RTCPointQuery query;
    query.x = static_cast<float>(mid.x());
    query.y = static_cast<float>(mid.y());
    query.z = static_cast<float>(mid.z());
    query.time = 0.f;
    query.radius = static_cast<float>(0.5 * (p1 - p0).norm()) * 1.0001f + 1e-6f;
    RTCPointQueryContext context;
    rtcInitPointQueryContext(&context);
    rtcPointQuery(body.scene, &query, &context, visit_swept_triangle, &q);
    if (reversed && q.best.found()) q.best.time = 1.0 - q.best.time;
    return q.best;
}

/// How far p lies behind the plane of body triangle f at time t of the step (m; negative in front).
double depth_behind(const SweptBody::Impl& b, Index f, double t, const Vec3d& p) {
    auto corner = [&](int c) { return Vec3d((1.0 - t) * b.at(b.from, f, c) + t * b.at(b.to, f, c)); };
    const Vec3d a = corner(0), n = (corner(1) - a).cross(corner(2) - a);
    const double len = n.norm();
    return len > 0.0 ? n.dot(a - p) / len : 0.0;
}

}  // namespace

SweptHit SweptBody::first_entry(const Vec3d& p0, const Vec3d& p1) const {
    PB4U_CHECK(impl_->committed, "The swept body has no motion yet: call set_motion first.");
    return path_query(*impl_, p0, p1, false, false);
}

SweptHit SweptBody::last_exit(const Vec3d& p0, const Vec3d& p1) const {
    PB4U_CHECK(impl_->committed, "The swept body has no motion yet: call set_motion first.");
    return path_query(*impl_, p0, p1, true, false);
}

double SweptBody::graze_depth(const Vec3d& p0, const Vec3d& p1, const SweptHit& entry) const {
    constexpr double kInf = std::numeric_limits<double>::infinity();
    const SweptHit exit = last_exit(p0, p1);
    if (!entry.found() || !exit.found() || !(exit.time > entry.time)) return kInf;
    // one stretch inside only: its only entry and its only exit (a crossing through an edge is
    // found by both triangles, at the same time to rounding)
    constexpr double kSame = 1e-9;
    const SweptHit last_entry = path_query(*impl_, p0, p1, false, true);
    const SweptHit first_exit = path_query(*impl_, p0, p1, true, true);
    if (last_entry.time - entry.time > kSame || exit.time - first_exit.time > kSame) return kInf;
    // and it ends clear of the surface it came out of, not on it where rounding puts it inside
    constexpr double kClearance = 1e-4;   // m
    if (depth_behind(*impl_, exit.face, 1.0, p1) > -kClearance) return kInf;
    const double t = 0.5 * (entry.time + exit.time);
    const Vec3d p = p0 + t * (p1 - p0);
    return std::min(depth_behind(*impl_, entry.face, t, p), depth_behind(*impl_, exit.face, t, p));
}

StepFilterReport SweptBody::filter(const MatX3d& x0, MatX3d& x1, double margin, int passes,
                                   const std::vector<std::uint8_t>& fixed, double graze) {
    PB4U_CHECK(x0.rows() == x1.rows(), "The step filter needs the same vertices at both ends of the step (",
               x0.rows(), " and ", x1.rows(), " rows).");
    PB4U_CHECK(fixed.empty() || static_cast<Index>(fixed.size()) == x0.rows(),
               "The step filter's mask of fixed vertices must have one entry per vertex.");
    PB4U_CHECK(margin >= 0 && std::isfinite(margin) && passes >= 1, "The step filter needs a margin ≥ 0 and at least one pass.");
    PB4U_CHECK(graze >= 0 && std::isfinite(graze), "The step filter's graze depth must be finite and not negative.");
    Impl& s = *impl_;
    const Index n = static_cast<Index>(x0.rows());
    std::vector<std::uint8_t>& outcome = s.outcome;
    std::vector<double>& moved = s.moved;
    outcome.assign(static_cast<size_t>(n), 0);
    moved.assign(static_cast<size_t>(n), 0.0);
    detail::parallel_for_dynamic(n, 256, [&](Index i, int) {
        if (!fixed.empty() && fixed[static_cast<size_t>(i)]) return;
        const Vec3d p0 = x0.row(i).transpose(), start = x1.row(i).transpose();
        Vec3d p1 = start;
        for (int pass = 0; pass <= passes; ++pass) {
            const SweptHit hit = first_entry(p0, p1);
            // a path that leaves the body again after cutting at most `graze` deep into it is a
            // chord across a convex bump the vertex slid over, not a pass through the body
            if (!hit.found() || (graze > 0.0 && graze_depth(p0, p1, hit) <= graze)) {
                outcome[static_cast<size_t>(i)] = pass == 0 ? 0 : 1;
                x1.row(i) = p1.transpose();
                moved[static_cast<size_t>(i)] = (p1 - start).norm();
                return;
            }
            if (pass == passes) break;
            const Index f = hit.face;
            const Vec3d& w = hit.barycentric;
            auto contact = [&](const MatX3& pose) {
                return Vec3d(w[0] * s.at(pose, f, 0) + w[1] * s.at(pose, f, 1) + w[2] * s.at(pose, f, 2));
            };
            const Vec3d on_end = contact(s.to), normal = end_normal(s, f);
            const double t = hit.time;
            const Vec3d on_hit = (1.0 - t) * contact(s.from) + t * on_end;
            // after the contact the vertex slides on: the part of its remaining motion relative to
            // the surface that is tangential to it (frictionless); the last correction sticks it to
            // the contact point instead, which the body carries to the step's end
            Vec3d slide = Vec3d::Zero();
            if (pass + 1 < passes) {
                const Vec3d rest = (p1 - (p0 + t * (p1 - p0))) - (on_end - on_hit);
                slide = rest - rest.dot(normal) * normal;
            }
            p1 = on_end + slide + margin * normal;
        }
        outcome[static_cast<size_t>(i)] = 2;
        x1.row(i) = p1.transpose();
        moved[static_cast<size_t>(i)] = (p1 - start).norm();
    });
    StepFilterReport r;
    for (Index i = 0; i < n; ++i) {
        if (outcome[static_cast<size_t>(i)] == 0) continue;
        ++r.corrected;
        if (outcome[static_cast<size_t>(i)] == 2) ++r.unresolved;
        r.largest_correction = std::max(r.largest_correction, moved[static_cast<size_t>(i)]);
    }
    return r;
}

}  // namespace pb4u
