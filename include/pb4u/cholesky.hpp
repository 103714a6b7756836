#pragma once
/// Sparse Cholesky factorisation of symmetric positive definite matrices through CHOLMOD
/// (supernodal), with the symbolic analysis kept while the sparsity pattern stays the same (across
/// Newton iterations and frames), and a regularised retry when a matrix is not positive definite.
#include <memory>
#include <vector>

#include <Eigen/Sparse>

namespace pb4u {

class SparseCholesky {
public:
    SparseCholesky();
    ~SparseCholesky();
    SparseCholesky(const SparseCholesky&) = delete;
    SparseCholesky& operator=(const SparseCholesky&) = delete;

    /// Factorises the symmetric matrix A (its lower triangle is read; A must be compressed). When
    /// the numeric factorisation fails for lack of positive definiteness, it is retried on A + δI
    /// with δ from 1e-8 · max|A_ii| growing tenfold, at most 12 times. Returns the δ used (0 when
    /// none); throws pb4u::Error when even the largest fails.
    double factorize(const Eigen::SparseMatrix<double>& A);

    /// Solves A x = b with the last factorisation.
    Eigen::VectorXd solve(const Eigen::VectorXd& b) const;

    /// Symbolic analyses done so far (one per distinct sparsity pattern).
    int analyses() const;
    /// True when CHOLMOD chose (and was asked for) a supernodal factorisation.
    bool supernodal() const;
    /// Non-zeros of the factor L and floating-point operations of one numeric factorisation, as
    /// the last analysis predicted them (0 before the first).
    double factor_nonzeros() const;
    double factor_flops() const;

    struct Impl;

private:
    std::unique_ptr<Impl> impl_;
};

}  // namespace pb4u
