#include <catch2/catch.hpp>
#include <algorithm>
#include <cstring>
#include <fstream>

#include "fixtures.hpp"
#include "pb4u/error.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/topology.hpp"

using namespace pb4u;
using Catch::Matchers::Contains;

namespace {
std::filesystem::path fixture(const std::string& name) {
    return std::filesystem::path(__FILE__).parent_path().parent_path() / "data" / name;
}
}  // namespace

TEST_CASE("OBJ round trip keeps every vertex and triangle", "[mesh][io][obj]") {
    MatX3 v;
    MatX3i f;
    test::grid(7, 0.3, v, f);
    const auto path = test::temp_dir("obj_round_trip") / "grid.obj";
    save_obj(path, v, f);
    const Mesh m = load_mesh(path);
    REQUIRE(m.num_vertices() == v.rows());
    REQUIRE(m.num_faces() == f.rows());
    CHECK(m.vertices == v);
    CHECK(m.faces == f);
    CHECK(m.report.welded_vertices == 0);
    CHECK(m.source == path.string());
}

TEST_CASE("welding merges duplicates in first-occurrence order", "[mesh][weld]") {
    const Mesh welded = load_mesh(fixture("two_pieces.obj"));
    CHECK(welded.num_vertices() == 8);
    CHECK(welded.num_faces() == 4);
    CHECK(welded.report.welded_vertices == 1);
    CHECK(welded.report.isolated_vertices == 0);
    CHECK(welded.source_to_vertex[8] == 5);  // file vertex 9 became vertex 6 (1-based)

    LoadOptions raw;
    raw.weld = false;
    const Mesh kept = load_mesh(fixture("two_pieces.obj"), raw);
    CHECK(kept.num_vertices() == 9);
    CHECK(kept.report.isolated_vertices == 1);
}

TEST_CASE("welding respects its tolerance", "[mesh][weld]") {
    MatX3 v(4, 3);
    v << 0, 0, 0, 1, 0, 0, 1e-7f, 0, 0, 0.5f, 0, 0;
    Index count = 0;
    VecXi map = weld_map(v, 1e-6, count);
    CHECK(count == 3);
    CHECK(map[2] == map[0]);
    map = weld_map(v, 0.0, count);
    CHECK(count == 4);
    map = weld_map(v, 0.6, count);  // greedy: 0, 1e-7 and 0.5 join vertex 0; 1.0 is too far from it
    CHECK(count == 2);
}

TEST_CASE("unit scale and up axis are applied", "[mesh][io][units]") {
    const auto dir = test::temp_dir("units");
    const auto path = test::write_text(dir / "tri.obj", "v 0 0 0\nv 100 0 0\nv 0 0 100\nf 1 2 3\n");
    LoadOptions opt;
    opt.scale = 0.01;
    opt.up = UpAxis::Z;
    const Mesh m = load_mesh(path, opt);
    CHECK(m.vertices(1, 0) == Approx(1.0));
    CHECK(m.vertices(2, 1) == Approx(1.0));  // file z became y
    CHECK(m.vertices(2, 2) == Approx(0.0));
}

TEST_CASE("degenerate triangles and isolated vertices are counted, not fatal", "[mesh][degenerate]") {
    const auto dir = test::temp_dir("degenerate");
    // Triangle 2 has zero area (collinear), triangle 3 repeats a corner, vertex 6 is used by nothing.
    const auto path = test::write_text(dir / "bad.obj",
                                       "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nv 3 0 0\nv 5 5 5\n"
                                       "f 1 2 3\nf 2 4 5\nf 1 1 2\n");
    const Mesh m = load_mesh(path);
    CHECK(m.num_faces() == 2);
    CHECK(m.report.collapsed_faces == 1);
    CHECK(m.report.degenerate_faces == 1);
    CHECK(m.report.isolated_vertices == 1);
    const Topology t = build_topology(m.num_vertices(), m.faces);
    const RestGeometry g = rest_geometry(m.vertices, t, 0.2);
    CHECK(g.degenerate_faces == 1);
    CHECK(g.vertex_normals.allFinite());
    CHECK(g.vertex_masses.allFinite());
    CHECK(g.vertex_masses[5] == 0.0f);
}

TEST_CASE("bad mesh files get a sentence", "[mesh][io][errors]") {
    const auto dir = test::temp_dir("errors");
    CHECK_THROWS_WITH(load_mesh(dir / "missing.obj"), Contains("does not exist"));
    CHECK_THROWS_WITH(load_mesh(dir), Contains("not a mesh file"));
    CHECK_THROWS_WITH(load_mesh(test::write_text(dir / "mesh.xyz", "1 2 3\n")), Contains("is not supported"));
    CHECK_THROWS_WITH(load_mesh(test::write_text(dir / "empty.obj", "")), Contains("no vertices"));
    CHECK_THROWS_WITH(load_mesh(test::write_text(dir / "points.obj", "v 0 0 0\nv 1 0 0\n")),
                      Contains("no triangles"));
    CHECK_THROWS_WITH(load_mesh(test::write_text(dir / "range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")),
                      Contains("vertex index"));
    CHECK_THROWS_WITH(load_mesh(test::write_text(dir / "nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")),
                      Contains("non-finite"));
    CHECK_THROWS_WITH(load_mesh(test::write_text(dir / "junk.ply", "this is not a ply file\n")),
                      Contains("does not start with 'ply'"));
    CHECK_THROWS_AS(load_mesh(test::write_text(dir / "junk.glb", "glTF\x02")), Error);
}

