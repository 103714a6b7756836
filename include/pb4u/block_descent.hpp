#pragma once
/// Vertex block descent (Chen et al., "Vertex Block Descent", SIGGRAPH 2024) on the incremental
/// potential of pb4u::Energy: Gauss–Seidel over vertices, each vertex moved by one 3×3 Newton step
/// on its own energy (its inertia, gravity and wind, incident faces and hinges, body contact and
/// friction) with a backtracking check that its local energy never rises. The vertex's 3×3
/// Hessian holds its exact StVK corner blocks, the Gauss–Newton part k·w·∇θ∇θᵀ of its hinges, the
/// collision and friction terms and the inertia's m/dt²; where that sum is not positive definite,
/// all but the inertia is projected to positive semi-definite first. Vertices are coloured once
/// per garment so that no two of a colour share a face or a hinge; one colour is updated in
/// parallel, and the result is the same on any number of threads. A vertex outside the body is
/// not moved past 90% of its distance to the tangent plane at its body point. Pins are hard
/// constraints. A step allocates nothing after the first.
#include <cstdint>
#include <vector>

#include "pb4u/body_query.hpp"
#include "pb4u/energy.hpp"

namespace pb4u {

struct BlockDescentOptions {
    int iterations = 20;              ///< sweeps over every colour
    double contact_radius = 0.03;     ///< m, body points within it enter the collision term
    /// Body contacts (nearest point and normal per vertex) are queried before each of the first
    /// this many sweeps (at least the first), then held: a contact moved by a re-query changes the
    /// potential by its float rounding, more than the last sweeps gain. A re-query asks again only
    /// for the vertices that moved by more than 5% of their distance to the body (of the contact
    /// radius where none was found) since their last query, from their earlier body face.
    int requery_iterations = 8;
    int line_search_steps = 8;        ///< halvings of a vertex's step before it stays put
    /// Chebyshev acceleration (VBD §3.8) with this estimate of the sweeps' spectral radius, in
    /// [0, 1); 0 turns it off. x⁽ⁿ⁾ = x⁽ⁿ⁻²⁾ + ωₙ(x̄⁽ⁿ⁾ − x⁽ⁿ⁻²⁾), ω₁ = 1, ω₂ = 2/(2 − ρ²),
    /// ωₙ = 4/(4 − ρ²ωₙ₋₁). An accelerated iterate is kept only where it lowers the potential
    /// below the sweep's (the sequence restarts at ω₁ otherwise), and a vertex is not extrapolated
    /// past its contact bound, so the potential still falls every sweep and no vertex enters the body.
    /// In 200 sweeps 0.999 took a hanging 21×21 sheet to 5e-12 of its initial gap to the optimum and
    /// the Lv1 t-shirt on the body to 7e-4 (0.99: 4e-7 and 3e-3; plain sweeps: 3e-3 and 1e-2).
    double chebyshev_rho = 0.999;
    /// Evaluate the whole potential after every sweep (a full evaluation each, with allocations):
    /// fills BlockDescentReport::energy_history.
    bool record_energy = false;
    /// Time each iteration with the steady clock: fills BlockDescentReport::sweep_ms and
    /// iteration_ms (allocates).
    bool record_time = false;
    /// refine only: before the sweeps, compare the potential at the guess, at the inertial
    /// prediction and, when no vertex of either is within the contact radius of the body, at the
    /// inertial prediction moved by the external acceleration (x_t + v_t + dt²·a); each with its own
    /// body contacts. The sweeps start from the lowest, so that a guess worse than coasting costs no
    /// more than block descent from the inertial start, and free fall is exact.
    bool start_search = false;
    /// With start_search: judge each candidate start by the potential after this many iterations
    /// from it (these options' own, each with its contacts), not by its own potential, and run the
    /// iterations from the one that ends lowest. A start's potential is mostly its contact, which
    /// the sweeps remove first, so the lower start is not always the better one for the sweeps
    /// (docs/TRAINING.md, the probe's search by sweeps). Costs this many iterations for each
    /// candidate; 0: by the starts' own potentials.
    int start_sweeps = 0;
    /// Before each sweep, move the whole garment by one Newton step on the translation that lowers
    /// the potential most (its three components, halved until the potential falls; no vertex
    /// crosses its contact bound). A translation changes only the vertices' own terms (inertia, gravity and
    /// wind, collision, friction), not the membrane or bending, so it costs a few passes over the
    /// vertices; it gives the garment at once the mean motion that the forces on it ask for, which
    /// sweeps carry across a large garment only slowly (a shirt resting on the shoulders keeps
    /// sliding down at the speed it had). Not with pins.
    bool rigid_shift = true;
};

/// Where refine's sweeps started (BlockDescentOptions::start_search).
enum class BlockDescentStart {
    Guess,         ///< the guess, e.g. the network's step
    Inertial,      ///< the inertial prediction x_t + v_t
    Accelerated,   ///< the inertial prediction moved by the external acceleration, x_t + v_t + dt²·a
};
/// "guess", "inertial" or "accelerated".
const char* start_name(BlockDescentStart start);

struct BlockDescentReport {
    int iterations = 0;                   ///< sweeps done
    std::vector<double> energy_history;   ///< with record_energy: total at the start, then after each sweep
    /// with record_time, per iteration: ms of its sweep (the colours' vertex solves), and ms of the
    /// whole iteration (with its body query, rigid shift and Chebyshev step)
    std::vector<double> sweep_ms, iteration_ms;
    Index rejected = 0;                   ///< vertex steps of the last sweep the energy check refused
    int accelerated = 0;                  ///< sweeps whose Chebyshev extrapolation was kept
    double largest_move = 0.0;            ///< m, the largest vertex displacement of the last sweep
    double shift = 0.0;                   ///< m, the length of the sum of the rigid shifts (rigid_shift)
    /// refine with start_search: where the sweeps started (BlockDescentStart::Guess without it)
    BlockDescentStart start = BlockDescentStart::Guess;
};

class BlockDescent {
public:
    /// Builds the energy's rest constants, each vertex's incident faces and hinges, and the colouring.
    BlockDescent(ConstRef<MatX3> rest, ConstRef<MatX3i> faces);

