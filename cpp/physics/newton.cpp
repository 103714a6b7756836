#include "pb4u/newton.hpp"

#include <algorithm>
#include <cmath>

#include "pb4u/error.hpp"

namespace pb4u {
namespace {

VertexContacts contacts_at(const BodyQuery& body, const MatX3d& x, Scalar radius, std::vector<SurfacePoint>& scratch) {
    body.closest(x.cast<Scalar>(), radius, scratch);
    return vertex_contacts(scratch, static_cast<Index>(x.rows()));
}

}  // namespace

NewtonSolver::NewtonSolver(ConstRef<MatX3> rest, ConstRef<MatX3i> faces) : energy_(rest, faces) {}

NewtonReport NewtonSolver::step(const MatX3d& x_t, const MatX3d& v_t, const Material& m, double dt,
                                const Vec3d& acceleration, const EnergyConfig& config, const BodyQuery* body_next,
                                const VertexContacts* contact_now, const std::vector<std::uint8_t>& pinned,
                                const MatX3d* pin_targets, const NewtonOptions& options, MatX3d& x) {
    const Index V = energy_.num_vertices();
    PB4U_CHECK(x_t.rows() == V && v_t.rows() == V, "Newton needs positions and velocities of ", V, " vertices.");
    const bool has_pins = !pinned.empty();
    PB4U_CHECK(!has_pins || (static_cast<Index>(pinned.size()) == V && pin_targets != nullptr),
               "Pinned vertices need a mask of ", V, " entries and their targets.");
    NewtonReport r;
    double heaviest = 0;
    for (Index i = 0; i < V; ++i) heaviest = std::max(heaviest, m.density * energy_.vertex_area()[i]);
    r.tolerance = options.tolerance * heaviest * kGravity;
    x = x_t + v_t;   // the inertial prediction
    if (has_pins) {
        for (Index i = 0; i < V; ++i) {
            if (pinned[static_cast<size_t>(i)]) x.row(i) = pin_targets->row(i);
        }
    }
    auto free_gradient = [&](MatX3d& g) {
        if (!has_pins) return;
        for (Index i = 0; i < V; ++i) {
            if (pinned[static_cast<size_t>(i)]) g.row(i).setZero();
        }
    };
    MatX3d g;
    const Scalar radius = static_cast<Scalar>(options.contact_radius);
    VertexContacts next;
    if (body_next != nullptr) next = contacts_at(*body_next, x, radius, contacts_);
    const VertexContacts* next_ptr = body_next != nullptr ? &next : nullptr;
    EnergyTerms terms = energy_.terms(x, x_t, v_t, m, dt, acceleration, config, next_ptr, contact_now, &g);
    r.start_energy = terms.total();
    for (r.iterations = 0; r.iterations <= options.max_iterations; ++r.iterations) {
        free_gradient(g);
        r.gradient_norm = g.cwiseAbs().maxCoeff();
        r.energy_history.push_back(terms.total());
        r.gradient_history.push_back(r.gradient_norm);
        if (r.gradient_norm <= r.tolerance) {
            r.converged = true;
            break;
        }
        if (r.iterations == options.max_iterations) break;
        const bool project = r.gradient_norm > options.exact_below * r.tolerance;
        Eigen::SparseMatrix<double> H = energy_.hessian(x, x_t, v_t, m, dt, config, next_ptr, contact_now, project);
        if (has_pins) {
            // eliminate pinned coordinates: identity rows and columns
            for (int k = 0; k < H.outerSize(); ++k) {
                for (Eigen::SparseMatrix<double>::InnerIterator it(H, k); it; ++it) {
                    const bool row_pinned = pinned[static_cast<size_t>(it.row() / 3)] != 0;
                    const bool col_pinned = pinned[static_cast<size_t>(it.col() / 3)] != 0;
                    if (row_pinned || col_pinned) it.valueRef() = it.row() == it.col() ? 1.0 : 0.0;
                }
            }
        }
        H.makeCompressed();
        r.largest_shift = std::max(r.largest_shift, cholesky_.factorize(H));
        const Eigen::VectorXd gv = Eigen::Map<const Eigen::VectorXd>(g.data(), g.size());
        const Eigen::VectorXd dv = -cholesky_.solve(gv);
        const MatX3d dx = Eigen::Map<const MatX3d>(dv.data(), V, 3);
        const double slope = gv.dot(dv);
        const double e0 = terms.total();
        double alpha = 1.0;
        MatX3d trial;
        EnergyTerms trial_terms;
        bool accepted = false;
        for (int ls = 0; ls < options.line_search_steps; ++ls, alpha *= 0.5) {
            trial = x + alpha * dx;
            // the current contacts, linearised: re-queried once the step is taken
            trial_terms = energy_.terms(trial, x_t, v_t, m, dt, acceleration, config, next_ptr, contact_now, nullptr);
            if (trial_terms.total() <= e0 + 1e-4 * alpha * slope) {
                accepted = true;
                break;
            }
        }
        if (!accepted) {   // no descent left at this precision: report as not converged
            r.line_search_failures = 1;
            break;
        }
        x = trial;
        if (body_next != nullptr && r.iterations < options.requery_iterations) next = contacts_at(*body_next, x, radius, contacts_);
        terms = energy_.terms(x, x_t, v_t, m, dt, acceleration, config, next_ptr, contact_now, &g);
    }
    r.terms = terms;
    r.energy = terms.total();
    return r;
}

}  // namespace pb4u