TEST_CASE("malformed PLY files are refused with a sentence", "[mesh][io][errors][fuzz]") {
    // the shapes of the files on which assimp's PLY reader looped without end, aborted or read out of
    // bounds (tools/fuzz.sh), and on which pb4u's own reader must refuse instead
    const auto dir = test::temp_dir("ply");
    const std::string start = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n";
    const std::string body = "0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 0 1 2\n3 1 3 2\n";
    const std::pair<std::string, const char*> cases[] = {
        {start + "property float z\nelement face 2\nproperty list 2\nend_header\n" + body, "'property' needs"},
        {"ply\nformat ascii ].0\nelement vertex 4\nend_header\n" + body, "'format' must be"},
        {start + "property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_head#r\n" + body,
         "unknown keyword 'end_head#r'"},
        {start + "property float z\nelement face 2\nproperty list uchar int vertex_indices\n" + body, "unknown keyword '0'"},
        {start + "property float z\nelement face 2\nproperty list uchar int vertex_indices\n", "no 'end_header'"},
        {start + "property float z\nelement face 2000000\nproperty list uchar int vertex_indices\nend_header\n" + body,
         "truncated"},
        {"ply\nformat ascii 1.0\nproperty float x\nend_header\n", "before any element"},
        // on which assimp aborted: bytes in the ASCII data
        {start + "property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
                 "0 0 0\n1 0 0\n0 1 0\n1 1 0\xf6\xcc\xdf 0 0\n0 2",
         "needs a number"},
        // on which assimp read out of bounds: faces naming vertices that do not exist
        {start + "property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
                 "0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 0 1 4\n3 1 3 2\n",
         "vertex index 4"},
        {start + "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
                 "0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 0 -1 2\n",
         "vertex index -1"},
        {start + "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
                 "0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 0 1.5 2\n",
         "whole number"},
        {start + "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
                 "0 0 0\n1 0 0\n0 1 0\n1 1 0\n200 0 1 2\n",
         "truncated"},
        {start + "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0\n1 0\n0 1\n1 1\n3 0 1 2\n",
         "no scalar property 'z'"},
        {start + "property float z\nelement face 1\nproperty list uchar int corners\nend_header\n" + body,
         "no 'vertex_indices' list"},
    };
    int n = 0;
    for (const auto& [text, phrase] : cases) {
        INFO(text);
        CHECK_THROWS_WITH(load_mesh(test::write_text(dir / ("bad" + std::to_string(n++) + ".ply"), text)), Contains(phrase));
    }
    const Mesh ok = load_mesh(test::write_text(dir / "good.ply",
                                               start + "property float z\nelement face 2\nproperty list uchar int "
                                                       "vertex_indices\nend_header\n" + body));
    CHECK(ok.faces.rows() == 2);
}

namespace {
template <typename T>
void put(std::string& out, T value, bool big_endian) {
    char bytes[sizeof(T)];
    std::memcpy(bytes, &value, sizeof(T));
    if (big_endian) std::reverse(bytes, bytes + sizeof(T));
    out.append(bytes, sizeof(T));
}
}  // namespace

