#pragma once
/// Triangle meshes: loading (OBJ through tinyobjloader, PLY/STL/glTF/GLB/FBX/COLLADA and more
/// through assimp), validation, welding and writing.
#include <filesystem>
#include <string>
#include <vector>

#include "pb4u/types.hpp"

namespace pb4u {

/// Axis that points up in the source file; meshes are always returned y-up.
enum class UpAxis { Y, Z };

struct LoadOptions {
    double scale = 1.0;              ///< multiplies every coordinate (e.g. 0.01 for centimetres)
    UpAxis up = UpAxis::Y;           ///< up axis of the file; Z is rotated to y-up
    bool weld = true;                ///< merge vertices closer than the tolerance (UV seams)
    double weld_tolerance = 1e-6;    ///< relative to the bounding-box diagonal
};

/// What loading found and changed; nothing here is fatal.
struct MeshReport {
    Index source_vertices = 0;       ///< vertices as stored in the file
    Index source_faces = 0;          ///< triangles after triangulation, before clean-up
    Index welded_vertices = 0;       ///< vertices merged into another one by welding
    Index collapsed_faces = 0;       ///< triangles dropped because two corners were the same vertex
    Index degenerate_faces = 0;      ///< remaining triangles with (near) zero area
    Index isolated_vertices = 0;     ///< vertices used by no triangle (kept, with zero mass)
};

struct Mesh {
    MatX3 vertices;                  ///< (V×3) positions, metres, y up
    MatX3i faces;                    ///< (F×3) vertex indices of each triangle
    VecXi source_to_vertex;          ///< (source_vertices) index of each file vertex after welding
    MeshReport report;
    std::string source;              ///< the file it came from, empty when built in memory

    Index num_vertices() const { return static_cast<Index>(vertices.rows()); }
    Index num_faces() const { return static_cast<Index>(faces.rows()); }
};

/// Returns the file extensions (lower case, no dot) that load_mesh reads.
std::vector<std::string> supported_mesh_formats();

/// Loads a triangle mesh from a file: triangulated, all meshes of the file's scene merged with
/// their node transforms, optionally welded. Throws pb4u::Error for a missing file, an unknown
/// format, a file without triangles, non-finite coordinates or out-of-range indices.
Mesh load_mesh(const std::filesystem::path& path, const LoadOptions& options = {});

/// Builds a mesh from arrays: checks them and drops collapsed triangles, as load_mesh does.
Mesh make_mesh(ConstRef<MatX3> vertices, ConstRef<MatX3i> faces);

/// Throws pb4u::Error unless the arrays form a usable triangle mesh (non-empty, finite,
/// indices in range). `what` names the mesh in the message.
void validate_mesh(ConstRef<MatX3> vertices, ConstRef<MatX3i> faces, const std::string& what = "mesh");

/// Writes a single-frame Wavefront OBJ, whole or not at all.
void save_obj(const std::filesystem::path& path, ConstRef<MatX3> vertices, ConstRef<MatX3i> faces);

/// Returns (V) the welded index of each vertex, merging vertices within `tolerance` (absolute,
/// metres) in first-occurrence order; `count` receives the number of distinct vertices.
VecXi weld_map(ConstRef<MatX3> vertices, double tolerance, Index& count);

/// Returns the axis-aligned bounding box diagonal length.
double bounding_box_diagonal(ConstRef<MatX3> vertices);

}  // namespace pb4u
