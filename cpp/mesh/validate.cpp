#include <cmath>

#include "pb4u/error.hpp"
#include "pb4u/mesh.hpp"

namespace pb4u {

void validate_mesh(ConstRef<MatX3> vertices, ConstRef<MatX3i> faces, const std::string& what) {
    PB4U_CHECK(vertices.rows() > 0, "The ", what, " is empty: it has no vertices.");
    PB4U_CHECK(faces.rows() > 0, "The ", what, " has no triangles.");
    for (Eigen::Index i = 0; i < vertices.rows(); ++i) {
        PB4U_CHECK(vertices.row(i).allFinite(), "The ", what, " has a non-finite coordinate at vertex ", i,
                   " (", vertices(i, 0), ", ", vertices(i, 1), ", ", vertices(i, 2), ").");
    }
    const Index nv = static_cast<Index>(vertices.rows());
    for (Eigen::Index f = 0; f < faces.rows(); ++f) {
        for (int c = 0; c < 3; ++c) {
            const Index v = faces(f, c);
            PB4U_CHECK(v >= 0 && v < nv, "The ", what, "'s triangle ", f, " uses vertex index ", v,
                       ", but the vertex indices range from 0 to ", nv - 1, ".");
        }
    }
}

}  // namespace pb4u
