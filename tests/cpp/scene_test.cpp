#include <catch2/catch.hpp>

#include "fixtures.hpp"
#include "pb4u/error.hpp"
#include "pb4u/material.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/pins.hpp"
#include "pb4u/scene.hpp"

using namespace pb4u;
using Catch::Matchers::Contains;

namespace {
const std::filesystem::path kAssets = std::filesystem::path(__FILE__).parent_path().parent_path().parent_path() / "assets";

std::filesystem::path scene_file(const std::string& name, const std::string& text) {
    const auto dir = test::temp_dir("scene_" + name);
    std::filesystem::copy_file(kAssets / "shirt.obj", dir / "shirt.obj");
    return test::write_text(dir / "scene.toml", text);
}
}  // namespace

TEST_CASE("the shipped example scene loads", "[scene][toml]") {
    const RunSettings s = load_scene(kAssets / "scene.toml");
    CHECK(s.garment_file.path.filename() == "shirt.obj");
    CHECK(s.garment.num_vertices() == 0);   // named, not yet read
    CHECK(s.material.mu == Approx(23600));
    REQUIRE(s.body_file);
    CHECK(s.body_file->motion == "skeleton");
    CHECK(s.body_file->loop);
    CHECK(s.frames == 200);
    CHECK(s.gravity.y() == Approx(-9.81));
    REQUIRE(s.outputs.size() == 1);
    CHECK(s.outputs[0].filename() == "shirt.pc2");
    CHECK(s.source == kAssets / "scene.toml");
}

TEST_CASE("scene values and pins", "[scene][toml][pins]") {
    const auto path = scene_file("full", R"(
[simulation]
frames = 12
fps = 60
k = 7
solver = "vbd"
vbd_iterations = 8
newton_iterations = 9
substeps = 2
step_filter = false
rigid_shift = false
[garment]
mesh = "shirt.obj"
scale = 0.5
[garment.material]
preset = "denim"
density = 0.5
[[garment.pin]]
indices = [3, 1, 2]
[[garment.pin]]
box = { min = [-1, 1.4, -1], max = [1, 2, 1] }
[environment]
wind = [1, 0, 0.5]
friction = 0
)");
    const RunSettings s = load_scene(path);
    CHECK(s.material.density == Approx(0.5));
    CHECK(s.material.mu == Approx(60000));
    CHECK(s.garment_file.load.scale == Approx(0.5));
    REQUIRE(s.pins.size() == 2);
    CHECK(s.pins[0].indices == std::vector<Index>{3, 1, 2});
    CHECK(s.pins[1].box->first.y() == Approx(1.4));
    CHECK(s.frames == 12);
    CHECK(s.fps == 60.0);
    CHECK(s.options.k == 7);
    CHECK(s.solver == SolverKind::BlockDescent);
    CHECK(s.vbd_iterations == 8);
    CHECK(s.newton_iterations == 9);
    CHECK(s.substeps == 2);
    CHECK_FALSE(s.step_filter);
    CHECK(s.start_search);
    CHECK_FALSE(s.rigid_shift);
    CHECK(RunSettings{}.rigid_shift);
    CHECK(s.refine == -1);
    CHECK(s.wind.z() == Approx(0.5));
    CHECK(s.friction == 0.0);
    CHECK_FALSE(s.body_file);
    CHECK(s.outputs.empty());
}

TEST_CASE("scene text reads like a scene file, relative to the folder it names", "[scene][toml]") {
    const auto path = scene_file("text", "");
    const RunSettings s = load_scene_text("[garment]\nmesh = \"shirt.obj\"\n[simulation]\nframes = 5\n", path);
    CHECK(s.garment_file.path == path.parent_path() / "shirt.obj");
    CHECK(s.frames == 5);
    CHECK_THROWS_WITH(load_scene_text("[garment]\nmesh = \"shirt.obj\"\n[simulation]\nframes = 0\n", path),
                      Contains("'simulation.frames'") && Contains(path.string()) && Contains("line 4"));
}

TEST_CASE("a scene of two garments is refused where it names the second", "[scene][toml][errors]") {
    const auto path = scene_file("two", "[[garment]]\nmesh = \"shirt.obj\"\n[[garment]]\nmesh = \"shirt.obj\"\n");
    CHECK_THROWS_WITH(load_scene(path), Contains("names 2 garments") && Contains("one garment") &&
                                            Contains(path.string()));
}

