#pragma once
/// Connectivity and rest geometry of a triangle mesh, computed once per garment.
#include <vector>

#include "pb4u/types.hpp"

namespace pb4u {

struct Topology {
    Index num_vertices = 0;
    MatX3i faces;                    ///< (F×3) triangles the topology was built from
    MatX2i edges;                    ///< (E×2) unique undirected edges, edges(e,0) < edges(e,1)
    VecXi edge_face_count;           ///< (E) triangles sharing each edge (1 boundary, 2 interior)

    /// Directed edges in both directions, grouped by receiver (CSR): the senders of vertex i are
    /// senders[receiver_offsets[i] .. receiver_offsets[i+1]), in increasing order.
    VecXi receiver_offsets;          ///< (V+1)
    VecXi senders;                   ///< (2E) sender vertex of each directed edge
    VecXi receivers;                 ///< (2E) receiver vertex of each directed edge
    VecXi directed_edge;             ///< (2E) undirected edge id of each directed edge

    /// Interior-edge hinges for bending: (v0, v1) the shared edge as ordered in face f0,
    /// v2 opposite in f0, v3 opposite in f1.
    MatX4i hinges;                   ///< (H×4) v0, v1, v2, v3
    MatX2i hinge_faces;              ///< (H×2) f0, f1
    VecXi hinge_edge;                ///< (H) undirected edge id

    std::vector<std::vector<Index>> boundary_loops;  ///< ordered vertex loops of boundary edges
    std::vector<Index> non_manifold_edges;           ///< edges shared by three or more triangles
    Index inconsistent_winding_edges = 0;            ///< interior edges whose faces disagree on orientation
    Index isolated_vertices = 0;                     ///< vertices used by no triangle

    Index num_edges() const { return static_cast<Index>(edges.rows()); }
    Index num_faces() const { return static_cast<Index>(faces.rows()); }
    Index num_hinges() const { return static_cast<Index>(hinges.rows()); }
};

/// (V) the connected piece of each vertex over the mesh edges, numbered from 0 in order of each
/// piece's lowest vertex (an isolated vertex is a piece of its own); `pieces` gets their number.
/// The torch reference's graph.connected_pieces.
VecXi connected_pieces(Index num_vertices, ConstRef<MatX2i> edges, Index& pieces);

/// Builds the connectivity of a mesh of `num_vertices` vertices. Non-manifold edges are reported,
/// not fatal; a triangle with a repeated corner throws pb4u::Error.
Topology build_topology(Index num_vertices, ConstRef<MatX3i> faces);

/// Rest-state quantities used by the features, the losses and update scaling.
struct RestGeometry {
    VecX edge_lengths;               ///< (E) metres
    VecX face_areas;                 ///< (F) square metres
    VecX vertex_masses;              ///< (V) kg, lumped: a third of each incident face's mass
    MatX3 vertex_normals;            ///< (V×3) area-weighted unit normals, zero where undefined
    VecX vertex_edge_lengths;        ///< (V) mean length of the edges incident to each vertex
    double mean_edge_length = 0.0;   ///< metres
    double total_area = 0.0;         ///< square metres
    Index degenerate_faces = 0;      ///< see count_degenerate_faces
};

/// Computes the rest geometry of `rest` (V×3) for an area density in kg/m².
/// An isolated vertex gets zero mass and the mesh's mean edge length as its local length.
RestGeometry rest_geometry(ConstRef<MatX3> rest, const Topology& topology, double area_density);

/// Returns (E) edge lengths of `positions` (V×3).
VecX edge_lengths(ConstRef<MatX3> positions, ConstRef<MatX2i> edges);
/// Returns (F) triangle areas of `positions`.
VecX face_areas(ConstRef<MatX3> positions, ConstRef<MatX3i> faces);
/// Returns (V×3) area-weighted unit vertex normals; a vertex with no area gets a zero normal.
MatX3 vertex_normals(ConstRef<MatX3> positions, ConstRef<MatX3i> faces);
/// Returns (V) lumped masses: density · area / 3 from each incident triangle.
VecX lumped_masses(Index num_vertices, ConstRef<MatX3i> faces, ConstRef<VecX> areas, double area_density);
/// Returns (V) the mean length of the edges incident to each vertex (`fallback` where none).
VecX vertex_mean_edge_lengths(Index num_vertices, ConstRef<MatX2i> edges, ConstRef<VecX> lengths,
                              double fallback);

/// A triangle is degenerate when its area is at most this times its longest side squared
/// (zero-area triangles and needle-thin slivers).
inline constexpr double kDegenerateAreaRatio = 1e-10;

/// Returns the number of degenerate triangles of `positions`.
Index count_degenerate_faces(ConstRef<MatX3> positions, ConstRef<MatX3i> faces);

}  // namespace pb4u