    /// One frame from the inertial prediction x_t + v_t (v_t per frame): `options.iterations` sweeps.
    /// `body_next` (the BVH at t+1) gives the collision contacts, `contact_now` the friction contacts
    /// at t (either may be null). `pinned` (V, may be empty) marks vertices held at `pin_targets`.
    /// Writes x_{t+1} into x (V×3).
    BlockDescentReport step(const MatX3d& x_t, const MatX3d& v_t, const Material& material, double dt,
                            const Vec3d& acceleration, const EnergyConfig& config, const BodyQuery* body_next,
                            const VertexContacts* contact_now, const std::vector<std::uint8_t>& pinned,
                            const MatX3d* pin_targets, const BlockDescentOptions& options, MatX3d& x);

    /// The same sweeps from the guess already in x (V×3), e.g. the network's step; pinned vertices
    /// are set to their targets first. With zero iterations x is left as it is. With
    /// options.start_search, `inertial` (V×3, null: x_t + v_t with the pins at their targets) is the
    /// inertial prediction the search compares with, e.g. after a step filter.
    BlockDescentReport refine(const MatX3d& x_t, const MatX3d& v_t, const Material& material, double dt,
                              const Vec3d& acceleration, const EnergyConfig& config, const BodyQuery* body_next,
                              const VertexContacts* contact_now, const std::vector<std::uint8_t>& pinned,
                              const MatX3d* pin_targets, const BlockDescentOptions& options, MatX3d& x,
                              const MatX3d* inertial = nullptr);