TEST_CASE("bad scene files name the key and the file", "[scene][toml][errors]") {
    const std::string garment = "[garment]\nmesh = \"shirt.obj\"\n";
    CHECK_THROWS_WITH(load_scene(scene_file("unknown", garment + "colour = \"red\"\n")),
                      Contains("Unknown key 'garment.colour'") && Contains("scene.toml") && Contains("line 3"));
    CHECK_THROWS_WITH(load_scene(scene_file("type", garment + "[simulation]\nframes = \"many\"\n")),
                      Contains("'simulation.frames'") && Contains("must be an integer"));
    CHECK_THROWS_WITH(load_scene(scene_file("vector", garment + "[environment]\ngravity = [0, -9.81]\n")),
                      Contains("'environment.gravity'") && Contains("three numbers"));
    CHECK_THROWS_WITH(load_scene(scene_file("missing", "[garment]\nmesh = \"nope.obj\"\n")),
                      Contains("'garment.mesh'") && Contains("does not exist"));
    CHECK_THROWS_WITH(load_scene(scene_file("required", "[garment]\nscale = 1.0\n")),
                      Contains("'garment.mesh' is missing"));
    CHECK_THROWS_WITH(load_scene(scene_file("syntax", "[garment\nmesh = 1\n")), Contains("not valid TOML (line 1)"));
    CHECK_THROWS_WITH(load_scene(scene_file("material", garment + "material = \"velvet\"\n")),
                      Contains("'garment.material'") && Contains("Unknown material 'velvet'"));
    CHECK_THROWS_WITH(load_scene(scene_file("motion", garment + "[body]\nmesh = \"shirt.obj\"\nmotion = \"fly\"\n")),
                      Contains("'body.motion'"));
    CHECK_THROWS_WITH(load_scene(scene_file("pin", garment + "[[garment.pin]]\nfollow = \"space\"\n")),
                      Contains("exactly one of"));
    CHECK_THROWS_WITH(load_scene(scene_file("follow", garment + "[[garment.pin]]\nloop = \"highest\"\nfollow = \"body\"\n")),
                      Contains("no [body]"));
    CHECK_THROWS_WITH(load_scene(scene_file("k", garment + "[simulation]\nk = -2\n")),
                      Contains("'simulation.k'") && Contains("from 0"));
    CHECK_THROWS_WITH(load_scene(scene_file("nogarment", "[simulation]\nframes = 3\n")), Contains("names no garment"));
    CHECK_THROWS_WITH(load_scene("/no/such/scene.toml"), Contains("does not exist"));
}

TEST_CASE("materials: presets and explicit values", "[material]") {
    CHECK(material_preset("cotton").density == Approx(0.20022));
    CHECK(parse_material("mu=20000,lambda=30000").mu == Approx(20000));
    CHECK(parse_material("leather").bending == Approx(1.3e-3));
    CHECK_THROWS_WITH(parse_material("velvet"), Contains("presets are cotton, denim, leather, silk"));
    CHECK_THROWS_WITH(parse_material("mu=-3"), Contains("positive"));
    CHECK_THROWS_WITH(parse_material("mu=abc"), Contains("not a number"));
    const MaterialRanges r;
    for (const auto& name : material_presets()) {
        const Material m = material_preset(name);
        CHECK(m.mu >= r.mu_min);
        CHECK(m.mu <= r.mu_max);
        CHECK(m.bending >= r.bending_min);
        CHECK(m.bending <= r.bending_max);
        CHECK(m.density >= r.density_min);
        CHECK(m.density <= r.density_max);
    }
}

TEST_CASE("pins by box, loop and index; fixed or carried by the body", "[pins]") {
    const Mesh shirt = load_mesh(kAssets / "shirt.obj");
    const Topology topo = build_topology(shirt.num_vertices(), shirt.faces);
    const auto top = pins_on_loop(topo, shirt.vertices, "highest");
    const auto bottom = pins_on_loop(topo, shirt.vertices, "lowest");
    CHECK(!top.empty());
    double top_y = 0, bottom_y = 0;
    for (Index v : top) top_y += shirt.vertices(v, 1) / static_cast<double>(top.size());
    for (Index v : bottom) bottom_y += shirt.vertices(v, 1) / static_cast<double>(bottom.size());
    CHECK(top_y > bottom_y + 0.4);  // the neckline is above the hem
    CHECK_THROWS_WITH(pins_on_loop(topo, shirt.vertices, "9"), Contains("loop index from 0 to 3"));
    const auto boxed = pins_in_box(shirt.vertices, Vec3(-1, 1.4f, -1), Vec3(1, 2, 1));
    for (Index v : boxed) CHECK(shirt.vertices(v, 1) >= 1.4f);

    MatX3 v;
    MatX3i f;
    test::sphere(0.3, 16, 32, v, f);
    const BodyQuery body(v, f);
    MatX3 garment(3, 3);
    garment << 0.32f, 0, 0, 0, 0.35f, 0, 0, 0, -0.31f;
    const PinSet fixed({0, 2}, garment, PinFollow::Space);
    const PinSet carried({0, 1, 2}, garment, PinFollow::Body, &body);
    // rotate the body a quarter turn about y and lift it
    const Eigen::Matrix3f r = Eigen::AngleAxisf(static_cast<float>(EIGEN_PI / 2), Vec3::UnitY()).toRotationMatrix();
    MatX3 moved = (v * r.transpose()).rowwise() + Eigen::RowVector3f(0, 1, 0);
    MatX3 positions = MatX3::Zero(3, 3);
    carried.apply(positions, &moved, &f);
    for (int i = 0; i < 3; ++i) {
        const Vec3 expected = r * garment.row(i).transpose() + Vec3(0, 1, 0);
        CHECK((positions.row(i).transpose() - expected).norm() < 2e-4f);
    }
    positions.setZero();
    fixed.apply(positions);
    CHECK(positions.row(0) == garment.row(0));
    CHECK(positions.row(1).isZero());
    CHECK(fixed.mask(3).sum() == 2.f);
    CHECK_THROWS_AS(PinSet({7}, garment, PinFollow::Space), Error);
}
