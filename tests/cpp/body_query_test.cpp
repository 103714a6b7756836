#include <catch2/catch.hpp>

#include <numeric>
#include <random>

#include "fixtures.hpp"
#include "pb4u/body_query.hpp"
#include "pb4u/error.hpp"
#include "pb4u/topology.hpp"

using namespace pb4u;

namespace {

/// Distance from p to the mesh by visiting every triangle.
double brute_force_distance(const MatX3& v, const MatX3i& f, const Vec3d& p) {
    double best = std::numeric_limits<double>::infinity();
    for (Eigen::Index t = 0; t < f.rows(); ++t) {
        Vec3d bary;
        const Vec3d a = v.row(f(t, 0)).transpose().cast<double>(), b = v.row(f(t, 1)).transpose().cast<double>(),
                    c = v.row(f(t, 2)).transpose().cast<double>();
        closest_point_on_triangle(p, a, b, c, bary);
        best = std::min(best, (p - (bary[0] * a + bary[1] * b + bary[2] * c)).norm());
    }
    return best;
}

/// A sphere of radius 0.3 m about the origin, as a body.
BodyQuery sphere_body() {
    MatX3 v;
    MatX3i f;
    test::sphere(0.3, 24, 48, v, f);
    return BodyQuery(v, f);
}

}  // namespace

TEST_CASE("closest point on a triangle matches dense sampling", "[contact][triangle]") {
    std::mt19937 rng(7);
    std::uniform_real_distribution<double> u(-1.0, 1.0);
    const Vec3d a(0, 0, 0), b(1, 0, 0), c(0.3, 0.8, 0);
    for (int trial = 0; trial < 200; ++trial) {
        const Vec3d p(u(rng) * 2, u(rng) * 2, u(rng));
        Vec3d bary;
        closest_point_on_triangle(p, a, b, c, bary);
        CHECK(bary.sum() == Approx(1.0));
        CHECK(bary.minCoeff() >= -1e-12);
        const double d = (p - (bary[0] * a + bary[1] * b + bary[2] * c)).norm();
        double sampled = std::numeric_limits<double>::infinity();
        const int n = 200;
        for (int i = 0; i <= n; ++i)
            for (int j = 0; i + j <= n; ++j) {
                const double s = double(i) / n, t = double(j) / n;
                sampled = std::min(sampled, (p - ((1 - s - t) * a + s * b + t * c)).norm());
            }
        CHECK(d <= sampled + 1e-12);
        CHECK(d >= sampled - 5e-3);
    }
    Vec3d bary;
    CHECK(closest_point_on_triangle(Vec3d(0.3, 0.2, 1), a, b, c, bary) == TriangleRegion::Face);
    CHECK(closest_point_on_triangle(Vec3d(-1, -1, 0), a, b, c, bary) == TriangleRegion::Vertex0);
    CHECK(closest_point_on_triangle(Vec3d(0.5, -1, 0), a, b, c, bary) == TriangleRegion::Edge01);
    // a degenerate (collinear) triangle still answers
    closest_point_on_triangle(Vec3d(0.5, 1, 0), a, b, Vec3d(2, 0, 0), bary);
    CHECK(bary.allFinite());
}

TEST_CASE("body queries are exact and signed", "[contact][body-query]") {
    MatX3 v;
    MatX3i f;
    test::sphere(0.3, 24, 48, v, f);
    const BodyQuery body(v, f);
    std::mt19937 rng(11);
    std::uniform_real_distribution<double> u(-0.6, 0.6);
    for (int trial = 0; trial < 300; ++trial) {
        const Vec3 p(static_cast<Scalar>(u(rng)), static_cast<Scalar>(u(rng)), static_cast<Scalar>(u(rng)));
        const SurfacePoint s = body.closest(p);
        REQUIRE(s.found());
        CHECK(std::abs(s.distance) == Approx(brute_force_distance(v, f, p.cast<double>())).margin(1e-6));
        const double analytic = p.norm() - 0.3;
        CHECK(s.distance == Approx(analytic).margin(3e-3));  // the polygonal sphere lies within 3 mm
        CHECK(s.normal.norm() == Approx(1.0));
        CHECK((s.point - (s.barycentric[0] * v.row(f(s.face, 0)) + s.barycentric[1] * v.row(f(s.face, 1)) +
                          s.barycentric[2] * v.row(f(s.face, 2))).transpose())
                  .norm() < 1e-6);
    }
    CHECK_FALSE(body.closest(Vec3(1.0f, 0, 0), 0.5f).found());
    CHECK(body.closest(Vec3(0.5f, 0, 0), 0.25f).found());
}

