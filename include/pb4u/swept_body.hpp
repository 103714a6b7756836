#pragma once
/// Continuous collision of garment vertices against a body that moves linearly over a step, and
/// the step filter built on it: a garment vertex whose straight path from x_t to x_{t+1} enters the
/// body through the front (outer) side of one of its moving triangles is put back on that triangle
/// where it will be at the step's end, a margin outside, so that no vertex crosses the body surface
/// within a step however fast the garment or the body moves. Candidate triangles come from an
/// Embree BVH over each triangle's box swept over the step; the time of contact is the first root
/// in [0, 1] of the cubic coplanarity polynomial of the point and the moving triangle.
#include <cstdint>
#include <memory>
#include <vector>

#include "pb4u/types.hpp"

namespace pb4u {

/// Where a moving point first enters a moving surface through a triangle's front side.
struct SweptHit {
    Index face = -1;                     ///< body triangle, -1: the path enters nowhere
    double time = 1.0;                   ///< in [0, 1], the share of the step at contact
    Vec3d barycentric = Vec3d::Zero();   ///< of the contact point in `face` at that time
    bool found() const { return face >= 0; }
};

/// First time in [0, 1] at which the point p0 + t·(p1 − p0) passes from the front side of the
/// triangle (a0, b0, c0) + t·((a1, b1, c1) − (a0, b0, c0)) to its back side inside the triangle
/// (front: the side its normal (b − a) × (c − a) points to). Exact up to the bisection of the
/// cubic's root (to 1e-12 of the step).
SweptHit point_triangle_entry(const Vec3d& p0, const Vec3d& p1, const Vec3d& a0, const Vec3d& b0, const Vec3d& c0,
                              const Vec3d& a1, const Vec3d& b1, const Vec3d& c1);

/// What one pass of the step filter did.
struct StepFilterReport {
    Index corrected = 0;            ///< vertices put back on the surface
    Index unresolved = 0;           ///< vertices whose corrected path still entered the body (left as corrected)
    double largest_correction = 0;  ///< m, the largest move of a corrected vertex
};

/// A body (with outward-facing, consistently wound triangles) moving linearly over a step.
/// first_entry() is thread-safe; set_motion() and filter() are not. Allocates nothing once the body has been set.
class SweptBody {
public:
    /// The body's (F×3) triangles over `num_vertices` vertices.
    SweptBody(ConstRef<MatX3i> faces, Index num_vertices);
    ~SweptBody();
    SweptBody(SweptBody&&) noexcept;
    SweptBody& operator=(SweptBody&&) noexcept;

    /// The body at the start and end of the step (V×3 each); rebuilds the BVH of swept boxes.
    void set_motion(ConstRef<MatX3> from, ConstRef<MatX3> to);

    /// The first entry of a point moving from p0 to p1 over the step (the earliest over all triangles).
    SweptHit first_entry(const Vec3d& p0, const Vec3d& p1) const;

    /// The last exit of that path: where it last passes from the back side of a moving triangle to
    /// its front side (time in [0, 1] of the forward step).
    SweptHit last_exit(const Vec3d& p0, const Vec3d& p1) const;

    /// How deep the path p0 → p1 cuts into the body between `entry` (its first entry) and its
    /// exit: at the middle of that stretch, the smaller of its depths behind the entered and the
    /// exited triangle's planes (m). Infinite unless the path enters once, comes out once after
    /// and ends at least 0.1 mm in front of the triangle it came out through.
    double graze_depth(const Vec3d& p0, const Vec3d& p1, const SweptHit& entry) const;

    /// The step filter over (N×3) vertices moving from x0 to x1 (x1 updated in place): each vertex
    /// whose path enters the body moves to its contact's body point at the step's end, plus the
    /// tangential part of its remaining motion relative to the surface (it slides on without
    /// friction), plus `margin` metres along that triangle's normal. A corrected path is checked
    /// again; the last of `passes` corrections drops the slide (the vertex sticks to its contact point).
    /// Vertices marked in `fixed` (N entries, or empty) are left alone. A path that comes out of
    /// the body again after cutting at most `graze` metres deep into it (graze_depth) is left as it
    /// is: a straight chord across a convex bump that the vertex slid over within the step (a nose,
    /// a shoulder), where a correction would hold the vertex back on the bump while its neighbours
    /// slide on. 0 corrects every entry.
    StepFilterReport filter(const MatX3d& x0, MatX3d& x1, double margin, int passes = 4,
                            const std::vector<std::uint8_t>& fixed = {}, double graze = 0.0);

    Index num_faces() const;

    struct Impl;   ///< opaque: the Embree scene and the two poses

private:
    std::unique_ptr<Impl> impl_;
};

}  // namespace pb4u
