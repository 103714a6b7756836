#pragma once
/// The accuracy reference: per frame, the minimum of the same incremental potential the network
/// minimises in one shot, by Newton's method (projected Hessians, CHOLMOD with the analysis kept
/// across iterations and frames, a shifted retry when a Hessian is not positive definite, a
/// backtracking line search on the energy, convergence on the gradient norm). Pins are hard
/// constraints: their coordinates are eliminated. Everything that depends only on the garment (the
/// rest constants, the Hessian's pattern and assembly buffers, CHOLMOD's symbolic analysis, the
/// contact buffers) is built once and kept across iterations and frames, so that a few iterations
/// from a given start point are cheap enough to serve as training targets.
#include <cstdint>
#include <memory>
#include <vector>

#include "pb4u/body_query.hpp"
#include "pb4u/cholesky.hpp"
#include "pb4u/energy.hpp"

namespace pb4u {

/// How a hinge's bending Hessian is made positive semi-definite while Hessians are projected.
enum class BendingProjection : std::uint8_t {
    Eigen,        ///< its eigenvalues clamped at zero: the closest PSD matrix (a 9×9 eigensolve per hinge)
    GaussNewton,  ///< k_b·w·∇θ∇θᵀ, the curvature term k_b·w·δ·∇²θ dropped: PSD by construction, far cheaper
};

struct NewtonOptions {
    int max_iterations = 50;
    /// Converged when the largest residual force (J/m) is below this share of the heaviest
    /// vertex's weight (m·9.81). Body contacts come from float32 queries, whose rounding (1e-8 m)
    /// times a stiff collision penalty sets a floor near 1e-3 of a vertex's weight.
    double tolerance = 1e-2;
    int line_search_steps = 30;
    double contact_radius = 0.03;   ///< m, body points within it enter the collision term
    /// Body contacts (nearest point and normal per vertex) are re-queried at each of the first
    /// this many iterates, then held: a contact set that flips between two faces from one iterate
    /// to the next would otherwise keep Newton from converging.
    int requery_iterations = 8;
    /// Element Hessians are projected to positive semi-definite while the residual is above this
    /// many tolerances; closer to the minimum the exact Hessian (CHOLMOD shifts it where it is not
    /// positive definite) restores Newton's fast convergence, which projection slows to linear.
    double exact_below = 100.0;
    /// How bending Hessians are projected; on the training t-shirt on the body both close the same
    /// share of the gap to the optimum in 1–3 iterations, Gauss–Newton at about half the cost
    /// (docs/NEWTON_SPEED.md).
    BendingProjection bending_projection = BendingProjection::Eigen;
};

/// Milliseconds one step spent in each stage, summed over its iterations.
struct NewtonTimings {
    double contacts = 0.0;      ///< body queries and the per-vertex contacts made from them
    double gradient = 0.0;      ///< energy and gradient at the start and at each accepted iterate
    double hessian = 0.0;       ///< element Hessians, their projection, assembly and pin elimination
    double factorize = 0.0;     ///< CHOLMOD's numeric factorisation (with shifted retries)
    double solve = 0.0;         ///< the triangular solves
    double line_search = 0.0;   ///< energies at trial points
    double total = 0.0;         ///< the whole step
};

struct NewtonReport {
    int iterations = 0;
    bool converged = false;
    double energy = 0.0;            ///< total at the result
    double start_energy = 0.0;      ///< total at the start point (by default the inertial prediction x_t + v_t)
    double gradient_norm = 0.0;     ///< largest residual force at the result, J/m
    double tolerance = 0.0;         ///< the force it had to fall below
    double largest_shift = 0.0;     ///< largest regularisation CHOLMOD needed
    EnergyTerms terms;
    std::vector<double> energy_history;     ///< total at the start and after each iteration
    std::vector<double> gradient_history;   ///< largest residual force at the same points
    int line_search_failures = 0;           ///< 1 when it stopped for want of a descent step
    NewtonTimings timings;
};

class NewtonSolver {
public:
    NewtonSolver(ConstRef<MatX3> rest, ConstRef<MatX3i> faces);
    ~NewtonSolver();
    NewtonSolver(const NewtonSolver&) = delete;
    NewtonSolver& operator=(const NewtonSolver&) = delete;

    /// One frame from x_t with per-frame velocity v_t, starting at `start` (V×3; null: the inertial
    /// prediction x_t + v_t; pinned vertices start at their targets either way; it may be `x` itself).
    /// `body_next` (the BVH at t+1, built once by the caller for a still body) gives the collision
    /// contacts (re-queried at the first iterates, see NewtonOptions::requery_iterations);
    /// `contact_now` the friction contacts at t. `pinned` (V, may be empty) marks vertices held at
    /// `pin_targets`. Writes x_{t+1} into x; the report times each stage.
    NewtonReport step(const MatX3d& x_t, const MatX3d& v_t, const Material& material, double dt,
                      const Vec3d& acceleration, const EnergyConfig& config, const BodyQuery* body_next,
                      const VertexContacts* contact_now, const std::vector<std::uint8_t>& pinned,
                      const MatX3d* pin_targets, const NewtonOptions& options, MatX3d& x,
                      const MatX3d* start = nullptr);

    const Energy& energy() const { return energy_; }
    /// CHOLMOD symbolic analyses done so far: 1 after any number of steps on one garment.
    int analyses() const { return cholesky_.analyses(); }
    /// The factorisation's size: CHOLMOD's non-zeros of L and flops of one factorisation (0 before the first).
    double factor_nonzeros() const { return cholesky_.factor_nonzeros(); }
    double factor_flops() const { return cholesky_.factor_flops(); }

    struct Workspace;   ///< opaque: rest constants, the Hessian's pattern, buffers kept across steps

private:
    Energy energy_;
    SparseCholesky cholesky_;
    std::unique_ptr<Workspace> work_;
};

}  // namespace pb4u
