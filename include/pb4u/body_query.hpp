#pragma once
/// Exact nearest points on a body surface (Embree BVH point queries plus an exact point–triangle
/// step), signed distances by angle-weighted pseudo-normals, penetration reports and push-out.
#include <limits>
#include <memory>
#include <vector>

#include "pb4u/types.hpp"

namespace pb4u {

/// Which feature of a triangle is closest to a query point.
enum class TriangleRegion : std::uint8_t { Face, Edge01, Edge12, Edge20, Vertex0, Vertex1, Vertex2 };

/// Closest point on triangle (a, b, c) to p: writes its barycentric coordinates and returns the region.
TriangleRegion closest_point_on_triangle(const Vec3d& p, const Vec3d& a, const Vec3d& b, const Vec3d& c,
                                         Vec3d& barycentric);

/// The nearest point of the body surface to a query point.
struct SurfacePoint {
    Index face = -1;                      ///< body triangle, -1 when nothing lies within the radius
    Vec3 point = Vec3::Zero();            ///< closest point, metres
    Vec3 barycentric = Vec3::Zero();      ///< of `point` in `face`
    Vec3 normal = Vec3::Zero();           ///< outward unit pseudo-normal at the closest feature
    Scalar distance = std::numeric_limits<Scalar>::infinity();  ///< signed: negative inside the body

    bool found() const { return face >= 0; }
};

/// A BVH over a (possibly moving) body. Queries are thread-safe; update() is not.
class BodyQuery {
public:
    /// Builds the BVH over (V×3) vertices and (F×3) faces.
    BodyQuery(ConstRef<MatX3> vertices, ConstRef<MatX3i> faces);
    ~BodyQuery();
    BodyQuery(BodyQuery&&) noexcept;
    BodyQuery& operator=(BodyQuery&&) noexcept;

    /// Moves the body to new (V×3) positions (same topology) and refits the BVH.
    void update(ConstRef<MatX3> vertices);

    /// The nearest surface point to p within `radius` metres (unsigned distance).
    SurfacePoint closest(const Vec3& p, Scalar radius = std::numeric_limits<Scalar>::infinity()) const;

    /// The same, with a body face to try first (-1: none): its distance bounds the search, so a
    /// hint near the answer makes the query faster. The answer is the nearest point either way; of
    /// two faces at exactly the same distance (a point nearest to an edge or a vertex), the hint
    /// may be the one returned.
    SurfacePoint closest(const Vec3& p, Scalar radius, Index hint) const;
    /// Nearest surface points of (N×3) points, in parallel; `out` is resized to N.
    void closest(ConstRef<MatX3> points, Scalar radius, std::vector<SurfacePoint>& out) const;
    /// Nearest surface points of (N×3) points that moved a little since `contacts` (N) was filled:
    /// each earlier face is the hint of its point's query, and the answers replace them.
    void closest_near(ConstRef<MatX3> points, Scalar radius, std::vector<SurfacePoint>& contacts) const;

    /// Interpolates per-vertex (V×3) values (e.g. body velocities) at a surface point.
    Vec3 interpolate(ConstRef<MatX3> per_vertex, const SurfacePoint& at) const;

    /// True when the faces wind inward (the volume they enclose is negative, beyond 1% of the
    /// bounding box's): the body was built with every normal turned outward, so that signed
    /// distances are negative inside all the same. Decided once, at construction.
    bool inside_out() const;
    const MatX3& vertices() const;
    const MatX3i& faces() const;
    Index num_vertices() const;
    Index num_faces() const;

    struct Impl;  ///< opaque: holds the Embree scene

private:
    std::unique_ptr<Impl> impl_;
};

/// True when a mesh's faces wind inward: the volume they enclose about the vertices' centroid is
/// negative by more than 1% of their bounding box's (an open sheet encloses about none).
bool winds_inward(ConstRef<MatX3> vertices, ConstRef<MatX3i> faces);

/// Garment vertices inside the body.
struct PenetrationReport {
    Index count = 0;                      ///< vertices with negative signed distance
    Scalar max_depth = 0;                 ///< metres, the deepest one
    std::vector<Index> vertices;          ///< which ones
};

/// Reports the points (N×3) that lie inside the body (signed distance below zero).
PenetrationReport find_penetrations(const BodyQuery& body, ConstRef<MatX3> points);

/// Moves every point that lies inside the body onto the body surface plus `margin` metres along
/// the surface's outward normal at its nearest point. Returns what it found before moving.
PenetrationReport push_out(const BodyQuery& body, Eigen::Ref<MatX3> points, Scalar margin = 2e-3f);

/// How a mesh's push-out went (see the overload of push_out with edges).
struct PushOutReport : PenetrationReport {
    int iterations = 0;                   ///< rounds of projection and edge relaxation taken
    bool converged = false;               ///< every edge within 1% of its allowed length at the end
    double max_stretch = 1.0;             ///< the largest edge length over its allowed length, at the end
    double naive_stretch = 1.0;           ///< the same had each point been moved alone (the overload above)
};

/// Moves a mesh that starts partly inside the body out of it without tearing it: the points
/// inside are moved onto the surface plus `margin` along its outward normal, as the overload above
/// moves them, and then the mesh's edges (E×2, into `points`) are relaxed, in rounds of
/// Gauss–Seidel passes, back to at most their allowed length, max(`rest_lengths`, their length in
/// `points` as given), which drags the pushed points' neighbours along; points that this carries
/// into the body are pushed out again in the next round. It stops when no point is inside and every
/// edge is within 1% of its allowed length, after `max_rounds`, or when 100 rounds took less than
/// 0.5% off the largest stretch (a mesh whose rest shape does not fit outside the body); in every
/// case no point is left inside. Where nothing starts inside, nothing moves. Pushed out alone, a ring of points around a
/// limb it is too narrow for is torn apart (edges ten times their length); relaxed, it slides to
/// where it fits. Deterministic and single-threaded (a start-up pass).
PushOutReport push_out(const BodyQuery& body, Eigen::Ref<MatX3> points, ConstRef<MatX2i> edges,
                       ConstRef<VecX> rest_lengths, Scalar margin = 2e-3f, int max_rounds = 1000);

}  // namespace pb4u
