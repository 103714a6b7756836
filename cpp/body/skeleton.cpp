#include "pb4u/skeleton.hpp"

#include "../core/parallel.hpp"

#include <algorithm>

#include "pb4u/error.hpp"
#include "pb4u/threads.hpp"

namespace pb4u {

Index Skeleton::find(const std::string& name) const {
    const auto it = std::find(names.begin(), names.end(), name);
    return it == names.end() ? -1 : static_cast<Index>(it - names.begin());
}

Index Skeleton::joint(const std::string& name) const {
    const Index j = find(name);
    PB4U_CHECK(j >= 0, "The skeleton has no joint named '", name, "'.");
    return j;
}

std::vector<Transform> Skeleton::world(const std::vector<Transform>& local) const {
    PB4U_CHECK(local.size() == names.size(), "A pose needs ", names.size(), " joint transforms, not ", local.size(),
               ".");
    std::vector<Transform> out(local.size());
    for (size_t j = 0; j < local.size(); ++j) {
        const Index p = parents[j];
        out[j] = p < 0 ? local[j] : out[static_cast<size_t>(p)] * local[j];
    }
    return out;
}

void skin(ConstRef<MatX3> bind_vertices, const SkinWeights& weights, const Skeleton& skeleton,
          const std::vector<Transform>& world, Eigen::Ref<MatX3> out) {
    PB4U_CHECK(weights.joints.rows() == bind_vertices.rows() && out.rows() == bind_vertices.rows(),
               "Skinning needs one weight row and one output row per vertex.");
    std::vector<Eigen::Matrix<Scalar, 3, 4>> m(world.size());
    for (size_t j = 0; j < world.size(); ++j) m[j] = (world[j] * skeleton.inverse_bind[j]).matrix().topRows<3>();
    const Eigen::Index n = bind_vertices.rows();
    detail::parallel_for(n, [&](Eigen::Index i, int) {
        const Eigen::Matrix<Scalar, 4, 1> p(bind_vertices(i, 0), bind_vertices(i, 1), bind_vertices(i, 2), 1.f);
        Vec3 acc = Vec3::Zero();
        for (int k = 0; k < 4; ++k) {
            const Scalar w = weights.weights(i, k);
            if (w != 0.f) acc += w * (m[static_cast<size_t>(weights.joints(i, k))] * p);
        }
        out.row(i) = acc.transpose();
    });
}

namespace {

/// Index of the last key at or before t (0 when t precedes every key).
size_t key_before(const std::vector<double>& times, double t) {
    const auto it = std::upper_bound(times.begin(), times.end(), t);
    return it == times.begin() ? 0 : static_cast<size_t>(it - times.begin()) - 1;
}

template <typename Value, typename Mix>
Value sample_channel(const std::vector<double>& times, const std::vector<Value>& values, double t, Mix mix) {
    const size_t k = key_before(times, t);
    if (k + 1 >= times.size() || t <= times[k]) return values[k];
    const double span = times[k + 1] - times[k];
    const Scalar a = span > 0 ? static_cast<Scalar>((t - times[k]) / span) : 0.f;
    return mix(values[k], values[k + 1], a);
}

}  // namespace

std::vector<Transform> Animation::sample(const Skeleton& skeleton, double t) const {
    std::vector<Transform> local = skeleton.rest_local;
    const size_t n = std::min(tracks.size(), local.size());
    for (size_t j = 0; j < n; ++j) {
        const JointTrack& track = tracks[j];
        if (track.empty()) continue;
        // Decompose the rest transform so a missing channel keeps the rest component.
        Eigen::Matrix<Scalar, 3, 3> rotation, scaling;
        local[j].computeRotationScaling(&rotation, &scaling);
        Vec3 translation = local[j].translation();
        Quat q(rotation);
        Vec3 s = scaling.diagonal();
        const auto lerp = [](const Vec3& a, const Vec3& b, Scalar w) -> Vec3 { return a + w * (b - a); };
        if (!track.translations.empty()) translation = sample_channel(track.translation_times, track.translations, t, lerp);
        if (!track.rotations.empty()) {
            q = sample_channel(track.rotation_times, track.rotations, t,
                               [](const Quat& a, const Quat& b, Scalar w) { return a.slerp(w, b); });
        }
        if (!track.scales.empty()) s = sample_channel(track.scale_times, track.scales, t, lerp);
        local[j] = Transform::Identity();
        local[j].translate(translation).rotate(q.normalized()).scale(s);
    }
    return local;
}

MatX3 SkinnedBody::pose(const std::vector<Transform>& local) const {
    MatX3 out(bind_vertices.rows(), 3);
    skin(bind_vertices, weights, skeleton, skeleton.world(local), out);
    return out;
}

}  // namespace pb4u
