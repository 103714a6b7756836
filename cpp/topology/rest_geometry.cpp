#include <algorithm>
#include <cmath>

#include "pb4u/error.hpp"
#include "pb4u/topology.hpp"

namespace pb4u {
namespace {
Vec3d corner(ConstRef<MatX3> p, Index v) { return p.row(v).transpose().cast<double>(); }

Vec3d face_cross(ConstRef<MatX3> p, ConstRef<MatX3i> faces, Eigen::Index f) {
    const Vec3d a = corner(p, faces(f, 0));
    return (corner(p, faces(f, 1)) - a).cross(corner(p, faces(f, 2)) - a);
}
}  // namespace

Index count_degenerate_faces(ConstRef<MatX3> positions, ConstRef<MatX3i> faces) {
    Index count = 0;
    for (Eigen::Index f = 0; f < faces.rows(); ++f) {
        const Vec3d a = corner(positions, faces(f, 0)), b = corner(positions, faces(f, 1)),
                    c = corner(positions, faces(f, 2));
        const double longest2 = std::max({(b - a).squaredNorm(), (c - b).squaredNorm(), (a - c).squaredNorm()});
        if (0.5 * face_cross(positions, faces, f).norm() <= kDegenerateAreaRatio * longest2) ++count;
    }
    return count;
}

VecX edge_lengths(ConstRef<MatX3> positions, ConstRef<MatX2i> edges) {
    VecX out(edges.rows());
    for (Eigen::Index e = 0; e < edges.rows(); ++e) {
        out[e] = static_cast<Scalar>((corner(positions, edges(e, 1)) - corner(positions, edges(e, 0))).norm());
    }
    return out;
}

VecX face_areas(ConstRef<MatX3> positions, ConstRef<MatX3i> faces) {
    VecX out(faces.rows());
    for (Eigen::Index f = 0; f < faces.rows(); ++f) {
        out[f] = static_cast<Scalar>(0.5 * face_cross(positions, faces, f).norm());
    }
    return out;
}

MatX3 vertex_normals(ConstRef<MatX3> positions, ConstRef<MatX3i> faces) {
    Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> sum =
        Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>::Zero(positions.rows(), 3);
    for (Eigen::Index f = 0; f < faces.rows(); ++f) {
        const Vec3d n = face_cross(positions, faces, f);  // length = 2·area: area weighting
        for (int c = 0; c < 3; ++c) sum.row(faces(f, c)) += n.transpose();
    }
    MatX3 out(positions.rows(), 3);
    for (Eigen::Index v = 0; v < sum.rows(); ++v) {
        const double len = sum.row(v).norm();
        if (len > 0.0) {
            out.row(v) = (sum.row(v) / len).cast<Scalar>();
        } else {
            out.row(v).setZero();
        }
    }
    return out;
}

VecX lumped_masses(Index num_vertices, ConstRef<MatX3i> faces, ConstRef<VecX> areas, double area_density) {
    VecXd m = VecXd::Zero(num_vertices);
    for (Eigen::Index f = 0; f < faces.rows(); ++f) {
        const double third = area_density * static_cast<double>(areas[f]) / 3.0;
        for (int c = 0; c < 3; ++c) m[faces(f, c)] += third;
    }
    return m.cast<Scalar>();
}

VecX vertex_mean_edge_lengths(Index num_vertices, ConstRef<MatX2i> edges, ConstRef<VecX> lengths,
                              double fallback) {
    VecXd sum = VecXd::Zero(num_vertices);
    VecXd count = VecXd::Zero(num_vertices);
    for (Eigen::Index e = 0; e < edges.rows(); ++e) {
        for (int c = 0; c < 2; ++c) {
            sum[edges(e, c)] += lengths[e];
            count[edges(e, c)] += 1.0;
        }
    }
    VecX out(num_vertices);
    for (Index v = 0; v < num_vertices; ++v) {
        out[v] = static_cast<Scalar>(count[v] > 0.0 ? sum[v] / count[v] : fallback);
    }
    return out;
}

RestGeometry rest_geometry(ConstRef<MatX3> rest, const Topology& topology, double area_density) {
    PB4U_CHECK(rest.rows() == topology.num_vertices, "The rest positions have ", rest.rows(),
               " vertices but the topology was built for ", topology.num_vertices, ".");
    PB4U_CHECK(std::isfinite(area_density) && area_density > 0.0,
               "The area density must be a positive number of kg/m², not ", area_density, ".");
    RestGeometry g;
    g.edge_lengths = edge_lengths(rest, topology.edges);
    g.face_areas = face_areas(rest, topology.faces);
    g.mean_edge_length = g.edge_lengths.size() > 0 ? g.edge_lengths.cast<double>().mean() : 0.0;
    g.total_area = g.face_areas.cast<double>().sum();
    g.vertex_masses = lumped_masses(topology.num_vertices, topology.faces, g.face_areas, area_density);
    g.vertex_normals = vertex_normals(rest, topology.faces);
    g.vertex_edge_lengths =
        vertex_mean_edge_lengths(topology.num_vertices, topology.edges, g.edge_lengths, g.mean_edge_length);
    g.degenerate_faces = count_degenerate_faces(rest, topology.faces);
    return g;
}

}  // namespace pb4u
