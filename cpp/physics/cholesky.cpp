#include "pb4u/cholesky.hpp"

#include <algorithm>
#include <cmath>

#include <cholmod.h>

#include "pb4u/error.hpp"
#ifdef PB4U_WITH_OPENMP
#include <omp.h>
#endif

namespace pb4u {

struct SparseCholesky::Impl {
    cholmod_common common{};
    cholmod_factor* factor = nullptr;
    std::vector<int> outer, inner;   // the analysed pattern
    Eigen::Index size = -1;
    int analyses = 0;
    double lnz = 0, flops = 0;   // of the last analysis

    Impl() {
        cholmod_start(&common);
        common.supernodal = CHOLMOD_SUPERNODAL;
        common.print = 0;              // the library never prints
        common.error_handler = nullptr;
        common.final_ll = 0;
        // the analysis is done once per pattern: try AMD and METIS (where CHOLMOD has it) and keep
        // the ordering with the least fill (METIS: 16% fewer flops on a 2,100-vertex garment)
        common.nmethods = 2;
        common.method[0].ordering = CHOLMOD_AMD;
        common.method[1].ordering = CHOLMOD_METIS;
        common.postorder = 1;
    }
    ~Impl() {
        if (factor != nullptr) cholmod_free_factor(&factor, &common);
        cholmod_finish(&common);
    }

    /// A read-only CHOLMOD view of an Eigen column-major matrix, lower triangle used.
    static cholmod_sparse view(const Eigen::SparseMatrix<double>& A) {
        cholmod_sparse s{};
        s.nrow = static_cast<size_t>(A.rows());
        s.ncol = static_cast<size_t>(A.cols());
        s.nzmax = static_cast<size_t>(A.nonZeros());
        s.p = const_cast<int*>(A.outerIndexPtr());
        s.i = const_cast<int*>(A.innerIndexPtr());
        s.x = const_cast<double*>(A.valuePtr());
        s.stype = -1;
        s.itype = CHOLMOD_INT;
        s.xtype = CHOLMOD_REAL;
        s.dtype = CHOLMOD_DOUBLE;
        s.sorted = 1;
        s.packed = 1;
        return s;
    }

    bool same_pattern(const Eigen::SparseMatrix<double>& A) const {
        if (A.rows() != size || static_cast<size_t>(A.nonZeros()) != inner.size()) return false;
        return std::equal(outer.begin(), outer.end(), A.outerIndexPtr()) &&
               std::equal(inner.begin(), inner.end(), A.innerIndexPtr());
    }
};

SparseCholesky::SparseCholesky() : impl_(std::make_unique<Impl>()) {}
SparseCholesky::~SparseCholesky() = default;

namespace {
/// CHOLMOD's supernodal kernels call BLAS on many small blocks; an OpenMP build of OpenBLAS would
/// start a team of all threads for each of them, which costs more than it saves (5× slower on
/// 2 cores, measured). CHOLMOD's own loops ask for a fixed team of 4 (SuiteSparse 5's
/// CHOLMOD_OMP_NUM_THREADS), whatever the thread setting: on a busy 2-core machine that took 40 ms
/// of a 6,300-unknown factorisation of 25 ms (measured). While one lives, every parallel region
/// started from this process runs on one thread.
class SerialBlas {
public:
    SerialBlas() {
#ifdef PB4U_WITH_OPENMP
        before_ = omp_get_max_threads();
        levels_ = omp_get_max_active_levels();
        omp_set_num_threads(1);
        omp_set_max_active_levels(0);
#endif
    }
    ~SerialBlas() {
#ifdef PB4U_WITH_OPENMP
        omp_set_max_active_levels(levels_);
        omp_set_num_threads(before_);
#endif
    }
    SerialBlas(const SerialBlas&) = delete;
    SerialBlas& operator=(const SerialBlas&) = delete;

private:
    [[maybe_unused]] int before_ = 1;
    [[maybe_unused]] int levels_ = 1;
};
}  // namespace

double SparseCholesky::factorize(const Eigen::SparseMatrix<double>& A) {
    const SerialBlas serial;
    Impl& s = *impl_;
    PB4U_CHECK(A.rows() == A.cols() && A.rows() > 0, "The matrix to factorise must be square and non-empty.");
    PB4U_CHECK(A.isCompressed(), "The matrix to factorise must be compressed (makeCompressed()).");
    cholmod_sparse a = Impl::view(A);
    if (s.factor == nullptr || !s.same_pattern(A)) {
        if (s.factor != nullptr) cholmod_free_factor(&s.factor, &s.common);
        s.factor = cholmod_analyze(&a, &s.common);
        PB4U_CHECK(s.factor != nullptr && s.common.status >= CHOLMOD_OK, "The sparse Cholesky analysis failed.");
        s.outer.assign(A.outerIndexPtr(), A.outerIndexPtr() + A.outerSize() + 1);
        s.inner.assign(A.innerIndexPtr(), A.innerIndexPtr() + A.nonZeros());
        s.size = A.rows();
        s.lnz = s.common.lnz;
        s.flops = s.common.fl;
        ++s.analyses;
    }
    double largest = 0;
    for (Eigen::Index k = 0; k < A.outerSize(); ++k) largest = std::max(largest, std::abs(A.coeff(k, k)));
    double delta = 0;
    for (int attempt = 0; attempt <= 12; ++attempt) {
        double beta[2] = {delta, 0.0};
        const int ok = cholmod_factorize_p(&a, beta, nullptr, 0, s.factor, &s.common);
        if (ok && s.common.status == CHOLMOD_OK && s.factor->minor == s.factor->n) return delta;
        PB4U_CHECK(s.common.status == CHOLMOD_NOT_POSDEF || s.common.status == CHOLMOD_OK,
                   "The sparse Cholesky factorisation failed (CHOLMOD status ", s.common.status, ").");
        delta = delta == 0 ? 1e-8 * std::max(largest, 1e-300) : 10 * delta;
    }
    fail("The matrix is far from positive definite: the Cholesky factorisation failed even with a shift of ", delta,
         ".");
}

Eigen::VectorXd SparseCholesky::solve(const Eigen::VectorXd& b) const {
    const SerialBlas serial;
    const Impl& s = *impl_;
    PB4U_CHECK(s.factor != nullptr && b.size() == s.size, "solve() needs a factorisation of a ", s.size, "-row matrix.");
    cholmod_dense rhs{};
    rhs.nrow = static_cast<size_t>(b.size());
    rhs.ncol = 1;
    rhs.nzmax = static_cast<size_t>(b.size());
    rhs.d = static_cast<size_t>(b.size());
    rhs.x = const_cast<double*>(b.data());
    rhs.xtype = CHOLMOD_REAL;
    rhs.dtype = CHOLMOD_DOUBLE;
    cholmod_common* common = const_cast<cholmod_common*>(&s.common);
    cholmod_dense* x = cholmod_solve(CHOLMOD_A, s.factor, &rhs, common);
    PB4U_CHECK(x != nullptr, "The sparse Cholesky solve failed.");
    Eigen::VectorXd out = Eigen::Map<const Eigen::VectorXd>(static_cast<const double*>(x->x), b.size());
    cholmod_free_dense(&x, common);
    return out;
}

int SparseCholesky::analyses() const { return impl_->analyses; }
double SparseCholesky::factor_nonzeros() const { return impl_->lnz; }
double SparseCholesky::factor_flops() const { return impl_->flops; }
bool SparseCholesky::supernodal() const { return impl_->factor != nullptr && impl_->factor->is_super != 0; }

}  // namespace pb4u