TEST_CASE("a hinted query still finds the nearest point", "[contact][body-query][hint]") {
    MatX3 v;
    MatX3i f;
    test::sphere(0.3, 24, 48, v, f);
    const BodyQuery body(v, f);
    std::mt19937 rng(5);
    std::uniform_real_distribution<double> u(-0.6, 0.6);
    std::uniform_int_distribution<Index> any_face(0, static_cast<Index>(f.rows()) - 1);
    MatX3 points(200, 3);
    for (Eigen::Index i = 0; i < points.rows(); ++i)
        points.row(i) << static_cast<Scalar>(u(rng)), static_cast<Scalar>(u(rng)), static_cast<Scalar>(u(rng));
    std::vector<SurfacePoint> exact;
    body.closest(points, 0.2f, exact);
    // hints: the answer itself, a random face (usually far away), none, and faces that do not exist
    for (int kind = 0; kind < 4; ++kind) {
        std::vector<SurfacePoint> hinted(exact.size());
        for (size_t i = 0; i < hinted.size(); ++i) {
            hinted[i].face = kind == 0 ? exact[i].face : kind == 1 ? any_face(rng) : kind == 2 ? -1 : Index(f.rows()) + 3;
        }
        body.closest_near(points, 0.2f, hinted);
        for (size_t i = 0; i < hinted.size(); ++i) {
            REQUIRE(hinted[i].found() == exact[i].found());
            if (!exact[i].found()) continue;
            CHECK(std::abs(hinted[i].distance) ==
                  Approx(brute_force_distance(v, f, points.row(Eigen::Index(i)).transpose().cast<double>())).margin(1e-6));
            CHECK((hinted[i].point - exact[i].point).norm() < 1e-6f);
        }
    }
    // a hint beyond the radius finds nothing when nothing is within it
    CHECK_FALSE(body.closest(Vec3(1.0f, 0, 0), 0.5f, 0).found());
    std::vector<SurfacePoint> wrong(3);
    CHECK_THROWS_AS(body.closest_near(points, 0.2f, wrong), Error);
}

TEST_CASE("an inside-out body is turned outward", "[contact][body-query][orientation]") {
    MatX3 v;
    MatX3i f;
    test::sphere(0.3, 16, 32, v, f);
    const MatX3i flipped = f(Eigen::all, std::vector<int>{0, 2, 1});
    const BodyQuery body(v, f), inside_out(v, flipped);
    CHECK_FALSE(body.inside_out());
    CHECK(inside_out.inside_out());
    for (const Vec3& p : {Vec3(0.5f, 0, 0), Vec3(0.1f, 0.1f, 0), Vec3(0, -0.29f, 0.05f)}) {
        const SurfacePoint a = body.closest(p), b = inside_out.closest(p);
        CHECK(b.distance == Approx(a.distance).margin(1e-6));
        // outward as the body's: where the nearest point lies on an edge its two faces tie, and the
        // rounding of the other winding may pick the other face (normals 1.1° apart on this sphere)
        CHECK(b.normal.dot(a.normal) > 0.999f);
    }
    // an open sheet, whichever way it winds and wherever it lies, is left as it is
    MatX3 sheet(4, 3);
    sheet << -1, -1, 0, 1, -1, 0, 1, 1, 0, -1, 1, 0;
    sheet.col(2).array() -= 2.0f;
    MatX3i two(2, 3);
    two << 0, 1, 2, 0, 2, 3;
    CHECK_FALSE(winds_inward(sheet, two));
    CHECK_FALSE(winds_inward(sheet, two(Eigen::all, std::vector<int>{0, 2, 1})));
    CHECK(BodyQuery(sheet, two).closest(Vec3(0, 0, -1.5f)).distance == Approx(0.5));
}

