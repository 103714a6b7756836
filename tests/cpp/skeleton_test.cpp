#include <catch2/catch.hpp>

#include <numeric>

#include "fixtures.hpp"
#include "pb4u/error.hpp"
#include "pb4u/motion.hpp"
#include "pb4u/skeleton.hpp"

using namespace pb4u;

namespace {

/// Two joints: a root at the origin and an "elbow" at x = 1, holding a bar of 4 vertices beyond it.
Skeleton two_joints() {
    Skeleton s;
    s.names = {"root", "elbow"};
    s.parents = {-1, 0};
    s.rest_local = {Transform::Identity(), Transform(Eigen::Translation<Scalar, 3>(1, 0, 0))};
    s.inverse_bind = {Transform::Identity(), Transform(Eigen::Translation<Scalar, 3>(-1, 0, 0))};
    return s;
}

}  // namespace

TEST_CASE("skinning reproduces the rest mesh and moves a rigid limb rigidly", "[skeleton][skinning]") {
    const Skeleton s = two_joints();
    MatX3 bar(4, 3);
    bar << 1.2f, 0, 0, 1.5f, 0.1f, 0, 1.8f, 0, 0.1f, 2.0f, -0.1f, 0;
    SkinWeights w;
    w.joints.setZero(4, 4);
    w.weights.setZero(4, 4);
    w.joints.col(0).setConstant(1);
    w.weights.col(0).setOnes();
    MatX3 out(4, 3);
    skin(bar, w, s, s.world(s.rest_local), out);
    CHECK((out - bar).norm() < 1e-6f);

    std::vector<Transform> local = s.rest_local;
    local[1].rotate(Eigen::AngleAxis<Scalar>(0.7f, Vec3::UnitZ()));
    skin(bar, w, s, s.world(local), out);
    for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 4; ++j)
            CHECK((out.row(i) - out.row(j)).norm() == Approx((bar.row(i) - bar.row(j)).norm()).margin(1e-6));
    CHECK((out.row(0) - bar.row(0)).norm() > 0.1f);
    CHECK(Vec3(out.row(0).transpose() - Vec3(1, 0, 0)).norm() == Approx(0.2).margin(1e-6));  // about the elbow
}

TEST_CASE("animation channels interpolate and clamp", "[skeleton][animation]") {
    const Skeleton s = two_joints();
    Animation a;
    a.duration = 1.0;
    a.tracks.resize(2);
    a.tracks[1].translation_times = {0.0, 1.0};
    a.tracks[1].translations = {Vec3(1, 0, 0), Vec3(3, 0, 0)};
    a.tracks[1].rotation_times = {0.0, 1.0};
    a.tracks[1].rotations = {Quat::Identity(), Quat(Eigen::AngleAxis<Scalar>(1.0f, Vec3::UnitY()))};
    const auto mid = a.sample(s, 0.5);
    CHECK(mid[1].translation().x() == Approx(2.0));
    CHECK(Eigen::AngleAxis<Scalar>(mid[1].rotation()).angle() == Approx(0.5));
    CHECK(a.sample(s, 7.0)[1].translation().x() == Approx(3.0));
    CHECK(a.sample(s, -1.0)[1].translation().x() == Approx(1.0));
    CHECK(a.sample(s, 0.5)[0].isApprox(Transform::Identity()));  // no track: rest pose
}

TEST_CASE("CesiumMan's skinned walk moves its feet", "[skeleton][gltf][data]") {
    const auto dir = test::shared_data();
    if (dir.empty()) {
        WARN("skipped: ../shared/data is absent");
        return;
    }
    auto body = std::make_shared<SkinnedBody>(load_skinned_body(dir / "cesiumman" / "CesiumMan.glb"));
    CHECK(body->mesh.num_vertices() == 2338);
    CHECK(body->mesh.num_faces() == 4672);
    REQUIRE(body->animations.size() == 1);
    CHECK(body->animations[0].duration == Approx(2.0).margin(0.05));
    int bones = 0;
    for (const Transform& t : body->skeleton.inverse_bind) bones += t.isApprox(Transform::Identity()) ? 0 : 1;
    CHECK(bones >= 18);
    const SkeletalMotion walk(body, body->animations[0], true);
    // the lowest vertices of the rest pose are the feet
    std::vector<Index> order(static_cast<size_t>(body->mesh.num_vertices()));
    std::iota(order.begin(), order.end(), 0);
    std::sort(order.begin(), order.end(), [&](Index a, Index b) { return body->mesh.vertices(a, 1) < body->mesh.vertices(b, 1); });
    MatX3 p(walk.num_vertices(), 3);
    double lo = 1e9, hi = -1e9, fastest = 0.0;
    MatX3 previous(walk.num_vertices(), 3);
    walk.positions(0.0, previous);
    for (int f = 1; f <= 60; ++f) {
        walk.positions(f / 30.0, p);
        for (int k = 0; k < 50; ++k) {
            lo = std::min(lo, double(p(order[static_cast<size_t>(k)], 2)));
            hi = std::max(hi, double(p(order[static_cast<size_t>(k)], 2)));
        }
        fastest = std::max(fastest, double((p - previous).rowwise().norm().maxCoeff()) * 30.0);
        previous = p;
    }
    CHECK(hi - lo > 0.3);                       // a foot swings through a stride
    CHECK(fastest == Approx(2.6).margin(0.5));  // the data README: about 2.6 m/s
}

