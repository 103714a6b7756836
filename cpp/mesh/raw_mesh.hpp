// Internal to the mesh readers: vertices and triangles as a file holds them.
#pragma once

#include <filesystem>
#include <vector>

#include "pb4u/types.hpp"

namespace pb4u::detail {

/// Vertices and triangles as read, before validation and clean-up.
struct RawMesh {
    std::vector<Scalar> xyz;
    std::vector<Index> tri;
};

/// Reads a PLY file (ASCII, binary little- or big-endian): the vertex element's x, y, z and the face
/// element's vertex_indices (or vertex_index) lists, polygons split into fans. Keeps the file's
/// vertex order. Throws pb4u::Error naming the line or the value at fault.
RawMesh read_ply(const std::filesystem::path& path);

}  // namespace pb4u::detail