    const Energy& energy() const { return energy_; }
    int num_colours() const { return static_cast<int>(colour_start_.size()) - 1; }
    /// (V) the colour of each vertex, in [0, num_colours()).
    const std::vector<int>& colours() const { return colour_; }

    struct Frame;   ///< one frame's inputs, shared by the per-vertex solves

private:
    /// One thread's scratch for the vertex it solves, one entry per hinge slot of that vertex: the
    /// dihedral angle's unnormalised sine and cosine at x (NaN: none), written by local_derivatives
    /// for local_energy, and δ at the trial position, written by local_energy. Per thread rather
    /// than per slot of every vertex, so that a sweep does not stream them through memory.
    struct VertexScratch {
        std::vector<double> sine, cosine, trial;
    };
    void sweep(const Frame& frame, MatX3d& x, BlockDescentReport& report);
    void update_vertex(const Frame& frame, MatX3d& x, Index i, VertexScratch& scratch);
    /// Vertex i's own terms at xi (inertia, gravity and wind, collision, friction): their energy
    /// and, with `gradient`, their gradient and Hessian (all but the inertia's m/dt² I), the
    /// contact terms measured once for both.
    double vertex_terms(const Frame& frame, Index i, const Vec3d& xi, Vec3d* gradient, Eigen::Matrix3d* hessian) const;
    /// Adds vertex i's contact terms at xi (the body's collision penalty, friction) to `energy`,
    /// and with `gradient` their derivatives to it and `hessian`.
    void add_contact_terms(const Frame& frame, Index i, const Vec3d& xi, double& energy, Vec3d* gradient,
                           Eigen::Matrix3d* hessian) const;
    /// touching_: the vertices with contact terms under this frame's contacts.
    void collect_touching(const Frame& frame);
    /// Vertex i's energy with it at xi; writes its hinges' δ at xi into scratch.trial.
    double local_energy(const Frame& frame, const MatX3d& x, Index i, const Vec3d& xi, VertexScratch& scratch);
    /// Vertex i's energy, gradient and Hessian (all but the inertia's) at x; keeps its hinges'
    /// angles in scratch.sine and scratch.cosine for local_energy.
    double local_derivatives(const Frame& frame, const MatX3d& x, Index i, Vec3d& gradient, Eigen::Matrix3d& hessian,
                             VertexScratch& scratch);
    /// BlockDescentOptions::rigid_shift: moves x by the best translation; returns it.
    Vec3d shift(const Frame& frame, MatX3d& x, double& energy_change);
    /// The body contacts of x; `near`: from this step's earlier ones (BodyQuery::closest_near).
    void query_contacts(const Frame& frame, const MatX3d& x, bool near);
    BlockDescentStart search_start(const Frame& frame, const MatX3d* inertial, MatX3d& x);
    double total_energy(const Frame& frame, const MatX3d& x) const;
    double potential(const Frame& frame, const MatX3d& x, std::vector<double>& deltas);
    void measure_hinges(const MatX3d& x);
    bool within_contact_bound(const Frame& frame, Index i, const Vec3d& from, const Vec3d& to) const;
    bool accelerate(const Frame& frame, double omega, double swept_energy, MatX3d& x, double& energy);

    /// Each vertex's faces and hinges again, one array per field over slots: a vertex's slots
    /// face_slot_[i] hold its faces in the order of the faces' indices, then padding up to whole blocks of the
    /// solve's vector lanes (corners at the vertex itself, weight 0), and its hinge slots likewise but
    /// for a last block of at most half the lanes, which takes only those; vertices follow each other
    /// in the sweeps' order (colour by colour).
    struct FaceSlots {
        std::vector<Index> a, b;
        std::vector<double> da0, da1, db0, db1, di0, di1, area_thickness;
    };
    struct HingeSlots {
        std::vector<Index> v0, v1, v2, v3, hinge;
        std::vector<double> corner, weight;   ///< the vertex's corner (0–3, as a double for the lanes)
        std::vector<double> fade0, fade1;     ///< Energy::hinge_fade of each face
    };
    /// One hinge seen from one of its four corners.
    struct HingeCorner {
        Index v[4] = {0, 0, 0, 0};
        Index hinge = 0;
        int corner = 0;
        double weight = 0.0, rest_angle = 0.0;
        HingeFade fade = {0.0, 0.0};
    };

