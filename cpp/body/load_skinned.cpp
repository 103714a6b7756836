#include <algorithm>
#include <map>
#include <system_error>

#include <assimp/Importer.hpp>
#include <assimp/postprocess.h>
#include <assimp/scene.h>

#include "pb4u/error.hpp"
#include "pb4u/skeleton.hpp"
#include "pb4u/topology.hpp"

namespace pb4u {
namespace fs = std::filesystem;

namespace {

Transform to_transform(const aiMatrix4x4& m) {
    Eigen::Matrix<Scalar, 4, 4> e;
    e << m.a1, m.a2, m.a3, m.a4, m.b1, m.b2, m.b3, m.b4, m.c1, m.c2, m.c3, m.c4, m.d1, m.d2, m.d3, m.d4;
    return Transform(e);
}

void add_joints(const aiNode& node, Index parent, Skeleton& skeleton, std::map<const aiNode*, Index>& ids) {
    const Index id = skeleton.num_joints();
    ids[&node] = id;
    skeleton.names.emplace_back(node.mName.C_Str());
    skeleton.parents.push_back(parent);
    skeleton.rest_local.push_back(to_transform(node.mTransformation));
    skeleton.inverse_bind.push_back(Transform::Identity());
    for (unsigned c = 0; c < node.mNumChildren; ++c) add_joints(*node.mChildren[c], id, skeleton, ids);
}

/// Influences of one vertex, strongest kept.
struct Influences {
    std::vector<std::pair<Scalar, Index>> list;
    void add(Index joint, Scalar w) {
        if (w > 0.f) list.emplace_back(w, joint);
    }
};

void append_mesh(const aiMesh& mesh, Index node_joint, Skeleton& skeleton, const std::map<std::string, Index>& by_name,
                 std::vector<Scalar>& xyz, std::vector<Index>& tri, std::vector<Influences>& influence) {
    const Index base = static_cast<Index>(xyz.size() / 3);
    for (unsigned v = 0; v < mesh.mNumVertices; ++v) {
        xyz.insert(xyz.end(), {mesh.mVertices[v].x, mesh.mVertices[v].y, mesh.mVertices[v].z});
    }
    influence.resize(xyz.size() / 3);
    if (mesh.mNumBones == 0) {
        // A rigid mesh follows its node: bind space = the node's space, one influence.
        for (unsigned v = 0; v < mesh.mNumVertices; ++v) influence[static_cast<size_t>(base) + v].add(node_joint, 1.f);
    }
    for (unsigned b = 0; b < mesh.mNumBones; ++b) {
        const aiBone& bone = *mesh.mBones[b];
        const auto it = by_name.find(bone.mName.C_Str());
        PB4U_CHECK(it != by_name.end(), "The skin's bone '", bone.mName.C_Str(), "' has no node in the file.");
        skeleton.inverse_bind[static_cast<size_t>(it->second)] = to_transform(bone.mOffsetMatrix);
        for (unsigned w = 0; w < bone.mNumWeights; ++w) {
            influence[static_cast<size_t>(base) + bone.mWeights[w].mVertexId].add(it->second, bone.mWeights[w].mWeight);
        }
    }
    for (unsigned f = 0; f < mesh.mNumFaces; ++f) {
        if (mesh.mFaces[f].mNumIndices != 3) continue;
        for (unsigned c = 0; c < 3; ++c) tri.push_back(base + static_cast<Index>(mesh.mFaces[f].mIndices[c]));
    }
}

void collect_meshes(const aiScene& scene, const aiNode& node, const std::map<const aiNode*, Index>& ids,
                    Skeleton& skeleton, const std::map<std::string, Index>& by_name, std::vector<Scalar>& xyz,
                    std::vector<Index>& tri, std::vector<Influences>& influence) {
    for (unsigned m = 0; m < node.mNumMeshes; ++m) {
        append_mesh(*scene.mMeshes[node.mMeshes[m]], ids.at(&node), skeleton, by_name, xyz, tri, influence);
    }
    for (unsigned c = 0; c < node.mNumChildren; ++c) {
        collect_meshes(scene, *node.mChildren[c], ids, skeleton, by_name, xyz, tri, influence);
    }
}

SkinWeights normalise(const std::vector<Influences>& influence, const std::string& file) {
    SkinWeights w;
    w.joints.setZero(static_cast<Eigen::Index>(influence.size()), 4);
    w.weights.setZero(static_cast<Eigen::Index>(influence.size()), 4);
    for (size_t i = 0; i < influence.size(); ++i) {
        auto list = influence[i].list;
        PB4U_CHECK(!list.empty(), "Vertex ", i, " of the skinned body in '", file, "' has no bone weight.");
        std::sort(list.begin(), list.end(), [](const auto& a, const auto& b) { return a.first > b.first; });
        list.resize(std::min<size_t>(list.size(), 4));
        Scalar sum = 0.f;
        for (const auto& [weight, joint] : list) sum += weight;
        for (size_t k = 0; k < list.size(); ++k) {
            w.joints(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(k)) = list[k].second;
            w.weights(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(k)) = list[k].first / sum;
        }
    }
    return w;
}

Animation convert_animation(const aiAnimation& anim, const std::map<std::string, Index>& by_name, Index joints) {
    const double tps = anim.mTicksPerSecond > 0.0 ? anim.mTicksPerSecond : 25.0;
    Animation out;
    out.name = anim.mName.C_Str();
    out.duration = anim.mDuration / tps;
    out.tracks.resize(static_cast<size_t>(joints));
    for (unsigned c = 0; c < anim.mNumChannels; ++c) {
        const aiNodeAnim& ch = *anim.mChannels[c];
        const auto it = by_name.find(ch.mNodeName.C_Str());
        if (it == by_name.end()) continue;
        JointTrack& t = out.tracks[static_cast<size_t>(it->second)];
        for (unsigned k = 0; k < ch.mNumPositionKeys; ++k) {
            t.translation_times.push_back(ch.mPositionKeys[k].mTime / tps);
            const aiVector3D& v = ch.mPositionKeys[k].mValue;
            t.translations.emplace_back(v.x, v.y, v.z);
        }
        for (unsigned k = 0; k < ch.mNumRotationKeys; ++k) {
            t.rotation_times.push_back(ch.mRotationKeys[k].mTime / tps);
            const aiQuaternion& q = ch.mRotationKeys[k].mValue;
            t.rotations.emplace_back(q.w, q.x, q.y, q.z);
        }
        for (unsigned k = 0; k < ch.mNumScalingKeys; ++k) {
            t.scale_times.push_back(ch.mScalingKeys[k].mTime / tps);
            const aiVector3D& v = ch.mScalingKeys[k].mValue;
            t.scales.emplace_back(v.x, v.y, v.z);
        }
        // times relative to the animation's start
        const double start = std::min({t.translation_times.empty() ? 0.0 : t.translation_times.front(),
                                       t.rotation_times.empty() ? 0.0 : t.rotation_times.front(), 0.0});
        for (auto* times : {&t.translation_times, &t.rotation_times, &t.scale_times})
            for (double& x : *times) x -= start;
    }
    return out;
}

/// The up-axis and unit options as a transform applied above the scene's root.
Transform options_transform(const LoadOptions& options) {
    Transform t = Transform::Identity();
    t.scale(static_cast<Scalar>(options.scale));
    if (options.up == UpAxis::Z) t.rotate(Eigen::AngleAxis<Scalar>(-static_cast<Scalar>(EIGEN_PI / 2), Vec3::UnitX()));
    return t;
}

}  // namespace

SkinnedBody load_skinned_body(const fs::path& path, const LoadOptions& options) {
    std::error_code ec;
    PB4U_CHECK(fs::is_regular_file(path, ec), "The body file '", path.string(), "' does not exist.");
    Assimp::Importer importer;
    importer.SetPropertyInteger(AI_CONFIG_PP_SBP_REMOVE, aiPrimitiveType_POINT | aiPrimitiveType_LINE);
    const aiScene* scene = importer.ReadFile(path.string(), aiProcess_Triangulate | aiProcess_JoinIdenticalVertices |
                                                                aiProcess_SortByPType | aiProcess_LimitBoneWeights);
    PB4U_CHECK(scene != nullptr && scene->mRootNode != nullptr, "Cannot read the body file '", path.string(),
               "': ", importer.GetErrorString(), ".");
    PB4U_CHECK(scene->mNumMeshes > 0, "The body file '", path.string(), "' holds no mesh.");

    SkinnedBody body;
    std::map<const aiNode*, Index> ids;
    add_joints(*scene->mRootNode, -1, body.skeleton, ids);
    body.skeleton.rest_local[0] = options_transform(options) * body.skeleton.rest_local[0];
    std::map<std::string, Index> by_name;
    for (Index j = body.skeleton.num_joints() - 1; j >= 0; --j) by_name[body.skeleton.names[static_cast<size_t>(j)]] = j;

    std::vector<Scalar> xyz;
    std::vector<Index> tri;
    std::vector<Influences> influence;
    collect_meshes(*scene, *scene->mRootNode, ids, body.skeleton, by_name, xyz, tri, influence);
    PB4U_CHECK(!tri.empty(), "The body file '", path.string(), "' has no triangles.");
    const SkinWeights raw_weights = normalise(influence, path.string());
    const MatX3 raw_bind = Eigen::Map<const MatX3>(xyz.data(), static_cast<Eigen::Index>(xyz.size() / 3), 3);
    const MatX3i raw_faces = Eigen::Map<const MatX3i>(tri.data(), static_cast<Eigen::Index>(tri.size() / 3), 3);
    validate_mesh(raw_bind, raw_faces, "body in '" + path.string() + "'");

    // Weld in the rest pose (as load_mesh does), keeping the first vertex's bind position and weights.
    MatX3 rest(raw_bind.rows(), 3);
    skin(raw_bind, raw_weights, body.skeleton, body.skeleton.world(body.skeleton.rest_local), rest);
    Index count = static_cast<Index>(rest.rows());
    VecXi map = VecXi::LinSpaced(count, 0, count - 1);
    if (options.weld) map = weld_map(rest, options.weld_tolerance * bounding_box_diagonal(rest), count);
    MatX3 welded_rest(count, 3);
    body.bind_vertices.resize(count, 3);
    body.weights.joints.resize(count, 4);
    body.weights.weights.resize(count, 4);
    for (Eigen::Index i = map.size() - 1; i >= 0; --i) {
        welded_rest.row(map[i]) = rest.row(i);
        body.bind_vertices.row(map[i]) = raw_bind.row(i);
        body.weights.joints.row(map[i]) = raw_weights.joints.row(i);
        body.weights.weights.row(map[i]) = raw_weights.weights.row(i);
    }
    MatX3i faces(raw_faces.rows(), 3);
    for (Eigen::Index i = 0; i < faces.size(); ++i) faces.data()[i] = map[raw_faces.data()[i]];
    body.mesh = make_mesh(welded_rest, faces);
    body.mesh.source = path.string();
    body.mesh.report.welded_vertices = static_cast<Index>(raw_bind.rows()) - count;
    body.mesh.source_to_vertex = map;
    for (unsigned a = 0; a < scene->mNumAnimations; ++a) {
        body.animations.push_back(convert_animation(*scene->mAnimations[a], by_name, body.skeleton.num_joints()));
    }
    return body;
}

}  // namespace pb4u
