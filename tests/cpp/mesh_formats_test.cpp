// Every format that users bring: written by assimp's exporters, read back by load_mesh.
#include <catch2/catch.hpp>

#include <assimp/Exporter.hpp>
#include <assimp/scene.h>

#include "fixtures.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/topology.hpp"

using namespace pb4u;

namespace {

/// An assimp scene holding one mesh, with the one material every exporter requires.
std::unique_ptr<aiScene> make_scene(const MatX3& v, const MatX3i& f) {
    auto scene = std::make_unique<aiScene>();
    scene->mRootNode = new aiNode("root");
    scene->mRootNode->mNumMeshes = 1;
    scene->mRootNode->mMeshes = new unsigned[1]{0};
    scene->mNumMaterials = 1;
    scene->mMaterials = new aiMaterial*[1]{new aiMaterial()};
    scene->mNumMeshes = 1;
    scene->mMeshes = new aiMesh*[1]{new aiMesh()};
    aiMesh* mesh = scene->mMeshes[0];
    mesh->mMaterialIndex = 0;
    mesh->mPrimitiveTypes = aiPrimitiveType_TRIANGLE;
    mesh->mNumVertices = static_cast<unsigned>(v.rows());
    mesh->mVertices = new aiVector3D[mesh->mNumVertices];
    for (unsigned i = 0; i < mesh->mNumVertices; ++i) mesh->mVertices[i] = aiVector3D(v(i, 0), v(i, 1), v(i, 2));
    mesh->mNumFaces = static_cast<unsigned>(f.rows());
    mesh->mFaces = new aiFace[mesh->mNumFaces];
    for (unsigned t = 0; t < mesh->mNumFaces; ++t) {
        mesh->mFaces[t].mNumIndices = 3;
        mesh->mFaces[t].mIndices = new unsigned[3]{static_cast<unsigned>(f(t, 0)), static_cast<unsigned>(f(t, 1)),
                                                   static_cast<unsigned>(f(t, 2))};
    }
    return scene;
}

}  // namespace

TEST_CASE("meshes load from every supported exchange format", "[mesh][io][formats]") {
    MatX3 v;
    MatX3i f;
    test::grid(6, 0.5, v, f);
    v.col(1) = 0.1f * v.col(0).array().sin();  // not flat, so welding cannot cheat
    const auto scene = make_scene(v, f);
    const double area = face_areas(v, f).sum();
    const auto dir = test::temp_dir("formats");
    const std::vector<std::pair<std::string, std::string>> formats{
        {"ply", "ply"}, {"plyb", "ply"}, {"stl", "stl"}, {"stlb", "stl"}, {"gltf2", "gltf"},
        {"glb2", "glb"}, {"fbxa", "fbx"}, {"collada", "dae"}, {"obj", "obj"}};
    for (const auto& [id, ext] : formats) {
        INFO("format " << id);
        const auto path = dir / (id + "." + ext);
        Assimp::Exporter exporter;
        REQUIRE(exporter.Export(scene.get(), id, path.string()) == AI_SUCCESS);
        const Mesh m = load_mesh(path);
        CHECK(m.num_vertices() == v.rows());
        CHECK(m.num_faces() == f.rows());
        CHECK(face_areas(m.vertices, m.faces).sum() == Approx(area).epsilon(1e-4));
        CHECK(build_topology(m.num_vertices(), m.faces).boundary_loops.size() == 1);
    }
}
