#include "pb4u/body_query.hpp"

namespace pb4u {

// Voronoi-region test of the point against the triangle's vertices, edges and face
// (Ericson, Real-Time Collision Detection, §5.1.5).
TriangleRegion closest_point_on_triangle(const Vec3d& p, const Vec3d& a, const Vec3d& b, const Vec3d& c,
                                         Vec3d& bary) {
    const Vec3d ab = b - a, ac = c - a, ap = p - a;
    const double d1 = ab.dot(ap), d2 = ac.dot(ap);
    if (d1 <= 0.0 && d2 <= 0.0) {
        bary = {1, 0, 0};
        return TriangleRegion::Vertex0;
    }
    const Vec3d bp = p - b;
    const double d3 = ab.dot(bp), d4 = ac.dot(bp);
    if (d3 >= 0.0 && d4 <= d3) {
        bary = {0, 1, 0};
        return TriangleRegion::Vertex1;
    }
    const double vc = d1 * d4 - d3 * d2;
    if (vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0) {
        const double v = d1 / (d1 - d3);
        bary = {1 - v, v, 0};
        return TriangleRegion::Edge01;
    }
    const Vec3d cp = p - c;
    const double d5 = ab.dot(cp), d6 = ac.dot(cp);
    if (d6 >= 0.0 && d5 <= d6) {
        bary = {0, 0, 1};
        return TriangleRegion::Vertex2;
    }
    const double vb = d5 * d2 - d1 * d6;
    if (vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0) {
        const double w = d2 / (d2 - d6);
        bary = {1 - w, 0, w};
        return TriangleRegion::Edge20;
    }
    const double va = d3 * d6 - d5 * d4;
    if (va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0) {
        const double w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        bary = {0, 1 - w, w};
        return TriangleRegion::Edge12;
    }
    const double sum = va + vb + vc;
    if (!(sum > 0.0)) {
        // A degenerate triangle that no edge test claimed: take the nearest corner.
        const double da = ap.squaredNorm(), db = bp.squaredNorm(), dc = cp.squaredNorm();
        if (da <= db && da <= dc) {
            bary = {1, 0, 0};
            return TriangleRegion::Vertex0;
        }
        bary = db <= dc ? Vec3d(0, 1, 0) : Vec3d(0, 0, 1);
        return db <= dc ? TriangleRegion::Vertex1 : TriangleRegion::Vertex2;
    }
    const double v = vb / sum, w = vc / sum;
    bary = {1 - v - w, v, w};
    return TriangleRegion::Face;
}

}  // namespace pb4u
