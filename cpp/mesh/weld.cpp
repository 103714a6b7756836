#include <algorithm>
#include <limits>
#include <vector>

#include <nanoflann.hpp>

#include "pb4u/mesh.hpp"

namespace pb4u {
namespace {

/// nanoflann's view of an (N×3) row-major point array.
struct PointCloud {
    const Scalar* data;
    size_t count;
    size_t kdtree_get_point_count() const { return count; }
    Scalar kdtree_get_pt(size_t i, size_t dim) const { return data[3 * i + dim]; }
    template <class Box>
    bool kdtree_get_bbox(Box&) const { return false; }
};

using KdTree = nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<Scalar, PointCloud>,
                                                   PointCloud, 3, size_t>;

}  // namespace

double bounding_box_diagonal(ConstRef<MatX3> vertices) {
    if (vertices.rows() == 0) return 0.0;
    const Eigen::RowVector3d lo = vertices.colwise().minCoeff().cast<double>();
    const Eigen::RowVector3d hi = vertices.colwise().maxCoeff().cast<double>();
    return (hi - lo).norm();
}

VecXi weld_map(ConstRef<MatX3> vertices, double tolerance, Index& count) {
    const size_t n = static_cast<size_t>(vertices.rows());
    VecXi map = VecXi::Constant(static_cast<Index>(n), -1);
    count = 0;
    if (n == 0) return map;
    const MatX3 points = vertices;  // contiguous copy: the Ref may have an outer stride
    PointCloud cloud{points.data(), n};
    KdTree tree(3, cloud, nanoflann::KDTreeSingleIndexAdaptorParams(16));
    tree.buildIndex();
    // nanoflann keeps neighbours strictly closer than the (squared) radius.
    const Scalar radius2 = std::max(static_cast<Scalar>(tolerance * tolerance),
                                    std::numeric_limits<Scalar>::min());
    std::vector<std::pair<size_t, Scalar>> hits;
    for (size_t i = 0; i < n; ++i) {
        if (map[static_cast<Index>(i)] >= 0) continue;
        const Index id = count++;
        map[static_cast<Index>(i)] = id;
        hits.clear();
        tree.radiusSearch(points.data() + 3 * i, radius2, hits, nanoflann::SearchParams(32, 0.f, false));
        for (const auto& hit : hits) {
            Index& slot = map[static_cast<Index>(hit.first)];
            if (slot < 0) slot = id;
        }
    }
    return map;
}

}  // namespace pb4u
