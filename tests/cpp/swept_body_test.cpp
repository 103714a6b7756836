#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <random>

#include "fixtures.hpp"
#include "pb4u/body_query.hpp"
#include "pb4u/error.hpp"
#include "pb4u/swept_body.hpp"

using namespace pb4u;

namespace {

const Vec3d kA(0, 0, 0), kB(1, 0, 0), kC(0, 0, -1);   // normal (b − a) × (c − a) = +y

/// The first time a point's path crosses the plane of a still triangle from above, by dense sampling.
double sampled_entry(const Vec3d& p0, const Vec3d& p1) {
    double last = p0.y();
    for (int k = 1; k <= 100000; ++k) {
        const double t = k / 100000.0, y = p0.y() + t * (p1.y() - p0.y());
        if (last > 0 && y <= 0) return t;
        last = y;
    }
    return -1;
}

}  // namespace

TEST_CASE("a point falling through a still triangle enters it at the plane", "[contact][ccd]") {
    const Vec3d p0(0.2, 0.5, -0.2), p1(0.3, -0.5, -0.3);
    const SweptHit hit = point_triangle_entry(p0, p1, kA, kB, kC, kA, kB, kC);
    REQUIRE(hit.found());
    CHECK(hit.time == Approx(0.5).margin(2e-5));   // within the 10 µm shell above the plane
    CHECK(hit.time == Approx(sampled_entry(p0, p1)).margin(1e-5));
    const Vec3d at = hit.barycentric[0] * kA + hit.barycentric[1] * kB + hit.barycentric[2] * kC;
    CHECK((at - (p0 + hit.time * (p1 - p0))).norm() < 2e-5);
}

TEST_CASE("paths that leave, miss or pass beside a triangle do not enter it", "[contact][ccd]") {
    // from below going up: an exit, not an entry
    CHECK_FALSE(point_triangle_entry(Vec3d(0.2, -0.5, -0.2), Vec3d(0.2, 0.5, -0.2), kA, kB, kC, kA, kB, kC).found());
    // beside the triangle
    CHECK_FALSE(point_triangle_entry(Vec3d(2.0, 0.5, 0.5), Vec3d(2.0, -0.5, 0.5), kA, kB, kC, kA, kB, kC).found());
    // stays above
    CHECK_FALSE(point_triangle_entry(Vec3d(0.2, 0.5, -0.2), Vec3d(0.2, 0.1, -0.2), kA, kB, kC, kA, kB, kC).found());
}

TEST_CASE("a still point is entered by a triangle rising through it", "[contact][ccd]") {
    const Vec3d lift(0, 1, 0), p(0.25, 0.4, -0.25);
    const SweptHit hit = point_triangle_entry(p, p, kA, kB, kC, kA + lift, kB + lift, kC + lift);
    REQUIRE(hit.found());
    CHECK(hit.time == Approx(0.4).margin(2e-5));
}

TEST_CASE("a rotating triangle's entry time is a root of the cubic", "[contact][ccd]") {
    // the triangle tilts about the x axis while the point falls; check against sampling the
    // signed volume along the step
    std::mt19937 rng(3);
    std::uniform_real_distribution<double> u(-1.0, 1.0);
    int hits = 0;
    for (int trial = 0; trial < 300; ++trial) {
        const Vec3d a1(u(rng) * 0.2, u(rng) * 0.3, u(rng) * 0.2);
        const Vec3d b1 = kB + Vec3d(u(rng), u(rng), u(rng)) * 0.3, c1 = kC + Vec3d(u(rng), u(rng), u(rng)) * 0.3;
        const Vec3d p0(0.3 + 0.1 * u(rng), 0.6, -0.3 + 0.1 * u(rng)), p1(0.3 + 0.1 * u(rng), -0.6, -0.3 + 0.1 * u(rng));
        const SweptHit hit = point_triangle_entry(p0, p1, kA, kB, kC, a1, b1, c1);
        auto volume = [&](double t) {
            const Vec3d a = kA + t * (a1 - kA), b = kB + t * (b1 - kB), c = kC + t * (c1 - kC), p = p0 + t * (p1 - p0);
            return (p - a).dot((b - a).cross(c - a));
        };
        double first = -1, last = volume(0);
        for (int k = 1; k <= 20000 && first < 0; ++k) {
            const double v = volume(k / 20000.0);
            if (last > 0 && v <= 0) first = k / 20000.0;
            last = v;
        }
        if (!hit.found()) continue;
        ++hits;
        CHECK(std::abs(volume(hit.time)) < 1e-4);   // on the plane, or the 10 µm shell above it
        CHECK(first >= 0);
        CHECK(hit.time >= first - 1e-4);   // the plane may be crossed outside the triangle first
        CHECK(hit.barycentric.minCoeff() >= 0.0);
    }
    CHECK(hits > 100);
}

