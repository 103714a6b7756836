#pragma once
/// Pinned garment vertices: chosen by index list, box or boundary loop, held fixed in space or
/// carried by the body surface they were attached to.
#include <string>
#include <vector>

#include "pb4u/body_query.hpp"
#include "pb4u/topology.hpp"
#include "pb4u/types.hpp"

namespace pb4u {

/// What pinned vertices follow.
enum class PinFollow { Space, Body };

/// Vertices inside the axis-aligned box [lo, hi] (metres).
std::vector<Index> pins_in_box(ConstRef<MatX3> positions, const Vec3& lo, const Vec3& hi);

/// Vertices of one boundary loop: `which` is "highest" or "lowest" (by mean height, y) or a loop
/// index as text ("0", "1", ...). Throws pb4u::Error when the garment has no such loop.
std::vector<Index> pins_on_loop(const Topology& topology, ConstRef<MatX3> positions, const std::string& which);

/// The pinned vertices of a garment and where they must be at each step.
class PinSet {
public:
    PinSet() = default;
    /// Pins `vertices` (sorted, unique) at their current `positions`; with PinFollow::Body they are
    /// bound to the nearest point of `body` (barycentric position plus an offset in the triangle's frame).
    PinSet(std::vector<Index> vertices, ConstRef<MatX3> positions, PinFollow follow, const BodyQuery* body = nullptr);

    bool empty() const { return vertices_.empty(); }
    const std::vector<Index>& vertices() const { return vertices_; }
    PinFollow follow() const { return follow_; }

    /// Writes each pinned vertex's target into `positions` (V×3). For pins that follow the body,
    /// `body_vertices` (V_body×3) and `body_faces` are the body now.
    void apply(Eigen::Ref<MatX3> positions, const MatX3* body_vertices = nullptr, const MatX3i* body_faces = nullptr) const;

    /// (V) 1 for pinned vertices, 0 for free ones.
    VecX mask(Index num_vertices) const;

private:
    std::vector<Index> vertices_;
    PinFollow follow_ = PinFollow::Space;
    MatX3 fixed_;          ///< (P×3) targets of pins fixed in space
    VecXi faces_;          ///< (P) body triangle of each pin that follows the body
    MatX3 barycentric_;    ///< (P×3)
    MatX3 offsets_;        ///< (P×3) offset in the triangle's (edge, bitangent, normal) frame
};

}  // namespace pb4u
