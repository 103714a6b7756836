#pragma once
/// The incremental potential of one implicit-Euler step (REFERENCE §3), term by term, in double
/// precision: StVK membrane stretching, bending relative to the rest angle, gravity plus external
/// acceleration, inertia, body collision and friction. The same terms as python/pb4u/physics.py.
#include <array>

#include <Eigen/Sparse>
#include <string>
#include <vector>

#include "pb4u/body_query.hpp"
#include "pb4u/material.hpp"
#include "pb4u/topology.hpp"
#include "pb4u/defaults.hpp"
#include "pb4u/types.hpp"

namespace pb4u {

/// Membrane thickness of the StVK energy (SNUG/HOOD), metres.
inline constexpr double kThickness = 4.7e-4;
/// Gravity's magnitude in the friction term, m/s².
inline constexpr double kGravity = defaults::kGravity;
/// A hinge's two fade constants, one per face (wing): see Energy::hinge_fade.
using HingeFade = std::array<double, 2>;

/// Names of the six terms, in order: stretching, bending, gravity, inertia, collision, friction.
inline constexpr std::array<const char*, 6> kEnergyTerms = {"stretching", "bending", "gravity",
                                                            "inertia",    "collision", "friction"};

/// Which terms exist and their constants (physics.LossConfig).
struct EnergyConfig {
    double collision_weight = defaults::kTrainingCollisionWeight;
    double collision_epsilon = defaults::kCollisionEpsilon;   ///< m
    double friction = defaults::kFriction;           ///< Coulomb coefficient; 0: no friction term
    double friction_radius = 5e-3;     ///< m: vertices closer than this to the body at t are in contact
    double slip_smoothing = 1e-6;      ///< m

    /// The potential Newton and block descent minimise in pb4u_sim (and the training's late
    /// collision weight): defaults::kSolverCollisionWeight, ε = defaults::kCollisionEpsilon.
    static EnergyConfig solver() {
        EnergyConfig c;
        c.collision_weight = defaults::kSolverCollisionWeight;
        return c;
    }

    /// HOOD's evaluation convention: collision weight 1, ε = 1 mm.
    static EnergyConfig evaluation() {
        EnergyConfig c;
        c.collision_weight = 1.0;
        c.collision_epsilon = 1e-3;
        return c;
    }
};

/// Body contact of every garment vertex (from BodyQuery, no derivatives through it).
struct VertexContacts {
    MatX3 point;                     ///< (V×3) nearest body point
    MatX3 normal;                    ///< (V×3) outward unit normal there
    std::vector<std::uint8_t> active;  ///< (V) a body point lies within the contact radius
    MatX3 body_motion;               ///< (V×3) the body point's displacement over the frame (friction)
};

/// Per-vertex contacts (body motion zero) from nearest body points, one per vertex (`points` may be
/// shorter: the rest are inactive).
VertexContacts vertex_contacts(const std::vector<SurfacePoint>& points, Index num_vertices);

/// The same with the body's motion over a step at each contact point (for friction): `query_start`
/// is the body's index at the step's start (the one that found `points`), `body_start` and
/// `body_end` (Vb×3) its positions at the step's two ends.
VertexContacts vertex_contacts(const std::vector<SurfacePoint>& points, Index num_vertices, const BodyQuery& query_start,
                               const MatX3& body_start, const MatX3& body_end);

struct EnergyTerms {
    std::array<double, 6> value{};   ///< joules, in kEnergyTerms order
    double total() const;
    double operator[](const std::string& name) const;
};

/// The rest-state constants of the energy of one garment.
class Energy {
public:
    Energy(ConstRef<MatX3> rest, ConstRef<MatX3i> faces);