TEST_CASE("the step filter keeps vertices thrown at a sphere outside it", "[contact][ccd]") {
    MatX3 sv;
    MatX3i sf;
    test::sphere(0.1, 16, 24, sv, sf);
    SweptBody swept(sf, static_cast<Index>(sv.rows()));
    swept.set_motion(sv, sv);
    std::mt19937 rng(11);
    std::normal_distribution<double> g(0.0, 1.0);
    const int n = 400;
    MatX3d x0(n, 3), x1(n, 3);
    for (int i = 0; i < n; ++i) {
        Vec3d dir(g(rng), g(rng), g(rng));
        dir.normalize();
        x0.row(i) = (0.15 * dir).transpose();                  // 5 cm outside
        x1.row(i) = (-0.15 * dir + 0.02 * Vec3d(g(rng), g(rng), g(rng))).transpose();   // straight through
    }
    MatX3d before = x1;
    const StepFilterReport r = swept.filter(x0, x1, 1e-3);
    CHECK(r.corrected == n);
    CHECK(r.unresolved == 0);
    BodyQuery query(sv, sf);
    for (int i = 0; i < n; ++i) {
        const SurfacePoint p = query.closest(x1.row(i).cast<Scalar>());
        CHECK(p.distance > 0.0f);
        CHECK(p.distance < 0.1f);   // on the surface, or slid on along it
        CHECK_FALSE(swept.first_entry(x0.row(i).transpose(), x1.row(i).transpose()).found());
    }
    CHECK(r.largest_correction > 0.1);
    // a vertex marked fixed is left as it was
    std::vector<std::uint8_t> fixed(n, 0);
    fixed[0] = 1;
    MatX3d again = before;
    swept.filter(x0, again, 1e-3, 4, fixed);
    CHECK(again.row(0) == before.row(0));
    CHECK(again.row(1) == x1.row(1));
}

TEST_CASE("the step filter catches a body that sweeps through still vertices", "[contact][ccd]") {
    MatX3 from, to;
    MatX3i f;
    test::sphere(0.1, 12, 16, from, f);
    to = from;
    to.col(0).array() += 0.5f;   // 0.5 m in one step: 15 m/s at 30 fps
    SweptBody swept(f, static_cast<Index>(from.rows()));
    swept.set_motion(from, to);
    MatX3d x0(3, 3);
    x0 << 0.25, 0.0, 0.0,    // in the sphere's way
        0.25, 0.3, 0.0,      // above it
        -0.3, 0.0, 0.0;      // behind it
    MatX3d x1 = x0;
    const StepFilterReport r = swept.filter(x0, x1, 1e-3);
    CHECK(r.corrected == 1);
    BodyQuery end(to, f);
    CHECK(end.closest(x1.row(0).cast<Scalar>()).distance > 0.0f);
    CHECK(x1(0, 0) > 0.55);   // carried along on the sphere's front
    CHECK(x1.row(1) == x0.row(1));
    CHECK(x1.row(2) == x0.row(2));
    // a second motion replaces the first: the body now moves away, then back through the vertex
    swept.set_motion(to, from);
    MatX3d y0(1, 3), y1(1, 3);
    y0 << 0.7, 0.0, 0.0;   // ahead of the sphere at `to`, so it is swept over only on the way back
    y1 = y0;
    CHECK(swept.filter(y0, y1, 1e-3).corrected == 0);
    y0 << 0.35, 0.0, 0.0;   // in the returning sphere's way
    y1 = y0;
    CHECK(swept.filter(y0, y1, 1e-3).corrected == 1);
    CHECK(y1(0, 0) < 0.0);
    // a point query without motion set is an error, not a crash
    SweptBody fresh(f, static_cast<Index>(from.rows()));
    CHECK_THROWS_AS(fresh.first_entry(Vec3d::Zero(), Vec3d::Ones()), Error);
    CHECK_THROWS_AS(swept.set_motion(from.topRows(3), to), Error);
}

