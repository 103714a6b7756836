// Procedural motions of the mannequin: joint rotations as smooth functions of time.
#include <cmath>
#include <functional>
#include <map>
#include <random>

#include "pb4u/error.hpp"
#include "pb4u/motion.hpp"

namespace pb4u {
namespace {

constexpr double kPi = 3.14159265358979323846;

const std::map<MotionKind, std::string>& motion_names() {
    static const std::map<MotionKind, std::string> names{
        {MotionKind::Walk, "walk"},   {MotionKind::ArmRaise, "arm_raise"}, {MotionKind::TorsoTwist, "torso_twist"},
        {MotionKind::Squat, "squat"}, {MotionKind::Jump, "jump"},          {MotionKind::Spin, "spin"}};
    return names;
}

double smoothstep(double x) {
    x = std::clamp(x, 0.0, 1.0);
    return x * x * (3.0 - 2.0 * x);
}

/// Joint rotations (about world-aligned local axes: x right-to-left, y up, z forward) and a root
/// offset at one instant.
struct Pose {
    std::map<std::string, Vec3> euler;  ///< radians about x, then y, then z
    Vec3 root_offset = Vec3::Zero();    ///< metres, added to the pelvis translation
    double root_yaw = 0.0;              ///< radians about y, at the pelvis

