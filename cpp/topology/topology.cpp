#include <algorithm>
#include <array>
#include <map>
#include <numeric>
#include <vector>

#include "pb4u/error.hpp"
#include "pb4u/topology.hpp"

namespace pb4u {
namespace {

/// One corner-to-corner side of a triangle: (lo, hi) sorted, with the face and its winding.
struct Side {
    Index lo, hi, face;
    Index from, to;  ///< as ordered in the face's winding
    bool operator<(const Side& o) const {
        return lo != o.lo ? lo < o.lo : hi != o.hi ? hi < o.hi : face < o.face;
    }
};

std::vector<Side> sorted_sides(ConstRef<MatX3i> faces) {
    std::vector<Side> sides;
    sides.reserve(static_cast<size_t>(faces.rows()) * 3);
    for (Index f = 0; f < static_cast<Index>(faces.rows()); ++f) {
        for (int c = 0; c < 3; ++c) {
            const Index a = faces(f, c), b = faces(f, (c + 1) % 3);
            sides.push_back({std::min(a, b), std::max(a, b), f, a, b});
        }
    }
    std::sort(sides.begin(), sides.end());
    return sides;
}

Index opposite_corner(ConstRef<MatX3i> faces, Index f, Index a, Index b) {
    for (int c = 0; c < 3; ++c) {
        const Index v = faces(f, c);
        if (v != a && v != b) return v;
    }
    return -1;
}

void build_receiver_csr(Topology& t) {
    const Index nv = t.num_vertices, ne = t.num_edges();
    std::vector<Index> degree(static_cast<size_t>(nv), 0);
    for (Index e = 0; e < ne; ++e) {
        ++degree[static_cast<size_t>(t.edges(e, 0))];
        ++degree[static_cast<size_t>(t.edges(e, 1))];
    }
    t.receiver_offsets.resize(nv + 1);
    t.receiver_offsets[0] = 0;
    for (Index v = 0; v < nv; ++v) t.receiver_offsets[v + 1] = t.receiver_offsets[v] + degree[static_cast<size_t>(v)];
    // Edges are sorted by (lo, hi); filling receivers in that order leaves each row's senders sorted
    // only for the hi side, so sort each row afterwards.
    std::vector<std::pair<Index, Index>> row(2 * static_cast<size_t>(ne));  // (sender, edge) per slot
    std::vector<Index> fill(t.receiver_offsets.data(), t.receiver_offsets.data() + nv);
    for (Index e = 0; e < ne; ++e) {
        const Index a = t.edges(e, 0), b = t.edges(e, 1);
        row[static_cast<size_t>(fill[static_cast<size_t>(a)]++)] = {b, e};
        row[static_cast<size_t>(fill[static_cast<size_t>(b)]++)] = {a, e};
    }
    t.senders.resize(2 * ne);
    t.receivers.resize(2 * ne);
    t.directed_edge.resize(2 * ne);
    for (Index v = 0; v < nv; ++v) {
        const auto first = row.begin() + t.receiver_offsets[v], last = row.begin() + t.receiver_offsets[v + 1];
        std::sort(first, last);
        for (Index s = t.receiver_offsets[v]; s < t.receiver_offsets[v + 1]; ++s) {
            t.senders[s] = row[static_cast<size_t>(s)].first;
            t.directed_edge[s] = row[static_cast<size_t>(s)].second;
            t.receivers[s] = v;
        }
    }
}

/// Chains the boundary sides (edges of one triangle) into loops. The walk ignores the sides'
/// directions, so inconsistently wound garments still give whole loops; each loop starts along its
/// first side's winding.
std::vector<std::vector<Index>> chain_boundary(const std::vector<std::array<Index, 2>>& sides) {
    std::multimap<Index, size_t> incident;
    for (size_t s = 0; s < sides.size(); ++s) {
        incident.emplace(sides[s][0], s);
        incident.emplace(sides[s][1], s);
    }
    std::vector<char> used(sides.size(), 0);
    std::vector<std::vector<Index>> loops;
    for (size_t start = 0; start < sides.size(); ++start) {
        if (used[start]) continue;
        std::vector<Index> loop{sides[start][0]};
        used[start] = 1;
        Index at = sides[start][1];
        while (at != loop.front()) {
            loop.push_back(at);
            auto range = incident.equal_range(at);
            auto it = std::find_if(range.first, range.second, [&](const auto& kv) { return !used[kv.second]; });
            if (it == range.second) break;  // an open chain (non-manifold boundary vertex): keep what we have
            used[it->second] = 1;
            const auto& side = sides[it->second];
            at = side[0] == at ? side[1] : side[0];
        }
        loops.push_back(std::move(loop));
    }
    return loops;
}

}  // namespace

VecXi connected_pieces(Index num_vertices, ConstRef<MatX2i> edges, Index& pieces) {
    // union–find with path halving, each root the lowest vertex of its piece
    std::vector<Index> root(static_cast<size_t>(num_vertices));
    for (Index i = 0; i < num_vertices; ++i) root[static_cast<size_t>(i)] = i;
    const auto find = [&root](Index i) {
        while (root[static_cast<size_t>(i)] != i) {
            root[static_cast<size_t>(i)] = root[static_cast<size_t>(root[static_cast<size_t>(i)])];
            i = root[static_cast<size_t>(i)];
        }
        return i;
    };
    for (Eigen::Index e = 0; e < edges.rows(); ++e) {
        const Index a = find(edges(e, 0)), b = find(edges(e, 1));
        if (a != b) root[static_cast<size_t>(std::max(a, b))] = std::min(a, b);
    }
    VecXi piece(num_vertices);
    std::vector<Index> label(static_cast<size_t>(num_vertices), -1);
    pieces = 0;
    for (Index i = 0; i < num_vertices; ++i) {
        Index& l = label[static_cast<size_t>(find(i))];
        if (l < 0) l = pieces++;
        piece[i] = l;
    }
    return piece;
}

Topology build_topology(Index num_vertices, ConstRef<MatX3i> faces) {
    PB4U_CHECK(num_vertices > 0, "A mesh needs at least one vertex.");
    PB4U_CHECK(faces.rows() > 0, "A mesh needs at least one triangle.");
    Topology t;
    t.num_vertices = num_vertices;
    t.faces = faces;
    for (Eigen::Index f = 0; f < faces.rows(); ++f) {
        for (int c = 0; c < 3; ++c) {
            PB4U_CHECK(faces(f, c) >= 0 && faces(f, c) < num_vertices, "Triangle ", f, " uses vertex ",
                       faces(f, c), ", outside 0..", num_vertices - 1, ".");
        }
        PB4U_CHECK(faces(f, 0) != faces(f, 1) && faces(f, 1) != faces(f, 2) && faces(f, 0) != faces(f, 2),
                   "Triangle ", f, " uses the same vertex twice; load the mesh with pb4u::load_mesh or "
                   "pb4u::make_mesh, which drop such triangles.");
    }

    const std::vector<Side> sides = sorted_sides(faces);
    std::vector<Index> edge_list, face_count;
    std::vector<Index> hinge_list, hinge_face_list, hinge_edge_list;
    std::vector<std::array<Index, 2>> boundary;
    for (size_t first = 0; first < sides.size();) {
        size_t last = first;
        while (last < sides.size() && sides[last].lo == sides[first].lo && sides[last].hi == sides[first].hi) ++last;
        const Index e = static_cast<Index>(face_count.size());
        const Index count = static_cast<Index>(last - first);
        edge_list.insert(edge_list.end(), {sides[first].lo, sides[first].hi});
        face_count.push_back(count);
        if (count == 1) {
            boundary.push_back({sides[first].from, sides[first].to});
        } else if (count == 2) {
            const Side& s0 = sides[first];
            const Side& s1 = sides[first + 1];
            if (s0.from == s1.from) ++t.inconsistent_winding_edges;
            hinge_list.insert(hinge_list.end(), {s0.from, s0.to, opposite_corner(faces, s0.face, s0.lo, s0.hi),
                                                 opposite_corner(faces, s1.face, s1.lo, s1.hi)});
            hinge_face_list.insert(hinge_face_list.end(), {s0.face, s1.face});
            hinge_edge_list.push_back(e);
        } else {
            t.non_manifold_edges.push_back(e);
        }
        first = last;
    }

    const auto rows = [](const std::vector<Index>& v, Eigen::Index cols) {
        return static_cast<Eigen::Index>(v.size()) / cols;
    };
    t.edges = Eigen::Map<const MatX2i>(edge_list.data(), rows(edge_list, 2), 2);
    t.edge_face_count = Eigen::Map<const VecXi>(face_count.data(), static_cast<Eigen::Index>(face_count.size()));
    t.hinges = Eigen::Map<const MatX4i>(hinge_list.data(), rows(hinge_list, 4), 4);
    t.hinge_faces = Eigen::Map<const MatX2i>(hinge_face_list.data(), rows(hinge_face_list, 2), 2);
    t.hinge_edge = Eigen::Map<const VecXi>(hinge_edge_list.data(), static_cast<Eigen::Index>(hinge_edge_list.size()));
    build_receiver_csr(t);
    t.boundary_loops = chain_boundary(boundary);
    for (Index v = 0; v < num_vertices; ++v) {
        if (t.receiver_offsets[v + 1] == t.receiver_offsets[v]) ++t.isolated_vertices;
    }
    return t;
}

}  // namespace pb4u