    Energy energy_;
    std::vector<Index> hinge_start_;                ///< CSR per vertex over hinge_corners_
    std::vector<HingeCorner> hinge_corners_;        ///< each vertex's incident hinges
    std::vector<int> colour_;                         ///< (V)
    std::vector<Index> colour_start_, colour_vertices_;   ///< CSR per colour: its vertices, ascending
    MatX3 query_points_;                              ///< (V×3) float positions for the body queries
    std::vector<SurfacePoint> contacts_;              ///< (V) nearest body point at t+1 of each vertex
    std::vector<double> move_;                        ///< (V) each vertex's move in the current sweep, −1: refused
    std::vector<double> partial_;                     ///< per chunk of the potential's sum
    std::vector<double> gain_;                        ///< (V) each vertex's energy change in the current sweep
    /// (H) each hinge's δ = θ − θ₀ at the current positions, kept as vertices move, so that a
    /// vertex's derivatives need no dihedral angle; the other one is filled by a Chebyshev trial
    std::vector<double> delta_, delta_other_;
    struct SlotRange {
        Index begin = 0, end = 0;
    };
    std::vector<SlotRange> face_slot_, hinge_slot_;   ///< (V) each vertex's slots
    /// The end of vertex i's real hinge slots (the rest of its slots, up to hinge_slot_[i].end, pad).
    Index hinge_real_end(Index i) const {
        return hinge_slot_[static_cast<size_t>(i)].begin +
               (hinge_start_[static_cast<size_t>(i) + 1] - hinge_start_[static_cast<size_t>(i)]);
    }
    /// Every face and every hinge once, for the potential: the faces seen from their first corner
    /// and the hinges from corner 0, in index order, padded to whole blocks of lanes (weight 0)
    FaceSlots faces_;
    HingeSlots hinges_;
    std::vector<Index> face_first_;                   ///< (faces_) each face's first corner
    std::vector<double> hinge_rest_;                  ///< (hinges_) each hinge's rest angle
    FaceSlots face_slots_;
    HingeSlots hinge_slots_;
    std::vector<VertexScratch> scratch_;              ///< one per thread (see VertexScratch)
    Index max_hinge_slots_ = 0;                       ///< the most hinge slots of any vertex
    MatX3d previous_, before_previous_, extrapolated_;   ///< (V×3) Chebyshev's iterates
    MatX3d guess_, coast_;                            ///< (V×3) the start search's ends
    MatX3d trial_;                                    ///< (V×3) BlockDescentOptions::start_sweeps' swept candidate
    /// the rigid shift's sums over one chunk of vertices: the contact terms' energy, gradient and
    /// Hessian with respect to the translation, Σ area·(x − x̃) and Σ area (the inertia's and
    /// gravity's part, up to the density), and whether every vertex kept its contact bound
    struct ShiftSums {
        double energy = 0.0;
        Vec3d gradient = Vec3d::Zero();
        Eigen::Matrix3d hessian = Eigen::Matrix3d::Zero();
        Vec3d moment = Vec3d::Zero();
        double area = 0.0;
        bool inside_bounds = true;
    };
    std::vector<ShiftSums> shift_parts_;
    std::vector<Index> touching_;                     ///< vertices with a body point or a friction contact
};

/// Colours of a greedy colouring (V) of the graph in which two vertices are adjacent when they
/// share a face or a hinge (H×4): no two vertices of one colour appear in the same element.
std::vector<int> colour_vertices(Index num_vertices, ConstRef<MatX3i> faces, ConstRef<MatX4i> hinges);

}  // namespace pb4u