TEST_CASE("a moving body refits and interpolates its velocity", "[contact][body-query][update]") {
    MatX3 v;
    MatX3i f;
    test::sphere(0.3, 12, 24, v, f);
    BodyQuery body(v, f);
    MatX3 moved = v.rowwise() + Eigen::RowVector3f(0.5f, 0, 0);
    body.update(moved);
    const SurfacePoint s = body.closest(Vec3(0.5f, 0, 0));
    CHECK(s.distance < -0.29f);
    const MatX3 velocity = MatX3::Constant(v.rows(), 3, 0.0f).rowwise() + Eigen::RowVector3f(1, 2, 3);
    CHECK((body.interpolate(velocity, s) - Vec3(1, 2, 3)).norm() < 1e-5f);
    CHECK_THROWS_AS(body.update(v.topRows(5)), Error);
}

TEST_CASE("penetrating points are reported and pushed out", "[contact][push-out]") {
    const BodyQuery body = sphere_body();
    MatX3 points(4, 3);
    points << 0.29f, 0, 0, 0, 0.2f, 0, 0.4f, 0, 0, 0, 0, -0.31f;
    const PenetrationReport before = find_penetrations(body, points);
    CHECK(before.count == 2);
    CHECK(before.max_depth == Approx(0.1).margin(3e-3));
    const PenetrationReport moved = push_out(body, points, 2e-3f);
    CHECK(moved.count == 2);
    CHECK(find_penetrations(body, points).count == 0);
    for (const Index i : moved.vertices) CHECK(body.closest(points.row(i).transpose()).distance == Approx(2e-3).margin(1e-4));
    CHECK(points.row(2) == Eigen::RowVector3f(0.4f, 0, 0));  // outside points stay
}

TEST_CASE("a ring too narrow for the body slides off it instead of tearing", "[contact][push-out]") {
    const BodyQuery body = sphere_body();
    // a ring of radius 0.2 m at height 0.1 m, wholly inside the sphere (whose section there has radius 0.283 m)
    constexpr int n = 64;
    MatX3 ring(n, 3);
    MatX2i edges(n, 2);
    for (int k = 0; k < n; ++k) {
        const double a = 2.0 * M_PI * k / n;
        ring.row(k) << static_cast<Scalar>(0.2 * std::cos(a)), 0.1f, static_cast<Scalar>(0.2 * std::sin(a));
        edges.row(k) << k, (k + 1) % n;
    }
    const VecX rest = edge_lengths(ring, edges);
    MatX3 alone = ring, relaxed = ring;
    push_out(body, alone, 2e-3f);
    const VecX torn = edge_lengths(alone, edges);
    CHECK((torn.array() / rest.array()).maxCoeff() > 1.3);   // each point pushed out alone: the ring stretched by 35%
    const PushOutReport r = push_out(body, relaxed, edges, rest, 2e-3f);
    CHECK(r.count == n);
    CHECK(r.converged);
    CHECK(r.naive_stretch == Approx((torn.array() / rest.array()).maxCoeff()).epsilon(1e-4));
    CHECK(r.max_stretch <= 1.01);
    CHECK(find_penetrations(body, relaxed).count == 0);
    const VecX kept = edge_lengths(relaxed, edges);
    CHECK((kept.array() / rest.array()).maxCoeff() <= 1.011);
    // it slid up to where the sphere is narrow enough: sqrt(0.3² − 0.2²) = 0.224 m
    CHECK(relaxed.col(1).minCoeff() > 0.2f);
    CHECK(relaxed.col(1).maxCoeff() < 0.26f);
}

TEST_CASE("the relaxed push-out moves nothing when nothing is inside, and checks its inputs", "[contact][push-out]") {
    const BodyQuery body = sphere_body();
    MatX3 points(3, 3);
    points << 0.4f, 0, 0, 0.5f, 0, 0, 0.5f, 0.1f, 0;
    MatX2i edges(2, 2);
    edges << 0, 1, 1, 2;
    const VecX rest = VecX::Constant(2, 0.01f);   // shorter than the edges are: they keep their length
    const MatX3 before = points;
    const PushOutReport r = push_out(body, points, edges, rest);
    CHECK(r.count == 0);
    CHECK(r.converged);
    CHECK(r.iterations == 0);
    CHECK(points == before);
    MatX2i bad(1, 2);
    bad << 0, 3;
    CHECK_THROWS_AS(push_out(body, points, bad, VecX::Constant(1, 0.1f)), Error);
    CHECK_THROWS_AS(push_out(body, points, edges, VecX::Constant(1, 0.1f)), Error);
}
