#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <system_error>
#include <vector>

#include <assimp/Importer.hpp>
#include <assimp/postprocess.h>
#include <assimp/scene.h>
#include <tiny_obj_loader.h>

#include "pb4u/error.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/topology.hpp"
#include "raw_mesh.hpp"

namespace pb4u {
namespace fs = std::filesystem;

namespace {

using detail::RawMesh;

std::string lower_extension(const fs::path& path) {
    std::string ext = path.extension().string();
    if (!ext.empty() && ext[0] == '.') ext.erase(0, 1);
    std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
    return ext;
}

/// tinyobjloader reads a coordinate it cannot parse ("nan", "inf", "1.0e") as 0: scan the vertex
/// lines ourselves so that such a file is refused rather than silently changed.
void check_obj_coordinates(const fs::path& path) {
    std::ifstream in(path);
    std::string line;
    for (size_t number = 1; std::getline(in, line); ++number) {
        if (line.size() < 2 || line[0] != 'v' || !std::isspace(static_cast<unsigned char>(line[1]))) continue;
        const char* p = line.c_str() + 1;
        for (int axis = 0; axis < 3; ++axis) {
            char* end = nullptr;
            const double value = std::strtod(p, &end);
            const bool parsed = end != p && (*end == '\0' || std::isspace(static_cast<unsigned char>(*end)));
            if (!parsed || !std::isfinite(value)) {
                fail("The mesh in '", path.string(), "' has a non-finite or unreadable coordinate on line ", number,
                     ": '", line, "'.");
            }
            p = end;
        }
    }
}

/// OBJ goes through tinyobjloader: it keeps the file's vertex order and isolated vertices,
/// which point caches and pin lists refer to.
RawMesh read_obj(const fs::path& path) {
    tinyobj::ObjReaderConfig config;
    config.triangulate = true;
    config.vertex_color = false;
    config.mtl_search_path = path.parent_path().string();
    tinyobj::ObjReader reader;
    if (!reader.ParseFromFile(path.string(), config)) {
        std::string why = reader.Error();
        while (!why.empty() && std::isspace(static_cast<unsigned char>(why.back()))) why.pop_back();
        fail("Cannot read the OBJ file '", path.string(), "': ", why.empty() ? "it is malformed" : why, ".");
    }
    check_obj_coordinates(path);
    RawMesh raw;
    raw.xyz.assign(reader.GetAttrib().vertices.begin(), reader.GetAttrib().vertices.end());
    for (const tinyobj::shape_t& shape : reader.GetShapes()) {
        size_t offset = 0;
        for (const unsigned char corners : shape.mesh.num_face_vertices) {
            if (corners == 3) {
                for (size_t c = 0; c < 3; ++c) raw.tri.push_back(shape.mesh.indices[offset + c].vertex_index);
            }
            offset += corners;
        }
    }
    return raw;
}

void append_node(const aiScene& scene, const aiNode& node, const aiMatrix4x4& parent, RawMesh& raw) {
    const aiMatrix4x4 transform = parent * node.mTransformation;
    for (unsigned m = 0; m < node.mNumMeshes; ++m) {
        const aiMesh& mesh = *scene.mMeshes[node.mMeshes[m]];
        const Index base = static_cast<Index>(raw.xyz.size() / 3);
        for (unsigned v = 0; v < mesh.mNumVertices; ++v) {
            const aiVector3D p = transform * mesh.mVertices[v];
            raw.xyz.insert(raw.xyz.end(), {p.x, p.y, p.z});
        }
        for (unsigned f = 0; f < mesh.mNumFaces; ++f) {
            const aiFace& face = mesh.mFaces[f];
            if (face.mNumIndices != 3) continue;
            for (unsigned c = 0; c < 3; ++c) raw.tri.push_back(base + static_cast<Index>(face.mIndices[c]));
        }
    }
    for (unsigned c = 0; c < node.mNumChildren; ++c) append_node(scene, *node.mChildren[c], transform, raw);
}

RawMesh read_with_assimp(const fs::path& path) {
    Assimp::Importer importer;
    importer.SetPropertyInteger(AI_CONFIG_PP_SBP_REMOVE, aiPrimitiveType_POINT | aiPrimitiveType_LINE);
    const aiScene* scene = importer.ReadFile(
        path.string(), aiProcess_Triangulate | aiProcess_JoinIdenticalVertices | aiProcess_SortByPType);
    if (scene == nullptr || scene->mRootNode == nullptr) {
        std::string why = importer.GetErrorString();
        fail("Cannot read the mesh file '", path.string(), "': ", why.empty() ? "it is malformed" : why, ".");
    }
    RawMesh raw;
    append_node(*scene, *scene->mRootNode, aiMatrix4x4(), raw);
    return raw;
}

void apply_units_and_axes(MatX3& v, const LoadOptions& options) {
    if (options.up == UpAxis::Z) {
        // z-up to y-up, right-handed: (x, y, z) -> (x, z, -y).
        const VecX y = v.col(1);
        v.col(1) = v.col(2);
        v.col(2) = -y;
    }
    if (options.scale != 1.0) v *= static_cast<Scalar>(options.scale);
}

/// Drops triangles with a repeated corner and fills the report's counts.
Mesh finish_mesh(MatX3 vertices, const MatX3i& faces, const VecXi& source_to_vertex, MeshReport report) {
    std::vector<Index> kept;
    kept.reserve(static_cast<size_t>(faces.size()));
    for (Eigen::Index f = 0; f < faces.rows(); ++f) {
        const Index a = faces(f, 0), b = faces(f, 1), c = faces(f, 2);
        if (a == b || b == c || a == c) {
            ++report.collapsed_faces;
            continue;
        }
        kept.insert(kept.end(), {a, b, c});
    }
    Mesh mesh;
    mesh.faces = Eigen::Map<const MatX3i>(kept.data(), static_cast<Eigen::Index>(kept.size() / 3), 3);
    mesh.vertices = std::move(vertices);
    mesh.source_to_vertex = source_to_vertex;
    PB4U_CHECK(mesh.faces.rows() > 0, "The mesh has no triangles left: every triangle has two identical corners.");

    std::vector<char> used(static_cast<size_t>(mesh.vertices.rows()), 0);
    for (Eigen::Index i = 0; i < mesh.faces.size(); ++i) used[static_cast<size_t>(mesh.faces.data()[i])] = 1;
    report.isolated_vertices = static_cast<Index>(std::count(used.begin(), used.end(), 0));

    report.degenerate_faces = count_degenerate_faces(mesh.vertices, mesh.faces);
    mesh.report = report;
    return mesh;
}

}  // namespace

std::vector<std::string> supported_mesh_formats() {
    Assimp::Importer importer;
    std::string list;
    importer.GetExtensionList(list);  // "*.3ds;*.obj;..."
    std::vector<std::string> formats{"obj"};
    size_t start = 0;
    while (start < list.size()) {
        size_t end = list.find(';', start);
        if (end == std::string::npos) end = list.size();
        std::string ext = list.substr(start, end - start);
        if (ext.rfind("*.", 0) == 0) ext.erase(0, 2);
        if (!ext.empty() && std::find(formats.begin(), formats.end(), ext) == formats.end()) formats.push_back(ext);
        start = end + 1;
    }
    return formats;
}

Mesh load_mesh(const fs::path& path, const LoadOptions& options) {
    std::error_code ec;
    PB4U_CHECK(fs::exists(path, ec), "The mesh file '", path.string(), "' does not exist.");
    PB4U_CHECK(fs::is_regular_file(path, ec), "'", path.string(), "' is not a mesh file but a folder or a device.");
    PB4U_CHECK(options.scale > 0.0 && std::isfinite(options.scale), "The unit scale must be a positive number, not ",
               options.scale, ".");
    PB4U_CHECK(options.weld_tolerance >= 0.0, "The weld tolerance must not be negative.");
    const std::string ext = lower_extension(path);
    const std::vector<std::string> formats = supported_mesh_formats();
    if (std::find(formats.begin(), formats.end(), ext) == formats.end()) {
        fail("pb4u cannot read '", path.string(), "': the format '", ext.empty() ? "(no extension)" : "." + ext,
             "' is not supported. Use OBJ, PLY, STL, glTF/GLB, FBX or COLLADA (", formats.size(),
             " formats in all).");
    }

    RawMesh raw = ext == "obj" ? read_obj(path) : ext == "ply" ? detail::read_ply(path) : read_with_assimp(path);
    const std::string what = "mesh in '" + path.string() + "'";
    PB4U_CHECK(!raw.xyz.empty(), "The ", what, " is empty: it has no vertices.");
    PB4U_CHECK(!raw.tri.empty(), "The ", what, " has no triangles.");
    MatX3 vertices = Eigen::Map<const MatX3>(raw.xyz.data(), static_cast<Eigen::Index>(raw.xyz.size() / 3), 3);
    const MatX3i faces = Eigen::Map<const MatX3i>(raw.tri.data(), static_cast<Eigen::Index>(raw.tri.size() / 3), 3);
    validate_mesh(vertices, faces, what);
    apply_units_and_axes(vertices, options);

    MeshReport report;
    report.source_vertices = static_cast<Index>(vertices.rows());
    report.source_faces = static_cast<Index>(faces.rows());
    Mesh mesh;
    if (options.weld) {
        Index count = 0;
        const VecXi map = weld_map(vertices, options.weld_tolerance * bounding_box_diagonal(vertices), count);
        MatX3 welded(count, 3);
        for (Eigen::Index i = map.size() - 1; i >= 0; --i) welded.row(map[i]) = vertices.row(i);
        MatX3i remapped(faces.rows(), 3);
        for (Eigen::Index i = 0; i < faces.size(); ++i) remapped.data()[i] = map[faces.data()[i]];
        report.welded_vertices = report.source_vertices - count;
        mesh = finish_mesh(std::move(welded), remapped, map, report);
    } else {
        mesh = finish_mesh(std::move(vertices), faces, VecXi::LinSpaced(report.source_vertices, 0,
                                                                         report.source_vertices - 1), report);
    }
    mesh.source = path.string();
    return mesh;
}

Mesh make_mesh(ConstRef<MatX3> vertices, ConstRef<MatX3i> faces) {
    validate_mesh(vertices, faces);
    MeshReport report;
    report.source_vertices = static_cast<Index>(vertices.rows());
    report.source_faces = static_cast<Index>(faces.rows());
    return finish_mesh(vertices, faces, VecXi::LinSpaced(report.source_vertices, 0, report.source_vertices - 1),
                       report);
}

}  // namespace pb4u
