#include <catch2/catch.hpp>

#include <set>

#include "fixtures.hpp"
#include "pb4u/error.hpp"
#include "pb4u/topology.hpp"

using namespace pb4u;

TEST_CASE("a quad of two triangles", "[topology][edges][hinges][boundary]") {
    MatX3i f(2, 3);
    f << 0, 1, 2, 0, 2, 3;
    const Topology t = build_topology(4, f);
    REQUIRE(t.num_edges() == 5);
    CHECK(t.edges.row(0) == Eigen::RowVector2i(0, 1));
    REQUIRE(t.num_hinges() == 1);
    CHECK(t.hinges.row(0) == Eigen::RowVector4i(2, 0, 1, 3));  // edge 2->0 as wound in face 0
    CHECK(t.hinge_faces.row(0) == Eigen::RowVector2i(0, 1));
    CHECK(t.edges.row(t.hinge_edge[0]) == Eigen::RowVector2i(0, 2));
    REQUIRE(t.boundary_loops.size() == 1);
    CHECK(t.boundary_loops[0].size() == 4);
    CHECK(t.non_manifold_edges.empty());
    CHECK(t.inconsistent_winding_edges == 0);
}

TEST_CASE("directed edges are grouped by receiver", "[topology][csr]") {
    MatX3 v;
    MatX3i f;
    test::grid(5, 1.0, v, f);
    const Topology t = build_topology(static_cast<Index>(v.rows()), f);
    REQUIRE(t.senders.size() == 2 * t.num_edges());
    REQUIRE(t.receiver_offsets[t.num_vertices] == 2 * t.num_edges());
    std::set<std::pair<Index, Index>> seen;
    for (Index r = 0; r < t.num_vertices; ++r) {
        for (Index s = t.receiver_offsets[r]; s < t.receiver_offsets[r + 1]; ++s) {
            CHECK(t.receivers[s] == r);
            if (s > t.receiver_offsets[r]) CHECK(t.senders[s - 1] < t.senders[s]);
            const Index e = t.directed_edge[s];
            CHECK(std::min(r, t.senders[s]) == t.edges(e, 0));
            CHECK(std::max(r, t.senders[s]) == t.edges(e, 1));
            seen.insert({t.senders[s], r});
        }
    }
    CHECK(seen.size() == static_cast<size_t>(2 * t.num_edges()));
    // Corner (0,0) of the grid touches 2 edges, an interior vertex 6.
    CHECK(t.receiver_offsets[1] - t.receiver_offsets[0] == 2);
    CHECK(t.receiver_offsets[8] - t.receiver_offsets[7] == 6);
}

TEST_CASE("a grid's counts follow Euler's formula", "[topology][edges]") {
    const int n = 8;
    MatX3 v;
    MatX3i f;
    test::grid(n, 1.0, v, f);
    const Topology t = build_topology(static_cast<Index>(v.rows()), f);
    CHECK(t.num_edges() == 3 * n * n + 2 * n);
    CHECK(t.num_hinges() == t.num_edges() - 4 * n);
    REQUIRE(t.boundary_loops.size() == 1);
    CHECK(t.boundary_loops[0].size() == static_cast<size_t>(4 * n));
    CHECK(static_cast<Index>(v.rows()) - t.num_edges() + t.num_faces() == 1);
}

TEST_CASE("a closed surface has no boundary and a hinge per edge", "[topology][closed]") {
    MatX3 v;
    MatX3i f;
    test::tetrahedron(v, f);
    const Topology t = build_topology(4, f);
    CHECK(t.num_edges() == 6);
    CHECK(t.num_hinges() == 6);
    CHECK(t.boundary_loops.empty());
    CHECK(t.inconsistent_winding_edges == 0);
    for (Index h = 0; h < t.num_hinges(); ++h) {
        // v2 lies in f0 and v3 in f1, both off the shared edge.
        const auto row = t.hinges.row(h);
        CHECK(std::set<Index>{row[0], row[1], row[2], row[3]}.size() == 4);
        CHECK((f.row(t.hinge_faces(h, 0)).array() == row[2]).any());
        CHECK((f.row(t.hinge_faces(h, 1)).array() == row[3]).any());
    }
}

TEST_CASE("non-manifold edges and inconsistent winding are reported, not fatal", "[topology][non-manifold]") {
    MatX3i fan(3, 3);
    fan << 0, 1, 2, 1, 0, 3, 0, 1, 4;  // edge 0-1 shared by three triangles
    const Topology t = build_topology(5, fan);
    REQUIRE(t.non_manifold_edges.size() == 1);
    CHECK(t.edges.row(t.non_manifold_edges[0]) == Eigen::RowVector2i(0, 1));

    MatX3i flipped(2, 3);
    flipped << 0, 1, 2, 0, 3, 2;  // second face wound against the first
    CHECK(build_topology(4, flipped).inconsistent_winding_edges == 1);

    MatX3i repeated(1, 3);
    repeated << 0, 0, 1;
    CHECK_THROWS_AS(build_topology(2, repeated), Error);
}

TEST_CASE("rest geometry of a flat grid", "[topology][rest]") {
    const int n = 10;
    const double size = 0.5, density = 0.2;
    MatX3 v;
    MatX3i f;
    test::grid(n, size, v, f);
    const Topology t = build_topology(static_cast<Index>(v.rows()), f);
    const RestGeometry g = rest_geometry(v, t, density);
    CHECK(g.total_area == Approx(size * size));
    CHECK(g.vertex_masses.cast<double>().sum() == Approx(density * size * size));
    CHECK(g.face_areas.minCoeff() == Approx(0.5 * (size / n) * (size / n)));
    for (Index i = 0; i < t.num_vertices; ++i) {
        CHECK(g.vertex_normals(i, 1) == Approx(1.0));
    }
    const double h = size / n, diag = h * std::sqrt(2.0);
    const double mean = ((2.0 * n * (n + 1)) * h + n * n * diag) / (3.0 * n * n + 2.0 * n);
    CHECK(g.mean_edge_length == Approx(mean));
    // An interior vertex has 4 axis edges and 2 diagonals.
    const Index interior = 3 * (n + 1) + 4;
    CHECK(g.vertex_edge_lengths[interior] == Approx((4 * h + 2 * diag) / 6).epsilon(1e-5));
    CHECK(g.degenerate_faces == 0);
}

TEST_CASE("rest geometry rejects a wrong density or vertex count", "[topology][rest][errors]") {
    MatX3 v;
    MatX3i f;
    test::grid(2, 1.0, v, f);
    const Topology t = build_topology(static_cast<Index>(v.rows()), f);
    CHECK_THROWS_AS(rest_geometry(v, t, -1.0), Error);
    CHECK_THROWS_AS(rest_geometry(v.topRows(4), t, 0.2), Error);
}

TEST_CASE("connected pieces are numbered by their lowest vertex", "[topology][pieces]") {
    // a triangle (3, 5, 6), a quad (0, 1, 2, 4) and the isolated vertex 7, listed out of order
    MatX3i f(3, 3);
    f << 3, 5, 6, 4, 1, 0, 4, 2, 1;
    const Topology t = build_topology(8, f);
    Index pieces = -1;
    const VecXi piece = connected_pieces(8, t.edges, pieces);
    REQUIRE(pieces == 3);
    CHECK(piece.transpose() == (Eigen::Matrix<Index, 1, 8>() << 0, 0, 0, 1, 0, 1, 1, 2).finished());
}