TEST_CASE("PLY files load in ASCII and both binary byte orders, in the file's vertex order", "[mesh][io]") {
    // a quad (one polygon, split into a fan), an isolated vertex, colours, normals and an edge
    // element that the reader must step over, and a double-precision coordinate
    const auto dir = test::temp_dir("ply_read");
    const float xyz[5][3] = {{0, 0, 0}, {1, 0, 0}, {1, 1, 0.25f}, {0, 1, 0}, {5, 5, 5}};
    const std::string header_tail =
        "element vertex 5\nproperty float x\nproperty uchar red\nproperty double y\nproperty float z\n"
        "element edge 1\nproperty int vertex1\nproperty int vertex2\n"
        "element face 2\nproperty list uchar uint vertex_indices\nproperty list int short texture\n"
        "comment a comment\nend_header\n";
    std::string ascii = "ply\nformat ascii 1.0\n" + header_tail;
    for (const auto& p : xyz) ascii += std::to_string(p[0]) + " 255 " + std::to_string(p[1]) + " " + std::to_string(p[2]) + "\n";
    ascii += "0 1\n4 0 1 2 3 0\n3 3 2 0 2 7 7\n";
    for (const bool big : {false, true}) {
        std::string bin = std::string("ply\nformat ") + (big ? "binary_big_endian" : "binary_little_endian") + " 1.0\n" + header_tail;
        for (const auto& p : xyz) {
            put(bin, p[0], big);
            put(bin, static_cast<std::uint8_t>(255), big);
            put(bin, static_cast<double>(p[1]), big);
            put(bin, p[2], big);
        }
        put(bin, 0, big);
        put(bin, 1, big);
        put(bin, static_cast<std::uint8_t>(4), big);
        for (std::uint32_t i : {0u, 1u, 2u, 3u}) put(bin, i, big);
        put(bin, 0, big);
        put(bin, static_cast<std::uint8_t>(3), big);
        for (std::uint32_t i : {3u, 2u, 0u}) put(bin, i, big);
        put(bin, 2, big);
        put(bin, static_cast<std::int16_t>(7), big);
        put(bin, static_cast<std::int16_t>(7), big);
        const auto path = dir / (big ? "big.ply" : "little.ply");
        std::ofstream(path, std::ios::binary) << bin;
        for (const auto& file : {path, test::write_text(dir / "ascii.ply", ascii)}) {
            INFO(file.string());
            LoadOptions options;
            options.weld = false;
            const Mesh m = load_mesh(file, options);
            REQUIRE(m.num_vertices() == 5);
            REQUIRE(m.num_faces() == 3);
            CHECK(m.report.isolated_vertices == 1);
            for (int i = 0; i < 5; ++i) {
                for (int a = 0; a < 3; ++a) CHECK(m.vertices(i, a) == Approx(xyz[i][a]));
            }
            CHECK(m.faces.row(0) == Eigen::RowVector3i(0, 1, 2));
            CHECK(m.faces.row(1) == Eigen::RowVector3i(0, 2, 3));
            CHECK(m.faces.row(2) == Eigen::RowVector3i(3, 2, 0));
        }
        // cut inside the binary data
        std::ofstream(dir / "cut.ply", std::ios::binary) << bin.substr(0, bin.size() - 5);
        CHECK_THROWS_WITH(load_mesh(dir / "cut.ply"), Contains("truncated"));
    }
}

TEST_CASE("make_mesh validates arrays", "[mesh][errors]") {
    MatX3 v(3, 3);
    v << 0, 0, 0, 1, 0, 0, 0, 1, 0;
    MatX3i f(1, 3);
    f << 0, 1, 3;
    CHECK_THROWS_WITH(make_mesh(v, f), Contains("vertex index 3"));
    CHECK_THROWS_WITH(make_mesh(MatX3(0, 3), MatX3i(0, 3)), Contains("empty"));
    f << 0, 1, 2;
    v(1, 1) = std::numeric_limits<Scalar>::infinity();
    CHECK_THROWS_WITH(make_mesh(v, f), Contains("non-finite"));
}

TEST_CASE("the MakeHuman meshes load with their listed counts", "[mesh][io][data]") {
    const auto dir = test::shared_data();
    if (dir.empty()) {
        WARN("skipped: ../shared/data is absent");
        return;
    }
    const std::vector<std::tuple<std::string, int, int>> expected{
        {"female_body_generic", 13868, 27732}, {"male_body_generic", 13652, 27300},
        {"female_tshirt", 1311, 2524},         {"female_leggings", 886, 1712},
        {"female_shorts", 1320, 2524},         {"female_skirt", 395, 728},
        {"female_croptop", 911, 1724},         {"female_jacket_longsleeve", 1810, 3464},
        {"male_tshirt", 810, 1528},            {"male_longsleeve_shirt", 1250, 2408},
        {"male_jacket_open_front", 1659, 3200}, {"male_pants", 886, 1712}};
    for (const auto& [name, nv, nf] : expected) {
        INFO(name);
        const Mesh m = load_mesh(dir / "makehuman" / (name + ".obj"));
        CHECK(m.num_vertices() == nv);
        CHECK(m.num_faces() == nf);
    }
    const Topology body = build_topology(13868, load_mesh(dir / "makehuman" / "female_body_generic.obj").faces);
    CHECK(body.boundary_loops.empty());
    CHECK(body.non_manifold_edges.empty());
    const Mesh shirt = load_mesh(dir / "makehuman" / "female_tshirt.obj");
    CHECK(build_topology(shirt.num_vertices(), shirt.faces).boundary_loops.size() == 4);
}

TEST_CASE("CesiumMan loads y-up and closed after welding", "[mesh][io][gltf][data]") {
    const auto dir = test::shared_data();
    if (dir.empty()) {
        WARN("skipped: ../shared/data is absent");
        return;
    }
    const Mesh m = load_mesh(dir / "cesiumman" / "CesiumMan.glb");
    CHECK(m.num_vertices() == 2338);
    CHECK(m.num_faces() == 4672);
    const Eigen::RowVector3f size = m.vertices.colwise().maxCoeff() - m.vertices.colwise().minCoeff();
    CHECK(size[1] == Approx(1.5).margin(0.05));  // height along y
    CHECK(build_topology(m.num_vertices(), m.faces).boundary_loops.empty());
}
