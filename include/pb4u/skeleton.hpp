#pragma once
/// Skeletons, linear-blend skinning and keyframed joint animation: what moves a body.
#include <filesystem>
#include <string>
#include <vector>

#include <Eigen/Geometry>

#include "pb4u/mesh.hpp"
#include "pb4u/types.hpp"

namespace pb4u {

using Transform = Eigen::Transform<Scalar, 3, Eigen::Affine>;
using Quat = Eigen::Quaternion<Scalar>;

/// A joint hierarchy; parents come before their children.
struct Skeleton {
    std::vector<std::string> names;        ///< (J) joint names
    std::vector<Index> parents;            ///< (J) parent joint, -1 for a root
    std::vector<Transform> rest_local;     ///< (J) rest-pose transform in the parent's space
    std::vector<Transform> inverse_bind;   ///< (J) bind space to joint space (identity if unused)

    Index num_joints() const { return static_cast<Index>(names.size()); }
    /// Index of the named joint, or -1.
    Index find(const std::string& name) const;
    /// Index of the named joint; throws pb4u::Error naming it when absent.
    Index joint(const std::string& name) const;
    /// World transforms (J) of local joint transforms (J).
    std::vector<Transform> world(const std::vector<Transform>& local) const;
};

/// Up to four joint influences per vertex; the weights of a vertex sum to one.
struct SkinWeights {
    RowMat<Index, 4> joints;               ///< (V×4)
    RowMat<Scalar, 4> weights;             ///< (V×4)
};

/// Linear-blend skinning: out = Σ_k w_k · world[j_k] · inverse_bind[j_k] · bind_vertices.
void skin(ConstRef<MatX3> bind_vertices, const SkinWeights& weights, const Skeleton& skeleton,
          const std::vector<Transform>& world, Eigen::Ref<MatX3> out);

/// Keyframes of one joint; an empty channel keeps the rest pose's component.
struct JointTrack {
    std::vector<double> translation_times;
    std::vector<Vec3> translations;
    std::vector<double> rotation_times;
    std::vector<Quat> rotations;
    std::vector<double> scale_times;
    std::vector<Vec3> scales;

    bool empty() const { return translations.empty() && rotations.empty() && scales.empty(); }
};

/// A keyframed animation of a skeleton: times in seconds, linear (slerp) interpolation, clamped
/// outside [0, duration].
struct Animation {
    std::string name;
    double duration = 0.0;                 ///< seconds
    std::vector<JointTrack> tracks;        ///< (J) one per joint of the skeleton, possibly empty

    /// Local joint transforms (J) at time t.
    std::vector<Transform> sample(const Skeleton& skeleton, double t) const;
};

/// A body with a skin: its rest mesh (y-up, welded as load_mesh welds), the vertices the skin binds
/// to, the skeleton, the weights and the animations of the file.
struct SkinnedBody {
    Mesh mesh;                             ///< rest pose
    MatX3 bind_vertices;                   ///< (V×3) skinning input
    Skeleton skeleton;
    SkinWeights weights;
    std::vector<Animation> animations;

    /// Body vertices (V×3) for local joint transforms (J).
    MatX3 pose(const std::vector<Transform>& local) const;
};

/// Loads a skinned body with its skeleton and animations through assimp (glTF/GLB, FBX, COLLADA).
/// A mesh without bones follows its node rigidly. Throws pb4u::Error for a file without a mesh.
SkinnedBody load_skinned_body(const std::filesystem::path& path, const LoadOptions& options = {});

}  // namespace pb4u