    void add(const std::string& joint, const Vec3& v) { euler.try_emplace(joint, Vec3::Zero()).first->second += v; }
};

using PoseFunction = std::function<Pose(double t)>;

void legs(Pose& p, const char* side, double hip, double knee, double ankle) {
    p.add(std::string("hip_") + side, Vec3(static_cast<Scalar>(-hip), 0, 0));
    p.add(std::string("knee_") + side, Vec3(static_cast<Scalar>(knee), 0, 0));
    p.add(std::string("ankle_") + side, Vec3(static_cast<Scalar>(-ankle), 0, 0));
}

PoseFunction walk(const MotionParams& m) {
    return [m](double t) {
        Pose p;
        const double phase = 2 * kPi * t / m.period, a = m.amplitude * smoothstep(t / m.ramp);
        const double s = std::sin(phase);
        legs(p, "l", 0.45 * a * s, 0.7 * a * std::max(0.0, std::sin(phase - kPi / 3)), 0.1 * a * s);
        legs(p, "r", -0.45 * a * s, 0.7 * a * std::max(0.0, std::sin(phase + 2 * kPi / 3)), -0.1 * a * s);
        p.euler["shoulder_l"] = Vec3(static_cast<Scalar>(-0.35 * a * s), 0, 0);
        p.euler["shoulder_r"] = Vec3(static_cast<Scalar>(0.35 * a * s), 0, 0);
        p.euler["elbow_l"] = Vec3(static_cast<Scalar>(-0.25 * a), 0, 0);
        p.euler["elbow_r"] = Vec3(static_cast<Scalar>(-0.25 * a), 0, 0);
        p.euler["pelvis"] = Vec3(0, static_cast<Scalar>(0.08 * a * s), 0);
        p.euler["chest"] = Vec3(0, static_cast<Scalar>(-0.12 * a * s), 0);
        p.root_offset.y() = static_cast<Scalar>(0.012 * a * std::cos(2 * phase));
        return p;
    };
}

PoseFunction arm_raise(const MotionParams& m) {
    return [m](double t) {
        Pose p;
        const double angle = m.raise_angle * 0.5 * (1.0 - std::cos(2 * kPi * std::clamp(t / m.duration, 0.0, 1.0)));
        p.euler["shoulder_l"] = Vec3(0, 0, static_cast<Scalar>(angle));
        p.euler["shoulder_r"] = Vec3(0, 0, static_cast<Scalar>(-angle * (0.6 + 0.4 * m.amplitude)));
        p.euler["elbow_l"] = Vec3(static_cast<Scalar>(-0.3 * angle / m.raise_angle), 0, 0);
        return p;
    };
}

PoseFunction torso_twist(const MotionParams& m) {
    return [m](double t) {
        Pose p;
        const double a = 0.35 * m.amplitude * smoothstep(t / m.ramp) * std::sin(2 * kPi * t / m.period);
        p.euler["spine"] = Vec3(0, static_cast<Scalar>(a), 0);
        p.euler["chest"] = Vec3(0, static_cast<Scalar>(a), 0);
        p.euler["neck"] = Vec3(0, static_cast<Scalar>(0.5 * a), 0);
        return p;
    };
}

/// Knee-bend depth 0..1 as a pelvis drop for the mannequin's leg lengths (thigh 0.43, shin 0.42 m).
void crouch(Pose& p, double depth) {
    const double bend = 1.1 * depth;
    legs(p, "l", bend, 2 * bend, bend);
    legs(p, "r", bend, 2 * bend, bend);
    p.root_offset.y() += static_cast<Scalar>(-(0.43 + 0.42) * (1.0 - std::cos(bend)));
    p.add("spine", Vec3(static_cast<Scalar>(0.3 * bend), 0, 0));
    p.add("shoulder_l", Vec3(static_cast<Scalar>(-0.9 * depth), 0, 0));
    p.add("shoulder_r", Vec3(static_cast<Scalar>(-0.9 * depth), 0, 0));
}

PoseFunction squat(const MotionParams& m) {
    return [m](double t) {
        Pose p;
        crouch(p, m.amplitude * 0.5 * (1.0 - std::cos(2 * kPi * t / m.period)));
        return p;
    };
}

PoseFunction jump(const MotionParams& m) {
    const double flight = 2.0 * std::sqrt(2.0 * m.jump_height / 9.81);
    const double prepare = 0.35, land = prepare + flight;
    return [m, flight, prepare, land](double t) {
        Pose p;
        if (t < prepare) {
            crouch(p, 0.5 * m.amplitude * std::sin(kPi * t / prepare));
        } else if (t < land) {
            const double s = (t - prepare) / flight;
            p.root_offset.y() = static_cast<Scalar>(4.0 * m.jump_height * s * (1.0 - s));
            legs(p, "l", 0.2 * std::sin(kPi * s), 0.4 * std::sin(kPi * s), 0);
            legs(p, "r", 0.2 * std::sin(kPi * s), 0.4 * std::sin(kPi * s), 0);
        } else {
            crouch(p, 0.4 * m.amplitude * std::max(0.0, std::sin(kPi * std::min(1.0, (t - land) / 0.4))));
        }
        return p;
    };
}

PoseFunction spin(const MotionParams& m) {
    return [m](double t) {
        Pose p;
        const double w = 2 * kPi * m.turns_per_second;
        p.root_yaw = t < m.ramp ? w * t * t / (2 * m.ramp) : w * (t - 0.5 * m.ramp);
        const double out = 0.3 * smoothstep(t / m.ramp);
        p.euler["shoulder_l"] = Vec3(0, 0, static_cast<Scalar>(out));
        p.euler["shoulder_r"] = Vec3(0, 0, static_cast<Scalar>(-out));
        return p;
    };
}

PoseFunction pose_function(const MotionParams& m) {
    switch (m.kind) {
        case MotionKind::Walk: return walk(m);
        case MotionKind::ArmRaise: return arm_raise(m);
        case MotionKind::TorsoTwist: return torso_twist(m);
        case MotionKind::Squat: return squat(m);
        case MotionKind::Jump: return jump(m);
        case MotionKind::Spin: return spin(m);
    }
    fail("Unknown motion kind.");
}

Quat euler_xyz(const Vec3& e) {
    return Quat(Eigen::AngleAxis<Scalar>(e.z(), Vec3::UnitZ()) * Eigen::AngleAxis<Scalar>(e.y(), Vec3::UnitY()) *
                Eigen::AngleAxis<Scalar>(e.x(), Vec3::UnitX()));
}

}  // namespace

std::vector<std::string> procedural_motion_names() {
    std::vector<std::string> out;
    for (const auto& [kind, name] : motion_names()) out.push_back(name);
    return out;
}

std::string motion_name(MotionKind kind) { return motion_names().at(kind); }

MotionKind parse_motion(const std::string& name) {
    std::string valid;
    for (const auto& [kind, n] : motion_names()) {
        if (n == name) return kind;
        valid += (valid.empty() ? "" : ", ") + n;
    }
    fail("Unknown body motion '", name, "'; the procedural motions are ", valid, ".");
}

MotionParams random_motion_params(MotionKind kind, std::uint64_t seed) {
    std::mt19937_64 rng(seed);
    const auto uniform = [&](double lo, double hi) { return std::uniform_real_distribution<double>(lo, hi)(rng); };
    MotionParams m;
    m.kind = kind;
    m.duration = uniform(1.5, 3.0);
    m.period = uniform(0.8, 1.6);
    m.amplitude = uniform(0.6, 1.2);
    m.raise_angle = uniform(0.8, 2.2);
    m.turns_per_second = uniform(0.2, 1.0);
    m.jump_height = uniform(0.05, 0.25);
    m.ramp = uniform(0.2, 0.5);
    return m;
}

Animation procedural_motion(const Skeleton& skeleton, const MotionParams& params, double key_rate) {
    PB4U_CHECK(params.duration > 0.0 && params.period > 0.0 && params.ramp > 0.0 && key_rate > 0.0,
               "A procedural motion needs a positive duration, period, ramp and key rate.");
    const Index pelvis = skeleton.joint("pelvis");
    const PoseFunction pose = pose_function(params);
    Animation anim;
    anim.name = motion_name(params.kind);
    anim.duration = params.duration;
    anim.tracks.resize(skeleton.names.size());
    const int keys = static_cast<int>(std::ceil(params.duration * key_rate)) + 1;
    for (int k = 0; k < keys; ++k) {
        const double t = std::min(params.duration, k / key_rate);
        const Pose p = pose(t);
        for (const auto& [name, euler] : p.euler) {
            const Index j = skeleton.joint(name);
            if (j == pelvis) continue;  // the root gets its yaw and offset below
            JointTrack& track = anim.tracks[static_cast<size_t>(j)];
            track.rotation_times.push_back(t);
            track.rotations.push_back(Quat(skeleton.rest_local[static_cast<size_t>(j)].rotation()) * euler_xyz(euler));
        }
        const auto pelvis_euler = p.euler.find("pelvis");
        const Vec3 euler = pelvis_euler == p.euler.end() ? Vec3::Zero() : pelvis_euler->second;
        JointTrack& root = anim.tracks[static_cast<size_t>(pelvis)];
        const Transform& rest = skeleton.rest_local[static_cast<size_t>(pelvis)];
        root.translation_times.push_back(t);
        root.translations.push_back(rest.translation() + p.root_offset);
        root.rotation_times.push_back(t);
        root.rotations.push_back(Quat(Eigen::AngleAxis<Scalar>(static_cast<Scalar>(p.root_yaw), Vec3::UnitY())) *
                                 Quat(rest.rotation()) * euler_xyz(euler));
    }
    return anim;
}

}  // namespace pb4u
