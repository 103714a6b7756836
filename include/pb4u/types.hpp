#pragma once
/// The one vocabulary of types used across libpb4u. The float type is chosen here once.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>

namespace pb4u {

using Scalar = float;          ///< storage type of positions, features and network weights
using Index = std::int32_t;    ///< vertex, face and edge indices

/// Row-major dense matrices, so that an (N×3) block is N contiguous xyz triples, as in numpy.
template <typename T, int Cols>
using RowMat = Eigen::Matrix<T, Eigen::Dynamic, Cols, Cols == 1 ? Eigen::ColMajor : Eigen::RowMajor>;

using MatX3 = RowMat<Scalar, 3>;   ///< (N×3) points or vectors, metres unless stated
using MatX3d = RowMat<double, 3>; ///< (N×3) double-precision positions or gradients
using MatX3i = RowMat<Index, 3>;   ///< (F×3) triangles, counter-clockwise seen from outside
using MatX2i = RowMat<Index, 2>;   ///< (E×2) edges
using MatX4i = RowMat<Index, 4>;   ///< (H×4) hinges
using VecX = Eigen::Matrix<Scalar, Eigen::Dynamic, 1>;
using VecXi = Eigen::Matrix<Index, Eigen::Dynamic, 1>;
using VecXd = Eigen::VectorXd;
using Vec3 = Eigen::Matrix<Scalar, 3, 1>;
using Vec3d = Eigen::Vector3d;

template <typename T>
using ConstRef = const Eigen::Ref<const T>&;   ///< read-only view accepted by public functions

}  // namespace pb4u