namespace {

/// A still ridge along z: two planes of slope 0.2 meeting at y = 0 over x = 0, facing up (+y).
void ridge(MatX3& v, MatX3i& f) {
    v.resize(6, 3);
    v << -1.0f, -0.2f, -1.0f, -1.0f, -0.2f, 1.0f, 0.0f, 0.0f, -1.0f, 0.0f, 0.0f, 1.0f, 1.0f, -0.2f, -1.0f, 1.0f, -0.2f, 1.0f;
    f.resize(4, 3);
    f << 0, 1, 2, 2, 1, 3, 2, 3, 4, 4, 3, 5;
    for (Index k = 0; k < f.rows(); ++k) {   // wind every triangle to face up
        const Vec3d a = v.row(f(k, 0)).cast<double>().transpose(), b = v.row(f(k, 1)).cast<double>().transpose(),
                    c = v.row(f(k, 2)).cast<double>().transpose();
        if ((b - a).cross(c - a).y() < 0) std::swap(f(k, 1), f(k, 2));
    }
}

}  // namespace

TEST_CASE("the step filter lets a vertex slide over a bump and still stops one that cuts through it", "[contact][ccd]") {
    MatX3 v;
    MatX3i f;
    ridge(v, f);
    SweptBody swept(f, static_cast<Index>(v.rows()));
    swept.set_motion(v, v);
    // 0.5 mm above the surface, 5 mm either side of the ridge: the straight path runs 0.5 mm
    // under the ridge, a chord across the bump the vertex slid over
    const Vec3d a0(-0.005, -0.001 + 5e-4, 0.0), a1(0.005, -0.001 + 5e-4, 0.0);
    const SweptHit in = swept.first_entry(a0, a1), out = swept.last_exit(a0, a1);
    REQUIRE(in.found());
    REQUIRE(out.found());
    CHECK(in.time == Approx(0.25).margin(1e-2));   // under the left plane at x = −2.5 mm (less its 10 µm shell)
    CHECK(out.time == Approx(0.75).margin(1e-2));  // out through the right one at x = +2.5 mm
    CHECK(swept.graze_depth(a0, a1, in) == Approx(5e-4 / std::sqrt(1.04)).margin(1e-6));
    // the same at 6 cm below the ridge: a path through the body
    const Vec3d b0(-0.3, -0.06 + 5e-4, 0.0), b1(0.3, -0.06 + 5e-4, 0.0);
    CHECK(swept.graze_depth(b0, b1, swept.first_entry(b0, b1)) > 0.05);
    // a shallow path that ends inside does not come out
    const Vec3d c0(-0.005, -0.001 + 5e-4, 0.0), c1(-0.004, -0.0008 - 5e-4, 0.0);
    CHECK(swept.graze_depth(c0, c1, swept.first_entry(c0, c1)) == std::numeric_limits<double>::infinity());

    MatX3d x0(3, 3), x1(3, 3);
    x0.row(0) = a0.transpose();
    x1.row(0) = a1.transpose();
    x0.row(1) = b0.transpose();
    x1.row(1) = b1.transpose();
    x0.row(2) = c0.transpose();
    x1.row(2) = c1.transpose();
    MatX3d kept = x1;
    const StepFilterReport r = swept.filter(x0, kept, 1e-3, 4, {}, 2e-3);
    CHECK(r.corrected == 2);
    CHECK(kept.row(0) == x1.row(0));   // slid over the ridge: left as it is
    CHECK(kept.row(1) != x1.row(1));
    CHECK(kept.row(2) != x1.row(2));
    for (int i = 1; i < 3; ++i) CHECK_FALSE(swept.first_entry(x0.row(i).transpose(), kept.row(i).transpose()).found());
    // graze 0 (the default): every entry is corrected, the slide too
    MatX3d strict = x1;
    CHECK(swept.filter(x0, strict, 1e-3).corrected == 3);
    CHECK(strict.row(0) != x1.row(0));
    CHECK_THROWS_AS(swept.filter(x0, strict, 1e-3, 4, {}, -1.0), Error);
}
