#include "pb4u/pins.hpp"

#include <algorithm>
#include <cstdlib>

#include "pb4u/error.hpp"

namespace pb4u {
namespace {

/// Orthonormal frame of a triangle: first edge, in-plane bitangent, normal (as columns).
Eigen::Matrix3f triangle_frame(const Vec3& a, const Vec3& b, const Vec3& c) {
    Vec3 e = b - a;
    Vec3 n = e.cross(c - a);
    Eigen::Matrix3f frame = Eigen::Matrix3f::Identity();
    if (e.norm() <= 0.f || n.norm() <= 0.f) return frame;  // degenerate: world axes, offsets stay rigid
    e.normalize();
    n.normalize();
    frame.col(0) = e;
    frame.col(1) = n.cross(e);
    frame.col(2) = n;
    return frame;
}

Vec3 corner(const MatX3& v, const MatX3i& f, Index face, int c) { return v.row(f(face, c)).transpose(); }

}  // namespace

std::vector<Index> pins_in_box(ConstRef<MatX3> positions, const Vec3& lo, const Vec3& hi) {
    PB4U_CHECK((lo.array() <= hi.array()).all(), "A pin box needs min <= max on every axis.");
    std::vector<Index> out;
    for (Index i = 0; i < static_cast<Index>(positions.rows()); ++i) {
        const Vec3 p = positions.row(i).transpose();
        if ((p.array() >= lo.array()).all() && (p.array() <= hi.array()).all()) out.push_back(i);
    }
    return out;
}

std::vector<Index> pins_on_loop(const Topology& topology, ConstRef<MatX3> positions, const std::string& which) {
    const auto& loops = topology.boundary_loops;
    PB4U_CHECK(!loops.empty(), "The garment has no boundary loop to pin.");
    const auto height = [&](const std::vector<Index>& loop) {
        double sum = 0.0;
        for (const Index v : loop) sum += positions(v, 1);
        return sum / static_cast<double>(loop.size());
    };
    size_t chosen = 0;
    if (which == "highest" || which == "lowest") {
        for (size_t l = 1; l < loops.size(); ++l) {
            const bool better = which == "highest" ? height(loops[l]) > height(loops[chosen])
                                                   : height(loops[l]) < height(loops[chosen]);
            if (better) chosen = l;
        }
    } else {
        char* end = nullptr;
        const long index = std::strtol(which.c_str(), &end, 10);
        PB4U_CHECK(end != which.c_str() && *end == '\0' && index >= 0 && static_cast<size_t>(index) < loops.size(),
                   "The pin loop '", which, "' is neither 'highest', 'lowest' nor a loop index from 0 to ",
                   loops.size() - 1, ".");
        chosen = static_cast<size_t>(index);
    }
    std::vector<Index> out = loops[chosen];
    std::sort(out.begin(), out.end());
    return out;
}

PinSet::PinSet(std::vector<Index> vertices, ConstRef<MatX3> positions, PinFollow follow, const BodyQuery* body)
    : vertices_(std::move(vertices)), follow_(follow) {
    std::sort(vertices_.begin(), vertices_.end());
    vertices_.erase(std::unique(vertices_.begin(), vertices_.end()), vertices_.end());
    const Index n = static_cast<Index>(vertices_.size());
    for (const Index v : vertices_) {
        PB4U_CHECK(v >= 0 && v < positions.rows(), "Pinned vertex ", v, " does not exist: the garment has ",
                   positions.rows(), " vertices.");
    }
    fixed_.resize(n, 3);
    for (Index k = 0; k < n; ++k) fixed_.row(k) = positions.row(vertices_[static_cast<size_t>(k)]);
    if (follow_ == PinFollow::Space) return;
    PB4U_CHECK(body != nullptr, "Pins that follow the body need a body.");
    faces_.resize(n);
    barycentric_.resize(n, 3);
    offsets_.resize(n, 3);
    for (Index k = 0; k < n; ++k) {
        const Vec3 p = fixed_.row(k).transpose();
        const SurfacePoint s = body->closest(p);
        faces_[k] = s.face;
        barycentric_.row(k) = s.barycentric.transpose();
        const Eigen::Matrix3f frame = triangle_frame(corner(body->vertices(), body->faces(), s.face, 0),
                                                     corner(body->vertices(), body->faces(), s.face, 1),
                                                     corner(body->vertices(), body->faces(), s.face, 2));
        offsets_.row(k) = (frame.transpose() * (p - s.point)).transpose();
    }
}

void PinSet::apply(Eigen::Ref<MatX3> positions, const MatX3* body_vertices, const MatX3i* body_faces) const {
    const Index n = static_cast<Index>(vertices_.size());
    if (follow_ == PinFollow::Space) {
        for (Index k = 0; k < n; ++k) positions.row(vertices_[static_cast<size_t>(k)]) = fixed_.row(k);
        return;
    }
    PB4U_CHECK(body_vertices != nullptr && body_faces != nullptr, "Pins that follow the body need the body's positions.");
    for (Index k = 0; k < n; ++k) {
        const Index f = faces_[k];
        const Vec3 a = corner(*body_vertices, *body_faces, f, 0), b = corner(*body_vertices, *body_faces, f, 1),
                   c = corner(*body_vertices, *body_faces, f, 2);
        const Vec3 on_surface = barycentric_(k, 0) * a + barycentric_(k, 1) * b + barycentric_(k, 2) * c;
        positions.row(vertices_[static_cast<size_t>(k)]) =
            (on_surface + triangle_frame(a, b, c) * offsets_.row(k).transpose()).transpose();
    }
}

VecX PinSet::mask(Index num_vertices) const {
    VecX m = VecX::Zero(num_vertices);
    for (const Index v : vertices_) m[v] = 1.f;
    return m;
}

}  // namespace pb4u