TEST_CASE("procedural motions of the mannequin", "[skeleton][procedural]") {
    const std::filesystem::path glb = std::filesystem::path(__FILE__).parent_path().parent_path().parent_path() /
                                      "assets" / "body.glb";
    auto body = std::make_shared<SkinnedBody>(load_skinned_body(glb));
    for (const auto kind : {MotionKind::Walk, MotionKind::ArmRaise, MotionKind::TorsoTwist, MotionKind::Squat,
                            MotionKind::Jump, MotionKind::Spin}) {
        INFO(motion_name(kind));
        const MotionParams params = random_motion_params(kind, 3);
        CHECK(params.duration >= 1.5);
        CHECK(params.duration <= 3.0);
        const SkeletalMotion motion(body, procedural_motion(body->skeleton, params));
        MatX3 start(motion.num_vertices(), 3), later(motion.num_vertices(), 3);
        motion.positions(0.0, start);
        CHECK((start - body->mesh.vertices).rowwise().norm().maxCoeff() < 1e-4f);  // starts at rest
        double moved = 0.0;
        for (double t = 0.1; t <= params.duration; t += 0.1) {
            motion.positions(t, later);
            REQUIRE(later.allFinite());
            moved = std::max(moved, double((later - start).rowwise().norm().maxCoeff()));
        }
        CHECK(moved > 0.05);
        CHECK(parse_motion(motion_name(kind)) == kind);
    }
    CHECK_THROWS_WITH(parse_motion("moonwalk"), Catch::Matchers::Contains("walk, arm_raise"));
    // the same seed gives the same motion
    CHECK(random_motion_params(MotionKind::Walk, 9).period == random_motion_params(MotionKind::Walk, 9).period);
    CHECK(random_motion_params(MotionKind::Walk, 9).period != random_motion_params(MotionKind::Walk, 10).period);
}

TEST_CASE("sequences are resampled in time", "[motion][sequence]") {
    std::vector<MatX3> frames(3, MatX3::Zero(2, 3));
    frames[1].col(0).setConstant(1.f);
    frames[2].col(0).setConstant(3.f);
    const SequenceMotion seq(frames, 10.0);  // 10 fps: frames at 0, 0.1, 0.2 s
    MatX3 p(2, 3);
    seq.positions(0.05, p);
    CHECK(p(0, 0) == Approx(0.5));
    seq.positions(1.0 / 30.0 * 4.5, p);     // 0.15 s, between frames 1 and 2
    CHECK(p(1, 0) == Approx(2.0));
    seq.positions(5.0, p);
    CHECK(p(0, 0) == Approx(3.0));
    CHECK(seq.velocities(0.05, 0.02)(0, 0) == Approx(10.0));
    const SequenceMotion looped(frames, 10.0, true);
    looped.positions(0.25, p);
    CHECK(p(0, 0) == Approx(0.5));
    CHECK_THROWS_AS(SequenceMotion({MatX3::Zero(2, 3), MatX3::Zero(3, 3)}, 30.0), Error);
    CHECK(StaticMotion(frames[1]).is_static());
}

TEST_CASE("PC2 and OBJ sequences round-trip", "[motion][io][pc2][obj-sequence]") {
    const auto dir = test::temp_dir("sequences");
    MatX3 v;
    MatX3i f;
    test::grid(3, 1.0, v, f);
    std::vector<MatX3> frames;
    for (int k = 0; k < 5; ++k) frames.push_back(v * static_cast<Scalar>(1.0 + 0.1 * k));
    write_pc2(dir / "body.pc2", frames, 1.0, 1.0);
    const PointCache cache = read_pc2(dir / "body.pc2");
    REQUIRE(cache.frames.size() == 5);
    CHECK(cache.start_frame == 1.0);
    for (int k = 0; k < 5; ++k) CHECK(cache.frames[static_cast<size_t>(k)] == frames[static_cast<size_t>(k)]);
    CHECK(std::filesystem::file_size(dir / "body.pc2") == 32 + 5 * 16 * 12);

    write_obj_sequence((dir / "frame_####.obj").string(), frames, f);
    CHECK(std::filesystem::exists(dir / "frame_0004.obj"));
    const std::vector<MatX3> back = read_obj_sequence((dir / "frame_####.obj").string());
    REQUIRE(back.size() == 5);
    for (int k = 0; k < 5; ++k) CHECK(back[static_cast<size_t>(k)] == frames[static_cast<size_t>(k)]);

    const auto motion = load_mesh_sequence((dir / "body.pc2").string(), 16, 30.0);
    CHECK(motion->duration() == Approx(4.0 / 30.0));
    CHECK_THROWS_WITH(load_mesh_sequence((dir / "body.pc2").string(), 17, 30.0), Catch::Matchers::Contains("vertex order"));

    // a truncated cache is refused with a sentence
    std::filesystem::resize_file(dir / "body.pc2", 32 + 100);
    CHECK_THROWS_WITH(read_pc2(dir / "body.pc2"), Catch::Matchers::Contains("truncated"));
    test::write_text(dir / "bad.pc2", "not a cache at all, not at all");
    CHECK_THROWS_WITH(read_pc2(dir / "bad.pc2"), Catch::Matchers::Contains("POINTCACHE2"));
}
