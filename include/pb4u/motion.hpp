#pragma once
/// Body motion: a static body, a mesh sequence (OBJ sequence or PC2 point cache), a skeletal
/// animation (from the body file or procedural), sampled at any time and resampled to the
/// simulation's frame rate; and the body's velocity anywhere on its surface.
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "pb4u/skeleton.hpp"
#include "pb4u/types.hpp"

namespace pb4u {

/// Where the body is at any time t (seconds).
class BodyMotion {
public:
    virtual ~BodyMotion() = default;
    /// Number of body vertices.
    virtual Index num_vertices() const = 0;
    /// Length of the motion in seconds (0 for a static body); times past it hold the last pose
    /// unless the motion loops.
    virtual double duration() const = 0;
    /// Writes the (V×3) body positions at time t.
    virtual void positions(double t, Eigen::Ref<MatX3> out) const = 0;
    /// True when positions never change (a static body: one spatial index, built once).
    virtual bool is_static() const { return false; }
    /// (V×3) per-vertex velocity in m/s at t, by a central difference over `dt` seconds.
    MatX3 velocities(double t, double dt) const;
};

/// A body that does not move.
class StaticMotion final : public BodyMotion {
public:
    explicit StaticMotion(MatX3 vertices) : vertices_(std::move(vertices)) {}
    Index num_vertices() const override { return static_cast<Index>(vertices_.rows()); }
    double duration() const override { return 0.0; }
    void positions(double, Eigen::Ref<MatX3> out) const override { out = vertices_; }
    bool is_static() const override { return true; }

private:
    MatX3 vertices_;
};

/// Frames of positions at a fixed frame rate, linearly interpolated in time.
class SequenceMotion final : public BodyMotion {
public:
    /// `frames`: F frames of (V×3) positions; `fps`: their frame rate; `loop`: wrap past the end.
    SequenceMotion(std::vector<MatX3> frames, double fps, bool loop = false);
    Index num_vertices() const override { return static_cast<Index>(frames_.front().rows()); }
    double duration() const override { return static_cast<double>(frames_.size() - 1) / fps_; }
    void positions(double t, Eigen::Ref<MatX3> out) const override;
    const std::vector<MatX3>& frames() const { return frames_; }
    double fps() const { return fps_; }

private:
    std::vector<MatX3> frames_;
    double fps_;
    bool loop_;
};

/// A skinned body driven by an animation of its skeleton.
class SkeletalMotion final : public BodyMotion {
public:
    SkeletalMotion(std::shared_ptr<const SkinnedBody> body, Animation animation, bool loop = false);
    Index num_vertices() const override { return body_->mesh.num_vertices(); }
    double duration() const override { return animation_.duration; }
    void positions(double t, Eigen::Ref<MatX3> out) const override;
    const Animation& animation() const { return animation_; }

private:
    std::shared_ptr<const SkinnedBody> body_;
    Animation animation_;
    bool loop_;
};

/// Procedural motions of the mannequin's skeleton (joint names as in pb4u.assets.mannequin).
enum class MotionKind { Walk, ArmRaise, TorsoTwist, Squat, Jump, Spin };

/// Parameters of a procedural motion; random_motion_params draws them within the stated ranges.
struct MotionParams {
    MotionKind kind = MotionKind::Walk;
    double duration = 2.0;      ///< seconds, [1.5, 3]
    double period = 1.1;        ///< seconds per cycle (walk stride, twist, squat), [0.8, 1.6]
    double amplitude = 1.0;     ///< scale of the joint angles, [0.6, 1.2]
    double raise_angle = 1.6;   ///< arm raise: radians above the A-pose, [0.8, 2.2]
    double turns_per_second = 0.5;  ///< spin: [0.2, 1.0]
    double jump_height = 0.15;  ///< metres, [0.05, 0.25]
    double ramp = 0.3;          ///< seconds to blend in from the rest pose, [0.2, 0.5]
};

/// Returns the name of a motion kind ("walk", "arm_raise", "torso_twist", "squat", "jump", "spin").
std::string motion_name(MotionKind kind);
/// Parses a motion name; throws pb4u::Error listing the valid names.
MotionKind parse_motion(const std::string& name);
/// The names parse_motion accepts, in MotionKind's order.
std::vector<std::string> procedural_motion_names();
/// Draws parameters for `kind` within the documented ranges, deterministically from `seed`.
MotionParams random_motion_params(MotionKind kind, std::uint64_t seed);
/// Builds a keyframed animation (keys at `key_rate` Hz) of a mannequin-named skeleton.
Animation procedural_motion(const Skeleton& skeleton, const MotionParams& params, double key_rate = 60.0);

/// PC2 point cache (Blender's Mesh Cache modifier): header "POINTCACHE2", version 1, points,
/// start frame, sample rate, samples; then float32 xyz.
struct PointCache {
    std::vector<MatX3> frames;
    double start_frame = 0.0;
    double sample_rate = 1.0;   ///< frames per sample
};
/// Reads a PC2 file; throws pb4u::Error for a wrong header or a truncated file.
PointCache read_pc2(const std::filesystem::path& path);
/// Writes a PC2 file whole or not at all.
void write_pc2(const std::filesystem::path& path, const std::vector<MatX3>& frames, double start_frame = 0.0,
               double sample_rate = 1.0);

/// Files of an OBJ sequence: `pattern` is either a folder (its .obj files in name order) or a
/// name with a run of '#' for the frame number (frames counted from `first`).
std::vector<std::filesystem::path> obj_sequence_files(const std::string& pattern, int first = 0);
/// The file of frame `frame` of an OBJ sequence `pattern` (a name with a run of '#').
std::filesystem::path obj_sequence_path(const std::string& pattern, int frame);
/// Reads an OBJ sequence; every frame must have the first frame's vertex count.
std::vector<MatX3> read_obj_sequence(const std::string& pattern);
/// Writes frames as an OBJ sequence (`pattern` with '#' run, e.g. "out/frame_####.obj").
void write_obj_sequence(const std::string& pattern, const std::vector<MatX3>& frames, ConstRef<MatX3i> faces,
                        int first = 0);

/// Loads a body motion from a file: a PC2 cache or an OBJ sequence over `body`'s topology.
std::unique_ptr<BodyMotion> load_mesh_sequence(const std::string& path, Index body_vertices, double fps,
                                               bool loop = false);

}  // namespace pb4u