    /// Each term at candidate positions x (V×3) of a step from x_t with velocity v_t (per frame).
    /// `acceleration`: gravity plus wind (m/s²). `next`: contact at t+1 (collision), `now`: at t
    /// with the body's motion (friction); either may be null (no body: no such term).
    EnergyTerms terms(ConstRef<MatX3> x, ConstRef<MatX3> x_t, ConstRef<MatX3> v_t, const Material& material,
                      double dt, const Vec3d& acceleration, const EnergyConfig& config,
                      const VertexContacts* next, const VertexContacts* now) const;

    /// The same in double precision; with `gradient`, also the gradient of the total with respect
    /// to x (V×3, J/m). Stretching and bending are differentiated per element by forward-mode
    /// automatic differentiation, the other terms in closed form.
    EnergyTerms terms(const MatX3d& x, const MatX3d& x_t, const MatX3d& v_t, const Material& material, double dt,
                      const Vec3d& acceleration, const EnergyConfig& config, const VertexContacts* next,
                      const VertexContacts* now, MatX3d* gradient) const;

    /// The Hessian of the total at x (3V × 3V, symmetric, coordinates ordered x0 y0 z0 x1 ...).
    /// With `project`, each element's Hessian is projected to positive semi-definite (negative
    /// eigenvalues clamped to zero): stretching through its 6×6 Hessian in the deformation
    /// gradient F (closed form; H = Gᵀ·proj(∂²Ψ/∂F²)·G with F = G·x), bending through its 12×12
    /// one (nested forward-mode AD), so the sum is positive semi-definite plus the inertia's m/dt²
    /// on the diagonal: what Newton's method needs. Assembled in parallel into a sparsity pattern
    /// built once per garment.
    Eigen::SparseMatrix<double> hessian(const MatX3d& x, const MatX3d& x_t, const MatX3d& v_t, const Material& material,
                                        double dt, const EnergyConfig& config, const VertexContacts* next,
                                        const VertexContacts* now, bool project = true) const;

    Index num_vertices() const { return static_cast<Index>(vertex_area_.size()); }
    const VecXd& vertex_area() const { return vertex_area_; }
    /// The rest-state constants, for solvers that evaluate the terms element by element.
    const MatX3i& faces() const { return faces_; }
    const MatX4i& hinges() const { return hinges_; }                  ///< (H×4) edge v0 v1, wings v2 v3
    const VecXd& face_area() const { return face_area_; }             ///< (F) m², 0 for degenerate faces
    const std::vector<Eigen::Matrix2d>& dm_inverse() const { return dm_inverse_; }   ///< (F)
    const VecXd& hinge_rest_angle() const { return hinge_rest_angle_; }              ///< (H) radians
    const VecXd& hinge_weight() const { return hinge_weight_; }       ///< (H) |e|²/(4(A₀+A₁)), 0 if degenerate
    /// (H) per face of the hinge, 1/|n|² of its normal n (length: twice its area) at a quarter of its
    /// rest area: the hinge's bending fades out smoothly as either face collapses below that
    /// share, so the energy stays continuous where a face flips through zero area.
    const std::vector<HingeFade>& hinge_fade() const { return hinge_fade_; }

private:
    MatX3i faces_;
    MatX4i hinges_;
    VecXd face_area_;                               ///< (F) rest areas (0 for degenerate faces)
    std::vector<Eigen::Matrix2d> dm_inverse_;       ///< (F) inverse rest shape matrices
    VecXd hinge_rest_angle_, hinge_weight_;         ///< (H)
    std::vector<HingeFade> hinge_fade_;             ///< (H)
    VecXd vertex_area_;                             ///< (V) a third of the incident rest areas
    Eigen::SparseMatrix<double> pattern_;           ///< the Hessian's sparsity, values zero
    std::vector<int> face_slots_, hinge_slots_, vertex_slots_;   ///< value index of each element entry
};

/// Signed dihedral angle θ = atan2((n0×n1)·ê, n0·n1) of the hinge (v0, v1, v2, v3); 0 when a face is degenerate.
double dihedral_angle(const Vec3d& x0, const Vec3d& x1, const Vec3d& x2, const Vec3d& x3);

}  // namespace pb4u
