#include "pb4u/motion.hpp"

#include <cmath>

#include "pb4u/error.hpp"

namespace pb4u {

MatX3 BodyMotion::velocities(double t, double dt) const {
    PB4U_CHECK(dt > 0.0, "The velocity time step must be positive.");
    MatX3 before(num_vertices(), 3), after(num_vertices(), 3);
    const double t0 = std::max(0.0, t - 0.5 * dt);
    positions(t0, before);
    positions(t0 + dt, after);
    return (after - before) / static_cast<Scalar>(dt);
}

SequenceMotion::SequenceMotion(std::vector<MatX3> frames, double fps, bool loop)
    : frames_(std::move(frames)), fps_(fps), loop_(loop) {
    PB4U_CHECK(!frames_.empty(), "A body sequence needs at least one frame.");
    PB4U_CHECK(fps_ > 0.0 && std::isfinite(fps_), "A body sequence needs a positive frame rate, not ", fps_, ".");
    for (size_t f = 0; f < frames_.size(); ++f) {
        PB4U_CHECK(frames_[f].rows() == frames_[0].rows(), "Frame ", f, " of the body sequence has ",
                   frames_[f].rows(), " vertices; the first has ", frames_[0].rows(), ".");
        PB4U_CHECK(frames_[f].allFinite(), "Frame ", f, " of the body sequence has a non-finite position.");
    }
}

void SequenceMotion::positions(double t, Eigen::Ref<MatX3> out) const {
    const double last = static_cast<double>(frames_.size() - 1);
    double x = std::max(0.0, t * fps_);
    if (loop_ && last > 0.0) x = std::fmod(x, last);
    x = std::min(x, last);
    const size_t k = static_cast<size_t>(std::floor(x));
    const Scalar w = static_cast<Scalar>(x - static_cast<double>(k));
    if (k + 1 >= frames_.size() || w == 0.f) {
        out = frames_[k];
    } else {
        out = (1.f - w) * frames_[k] + w * frames_[k + 1];
    }
}

SkeletalMotion::SkeletalMotion(std::shared_ptr<const SkinnedBody> body, Animation animation, bool loop)
    : body_(std::move(body)), animation_(std::move(animation)), loop_(loop) {
    PB4U_CHECK(body_ != nullptr, "A skeletal motion needs a body.");
    PB4U_CHECK(animation_.tracks.size() == body_->skeleton.names.size(),
               "The animation '", animation_.name, "' has ", animation_.tracks.size(), " tracks for a skeleton of ",
               body_->skeleton.names.size(), " joints.");
}

void SkeletalMotion::positions(double t, Eigen::Ref<MatX3> out) const {
    double time = std::max(0.0, t);
    if (loop_ && animation_.duration > 0.0) time = std::fmod(time, animation_.duration);
    skin(body_->bind_vertices, body_->weights, body_->skeleton,
         body_->skeleton.world(animation_.sample(body_->skeleton, time)), out);
}

}  // namespace pb4u
