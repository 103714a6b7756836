#include "pb4u/block_descent.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#if defined(__AVX__)
#include <immintrin.h>
#endif

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include "pb4u/error.hpp"
#include "pb4u/threads.hpp"
#include "../core/parallel.hpp"
#include "elements.hpp"

namespace pb4u {

/// One frame's inputs, read by every per-vertex solve of a step.
struct BlockDescent::Frame {
    const MatX3d* x_t = nullptr;
    const MatX3d* v_t = nullptr;
    Material material;
    double dt = 0.0, inv_dt2 = 0.0;
    Vec3d acceleration = Vec3d::Zero();
    EnergyConfig config;
    const BodyQuery* body = nullptr;
    const VertexContacts* now = nullptr;   ///< friction contacts at t, null without friction
    const std::vector<std::uint8_t>* pinned = nullptr;
    BlockDescentOptions options;
};

namespace {

Vec3d row_of(const MatX3d& x, Index i) { return x.row(i).transpose(); }
Vec3d row_of(const MatX3& x, Index i) { return x.row(i).transpose().cast<double>(); }


/// The friction contact of vertex i at t, when it is close enough to the body to rub on it.
bool rubbing(const BlockDescent::Frame& f, Index i) {
    if (f.now == nullptr || !f.now->active[static_cast<size_t>(i)]) return false;
    const Vec3d n = row_of(f.now->normal, i);
    return (row_of(*f.x_t, i) - row_of(f.now->point, i)).dot(n) < f.config.friction_radius;
}

/// Projects a symmetric 3×3 matrix to positive semi-definite (negative eigenvalues to zero).
Eigen::Matrix3d project_psd3(const Eigen::Matrix3d& h) {
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
    eig.computeDirect(h);
    return eig.eigenvectors() * eig.eigenvalues().cwiseMax(0.0).asDiagonal() * eig.eigenvectors().transpose();
}

/// Solves a·x = b for a symmetric 3×3 matrix by its Cholesky factor, written out (Eigen's LLT of a
/// fixed 3×3 runs its general loops); false when a is not positive definite.
inline bool solve_spd3(const Eigen::Matrix3d& a, const Vec3d& b, Vec3d& x) {
    if (!(a(0, 0) > 0.0)) return false;
    const double l00 = std::sqrt(a(0, 0));
    const double l10 = a(1, 0) / l00, l20 = a(2, 0) / l00;
    const double d11 = a(1, 1) - l10 * l10;
    if (!(d11 > 0.0)) return false;
    const double l11 = std::sqrt(d11);
    const double l21 = (a(2, 1) - l20 * l10) / l11;
    const double d22 = a(2, 2) - l20 * l20 - l21 * l21;
    if (!(d22 > 0.0)) return false;
    const double l22 = std::sqrt(d22);
    const double y0 = b[0] / l00, y1 = (b[1] - l10 * y0) / l11, y2 = (b[2] - l20 * y0 - l21 * y1) / l22;
    x[2] = y2 / l22;
    x[1] = (y1 - l21 * x[2]) / l11;
    x[0] = (y0 - l10 * x[1] - l20 * x[2]) / l00;
    return true;
}

#if defined(_OPENMP)
#define PB4U_LANES _Pragma("omp simd")
#define PB4U_HALF_LANES _Pragma("omp simd simdlen(4)")
#else
#define PB4U_LANES
#define PB4U_HALF_LANES
#endif

/// A vertex's faces and hinges are measured kLanes at a time, one per lane of loops that the
/// compiler turns into vector instructions (the corners are first copied into lane arrays, then
/// measured without branches); each lane sums
/// its elements, and the lanes are added up in a fixed order at the end, the same in the
/// derivatives and in the energy checks, so that the two agree to the last bit at the vertex's
/// own position. A vertex's elements fill whole blocks of kLanes slots (its hinges' last block may
/// be a half one, hinge_slot_count); the slots past them are padding whose corners are the vertex
/// itself, with weight 0.
constexpr int kLanes = 8;
/// A vertex's last block of hinges with at most this many real ones is measured in its first
/// kHalf lanes only (an inner vertex's 12 hinges as 8 + 4 lanes, not 8 + 8): the lanes skipped
/// would have added exact zeros, so every sum is the same to the bit. Its loops ask for 4-wide
/// vectors (simdlen) and hold no 32-bit types: GCC 12 sets a loop's vector width by its narrowest
/// type, and a 32-bit index or flag had given the half block 2-wide vectors.
constexpr int kHalf = kLanes / 2;

/// Calls lane(l) for every lane of a block, or for the first kHalf of a half block (`lanes`), in
/// loops of vector instructions (the caller's lambda is inlined into them).
template <class Lane>
__attribute__((always_inline)) inline void for_lanes(int lanes, const Lane& lane) {
    if (lanes == kLanes) {
        PB4U_LANES
        for (int l = 0; l < kLanes; ++l) lane(l);
    } else {
        PB4U_HALF_LANES
        for (int l = 0; l < kHalf; ++l) lane(l);
    }
}

/// The lanes that a block of a vertex's hinges from slot s0 is measured in (see kHalf); real_end is
/// the end of the vertex's real hinge slots.
inline int block_lanes(Index real_end, Index s0) { return real_end - s0 <= kHalf ? kHalf : kLanes; }

/// Rounds up to whole blocks of lanes.
inline Index whole_blocks(Index n) { return (n + kLanes - 1) / kLanes * kLanes; }

/// A vertex's hinge slots for n hinges: whole blocks, but a last block of at most kHalf hinges
/// (measured in kHalf lanes, see block_lanes) takes only kHalf slots, so that the sweeps read no
/// padding they would not use (an inner vertex's 12 hinges take 12 slots, not 16).
inline Index hinge_slot_count(Index n) {
    const Index whole = n / kLanes * kLanes, rest = n - whole;
    return whole + (rest == 0 ? 0 : rest <= kHalf ? kHalf : kLanes);
}

/// The StVK membrane energy A·h·(μ‖G‖² + ½λ tr(G)²) of a face seen from a corner, with
/// F = (x_a − x_i)·d_aᵀ + (x_b − x_i)·d_bᵀ: its columns (f0, f1) and G = ½(FᵀF − I).
struct FaceLane {
    double f0x, f0y, f0z, f1x, f1y, f1z, g00, g01, g11, energy;
};
inline FaceLane face_lane(double ax, double ay, double az, double bx, double by, double bz, double da0, double da1,
                          double db0, double db1, double area_thickness, double mu, double lambda) {
    FaceLane r;
    r.f0x = da0 * ax + db0 * bx;
    r.f0y = da0 * ay + db0 * by;
    r.f0z = da0 * az + db0 * bz;
    r.f1x = da1 * ax + db1 * bx;
    r.f1y = da1 * ay + db1 * by;
    r.f1z = da1 * az + db1 * bz;
    r.g00 = 0.5 * (r.f0x * r.f0x + r.f0y * r.f0y + r.f0z * r.f0z - 1.0);
    r.g01 = 0.5 * (r.f0x * r.f1x + r.f0y * r.f1y + r.f0z * r.f1z);
    r.g11 = 0.5 * (r.f1x * r.f1x + r.f1y * r.f1y + r.f1z * r.f1z - 1.0);
    const double tr = r.g00 + r.g11;
    r.energy = area_thickness * (mu * (r.g00 * r.g00 + 2.0 * r.g01 * r.g01 + r.g11 * r.g11) + 0.5 * lambda * tr * tr);
    return r;
}

/// ½ k w s δ², a hinge's bending energy with its fade s.
inline double hinge_lane_energy(double bending, double weight, double delta, double fade) {
    return 0.5 * bending * weight * fade * delta * delta;
}

/// A hinge's fade s(r0)·s(r1), r_f = |n_f|²·c_f (detail::hinge_fade, without branches): a0 and a1
/// its faces' |n|², c0 and c1 their fade constants.
inline double lane_fade(double a0, double c0, double a1, double c1) {
    const double r0 = std::min(a0 * c0, 1.0), r1 = std::min(a1 * c1, 1.0);
    return (r0 * r0 * (3.0 - 2.0 * r0)) * (r1 * r1 * (3.0 - 2.0 * r1));
}

/// The lanes' sum, in lane order.
inline double lane_sum(const double* v) {
    double sum = 0.0;
    for (int l = 0; l < kLanes; ++l) sum += v[l];
    return sum;
}

/// Copies the points p[0..kLanes) (three coordinates each) into lanes of x, y and z. With AVX, four
/// points at a time are loaded whole and transposed in registers, and the lanes are written by
/// full-width stores: the lanes' vector loads that follow cannot be served from the narrower
/// stores of a scalar copy, and stalled on them.
inline void gather_points(const double* const* p, double* x, double* y, double* z, int n = kLanes) {
#if defined(__AVX__)
    const __m256i first_three = _mm256_set_epi64x(0, -1, -1, -1);
    for (int g = 0; g < n; g += 4) {
        const __m256d r0 = _mm256_maskload_pd(p[g], first_three), r1 = _mm256_maskload_pd(p[g + 1], first_three);
        const __m256d r2 = _mm256_maskload_pd(p[g + 2], first_three), r3 = _mm256_maskload_pd(p[g + 3], first_three);
        const __m256d xz01 = _mm256_unpacklo_pd(r0, r1), y01 = _mm256_unpackhi_pd(r0, r1);
        const __m256d xz23 = _mm256_unpacklo_pd(r2, r3), y23 = _mm256_unpackhi_pd(r2, r3);
        _mm256_store_pd(x + g, _mm256_permute2f128_pd(xz01, xz23, 0x20));
        _mm256_store_pd(y + g, _mm256_permute2f128_pd(y01, y23, 0x20));
        _mm256_store_pd(z + g, _mm256_permute2f128_pd(xz01, xz23, 0x31));
    }
#else
    for (int l = 0; l < n; ++l) {
        x[l] = p[l][0];
        y[l] = p[l][1];
        z[l] = p[l][2];
    }
#endif
}

/// Copies the corners a and b of the faces in slots [s0, s0 + kLanes) into q (coordinate-major).
template <class Slots>
inline void gather_faces(const Slots& fs, const double* X, Index s0, double (*q)[kLanes]) {
    const double* a[kLanes];
    const double* b[kLanes];
    for (int l = 0; l < kLanes; ++l) {
        const size_t k = static_cast<size_t>(s0 + l);
        a[l] = X + 3 * static_cast<size_t>(fs.a[k]);
        b[l] = X + 3 * static_cast<size_t>(fs.b[k]);
    }
    gather_points(a, q[0], q[1], q[2]);
    gather_points(b, q[3], q[4], q[5]);
}

/// A hinge's edge e = x1 − x0, its wings' normals n0 = e × (x2 − x0) and n1 = (x3 − x0) × e, and
/// the dihedral angle's sine and cosine scaled by |e|·|n0|·|n1|: (n0 × n1)·e and (n0·n1)|e|
/// (|e| clamped at 1e-30), from lane l of gathered corners.
struct HingeGeometry {
    double ex, ey, ez, n0x, n0y, n0z, n1x, n1y, n1z, len2, len, clamped, sine, cosine;
};
inline HingeGeometry hinge_geometry(const double (*q)[kLanes], int l) {
    HingeGeometry h;
    const double x0 = q[0][l], y0 = q[1][l], z0 = q[2][l];
    h.ex = q[3][l] - x0;
    h.ey = q[4][l] - y0;
    h.ez = q[5][l] - z0;
    const double ax = q[6][l] - x0, ay = q[7][l] - y0, az = q[8][l] - z0;
    const double bx = q[9][l] - x0, by = q[10][l] - y0, bz = q[11][l] - z0;
    h.n0x = h.ey * az - h.ez * ay;
    h.n0y = h.ez * ax - h.ex * az;
    h.n0z = h.ex * ay - h.ey * ax;
    h.n1x = by * h.ez - bz * h.ey;
    h.n1y = bz * h.ex - bx * h.ez;
    h.n1z = bx * h.ey - by * h.ex;
    h.len2 = h.ex * h.ex + h.ey * h.ey + h.ez * h.ez;
    h.len = std::sqrt(h.len2);
    h.clamped = std::max(h.len, 1e-30);
    const double cx = h.n0y * h.n1z - h.n0z * h.n1y, cy = h.n0z * h.n1x - h.n0x * h.n1z, cz = h.n0x * h.n1y - h.n0y * h.n1x;
    h.sine = cx * h.ex + cy * h.ey + cz * h.ez;
    h.cosine = (h.n0x * h.n1x + h.n0y * h.n1y + h.n0z * h.n1z) * h.clamped;
    return h;
}

/// lane_fade of a hinge's geometry.
inline double lane_fade(const HingeGeometry& h, double c0, double c1) {
    return lane_fade(h.n0x * h.n0x + h.n0y * h.n0y + h.n0z * h.n0z, c0, h.n1x * h.n1x + h.n1y * h.n1y + h.n1z * h.n1z, c1);
}

/// The same for the four corners of the hinges in slots [s0, s0 + kLanes); with `at`, the
/// vertex's own corner is taken from there (its trial position).
template <class Slots>
inline void gather_hinges(const Slots& hs, const double* X, const double* at, Index s0, double (*q)[kLanes],
                          int n = kLanes) {
    const double* p[4][kLanes];
    for (int l = 0; l < n; ++l) {
        const size_t k = static_cast<size_t>(s0 + l);
        const Index v[4] = {hs.v0[k], hs.v1[k], hs.v2[k], hs.v3[k]};
        const int own = static_cast<int>(hs.corner[k]);
        for (int corner = 0; corner < 4; ++corner)
            p[corner][l] = at != nullptr && corner == own ? at : X + 3 * static_cast<size_t>(v[corner]);
    }
    for (int corner = 0; corner < 4; ++corner) gather_points(p[corner], q[3 * corner], q[3 * corner + 1], q[3 * corner + 2], n);
}

/// Each hinge's δ (`delta`, kept at x) of the hinges in slots [s0, s0 + n), read before the lanes: the
/// lanes then hold no 32-bit index, which would set their vectors' width by its own (see kHalf).
template <class Slots>
inline void gather_deltas(const Slots& hs, const std::vector<double>& delta, Index s0, int n, double* out) {
    for (int l = 0; l < n; ++l) out[l] = delta[static_cast<size_t>(hs.hinge[static_cast<size_t>(s0 + l)])];
}

/// One face seen from one of its corners i (the constructor's scratch, copied into the slots): with
/// a and b the other two corners, F = (x_a − x_i)·d_aᵀ + (x_b − x_i)·d_bᵀ, and d_i = −d_a − d_b.
struct FaceCorner {
    Index a = 0, b = 0;
    double da[2] = {0, 0}, db[2] = {0, 0}, di[2] = {0, 0};
    double area_thickness = 0.0;   ///< A·h; 0 for a face without area (skipped)
};

}  // namespace

std::vector<int> colour_vertices(Index num_vertices, ConstRef<MatX3i> faces, ConstRef<MatX4i> hinges) {
    PB4U_CHECK(num_vertices >= 0, "The number of vertices must not be negative.");
    std::vector<std::vector<Index>> adjacent(static_cast<size_t>(num_vertices));
    auto connect = [&](const Index* v, int n) {
        for (int a = 0; a < n; ++a) {
            PB4U_CHECK(v[a] >= 0 && v[a] < num_vertices, "Element vertex ", v[a], " is not a vertex of the garment.");
            for (int b = 0; b < n; ++b) {
                if (a != b) adjacent[static_cast<size_t>(v[a])].push_back(v[b]);
            }
        }
    };
    for (Eigen::Index f = 0; f < faces.rows(); ++f) {
        const Index v[3] = {faces(f, 0), faces(f, 1), faces(f, 2)};
        connect(v, 3);
    }
    for (Eigen::Index h = 0; h < hinges.rows(); ++h) {
        const Index v[4] = {hinges(h, 0), hinges(h, 1), hinges(h, 2), hinges(h, 3)};
        connect(v, 4);
    }
    // greedy, most-connected first: the smallest colour no coloured neighbour has
    std::vector<Index> order(static_cast<size_t>(num_vertices));
    for (Index i = 0; i < num_vertices; ++i) order[static_cast<size_t>(i)] = i;
    for (std::vector<Index>& a : adjacent) {
        std::sort(a.begin(), a.end());
        a.erase(std::unique(a.begin(), a.end()), a.end());
    }
    std::stable_sort(order.begin(), order.end(), [&](Index a, Index b) {
        return adjacent[static_cast<size_t>(a)].size() > adjacent[static_cast<size_t>(b)].size();
    });
    std::vector<int> colour(static_cast<size_t>(num_vertices), -1);
    std::vector<Index> taken;   // taken[c] == i: colour c is used by a neighbour of i
    for (const Index i : order) {
        for (const Index j : adjacent[static_cast<size_t>(i)]) {
            const int c = colour[static_cast<size_t>(j)];
            if (c < 0) continue;
            if (static_cast<size_t>(c) >= taken.size()) taken.resize(static_cast<size_t>(c) + 1, -1);
            taken[static_cast<size_t>(c)] = i;
        }
        int c = 0;
        while (static_cast<size_t>(c) < taken.size() && taken[static_cast<size_t>(c)] == i) ++c;
        colour[static_cast<size_t>(i)] = c;
    }
    return colour;
}

BlockDescent::BlockDescent(ConstRef<MatX3> rest, ConstRef<MatX3i> faces) : energy_(rest, faces) {
    const Index V = energy_.num_vertices();
    const MatX3i& F = energy_.faces();
    const MatX4i& H = energy_.hinges();
    // each vertex's incident elements (CSR), packed with what its solve reads of them
    auto count = [V](const auto& elements, int corners, std::vector<Index>& start) {
        start.assign(static_cast<size_t>(V) + 1, 0);
        for (Eigen::Index e = 0; e < elements.rows(); ++e)
            for (int c = 0; c < corners; ++c) ++start[static_cast<size_t>(elements(e, c)) + 1];
        for (Index i = 0; i < V; ++i) start[static_cast<size_t>(i) + 1] += start[static_cast<size_t>(i)];
        return std::vector<Index>(start.begin(), start.end() - 1);
    };
    std::vector<Index> face_start;   // CSR per vertex over face_corners
    std::vector<Index> fill = count(F, 3, face_start);
    std::vector<FaceCorner> face_corners(static_cast<size_t>(face_start.back()));
    for (Eigen::Index face = 0; face < F.rows(); ++face) {
        const Eigen::Matrix<double, 2, 3> d = detail::corner_vectors(energy_.dm_inverse()[static_cast<size_t>(face)]);
        const double area = energy_.face_area()[static_cast<Index>(face)];
        for (int c = 0; c < 3; ++c) {
            const int a = (c + 1) % 3, b = (c + 2) % 3;
            FaceCorner& fc = face_corners[static_cast<size_t>(fill[static_cast<size_t>(F(face, c))]++)];
            fc.a = F(face, a);
            fc.b = F(face, b);
            for (int r = 0; r < 2; ++r) {
                fc.da[r] = d(r, a);
                fc.db[r] = d(r, b);
                fc.di[r] = d(r, c);
            }
            fc.area_thickness = area * kThickness;
        }
    }
    fill = count(H, 4, hinge_start_);
    hinge_corners_.assign(static_cast<size_t>(hinge_start_.back()), HingeCorner{});
    for (Eigen::Index h = 0; h < H.rows(); ++h) {
        for (int c = 0; c < 4; ++c) {
            HingeCorner& hc = hinge_corners_[static_cast<size_t>(fill[static_cast<size_t>(H(h, c))]++)];
            for (int k = 0; k < 4; ++k) hc.v[k] = H(h, k);
            hc.hinge = static_cast<Index>(h);
            hc.corner = c;
            hc.weight = energy_.hinge_weight()[static_cast<Index>(h)];
            hc.rest_angle = energy_.hinge_rest_angle()[static_cast<Index>(h)];
            hc.fade = energy_.hinge_fade()[static_cast<size_t>(h)];
        }
    }
    colour_ = colour_vertices(V, F, H);
    const int colours = V == 0 ? 0 : *std::max_element(colour_.begin(), colour_.end()) + 1;
    colour_start_.assign(static_cast<size_t>(colours) + 1, 0);
    for (const int c : colour_) ++colour_start_[static_cast<size_t>(c) + 1];
    for (int c = 0; c < colours; ++c) colour_start_[static_cast<size_t>(c) + 1] += colour_start_[static_cast<size_t>(c)];
    colour_vertices_.assign(static_cast<size_t>(V), 0);
    fill.assign(colour_start_.begin(), colour_start_.end() - 1);
    for (Index i = 0; i < V; ++i) colour_vertices_[static_cast<size_t>(fill[static_cast<size_t>(colour_[static_cast<size_t>(i)])]++)] = i;
    query_points_.resize(V, 3);
    delta_.assign(static_cast<size_t>(H.rows()), 0.0);
    delta_other_.assign(static_cast<size_t>(H.rows()), 0.0);
    // the same, in blocks of lanes (see kLanes)
    face_slot_.assign(static_cast<size_t>(V), SlotRange{});
    hinge_slot_.assign(static_cast<size_t>(V), SlotRange{});
    Index face_end = 0, hinge_end = 0;
    for (const Index i : colour_vertices_) {   // in the sweeps' order, so that they read the slots in turn
        const size_t u = static_cast<size_t>(i);
        face_slot_[u] = {face_end, face_end + whole_blocks(face_start[u + 1] - face_start[u])};
        hinge_slot_[u] = {hinge_end, hinge_end + hinge_slot_count(hinge_start_[u + 1] - hinge_start_[u])};
        face_end = face_slot_[u].end;
        hinge_end = hinge_slot_[u].end;
        max_hinge_slots_ = std::max(max_hinge_slots_, hinge_slot_[u].end - hinge_slot_[u].begin);
    }
    const size_t nfs = static_cast<size_t>(face_end), nhs = static_cast<size_t>(hinge_end);
    FaceSlots& fs = face_slots_;
    for (std::vector<Index>* v : {&fs.a, &fs.b}) v->assign(nfs, 0);
    for (std::vector<double>* v : {&fs.da0, &fs.da1, &fs.db0, &fs.db1, &fs.di0, &fs.di1, &fs.area_thickness}) v->assign(nfs, 0.0);
    HingeSlots& hs = hinge_slots_;
    for (std::vector<Index>* v : {&hs.v0, &hs.v1, &hs.v2, &hs.v3, &hs.hinge}) v->assign(nhs, 0);
    for (std::vector<double>* v : {&hs.corner, &hs.weight, &hs.fade0, &hs.fade1}) v->assign(nhs, 0.0);
    for (Index i = 0; i < V; ++i) {
        const size_t u = static_cast<size_t>(i);
        for (Index s = face_slot_[u].begin; s < face_slot_[u].end; ++s) {
            const size_t k = static_cast<size_t>(s);
            const Index c = face_start[u] + (s - face_slot_[u].begin);
            fs.a[k] = fs.b[k] = i;   // padding: a face of weight 0 at the vertex
            if (c >= face_start[u + 1]) continue;
            const FaceCorner& fc = face_corners[static_cast<size_t>(c)];
            if (fc.area_thickness == 0.0) continue;   // no area at rest: no membrane energy
            fs.a[k] = fc.a;
            fs.b[k] = fc.b;
            fs.da0[k] = fc.da[0];
            fs.da1[k] = fc.da[1];
            fs.db0[k] = fc.db[0];
            fs.db1[k] = fc.db[1];
            fs.di0[k] = fc.di[0];
            fs.di1[k] = fc.di[1];
            fs.area_thickness[k] = fc.area_thickness;
        }
        for (Index s = hinge_slot_[u].begin; s < hinge_slot_[u].end; ++s) {
            const size_t k = static_cast<size_t>(s);
            const Index c = hinge_start_[u] + (s - hinge_slot_[u].begin);
            hs.v0[k] = hs.v1[k] = hs.v2[k] = hs.v3[k] = i;   // padding: a hinge of weight 0 at the vertex
            if (c >= hinge_start_[u + 1]) continue;
            const HingeCorner& hc = hinge_corners_[static_cast<size_t>(c)];
            hs.v0[k] = hc.v[0];
            hs.v1[k] = hc.v[1];
            hs.v2[k] = hc.v[2];
            hs.v3[k] = hc.v[3];
            hs.hinge[k] = hc.hinge;
            hs.corner[k] = hc.corner;
            hs.weight[k] = hc.weight;
            hs.fade0[k] = hc.fade[0];
            hs.fade1[k] = hc.fade[1];
        }
    }
    // every face and hinge once, for the potential (see faces_)
    const size_t nf = static_cast<size_t>(whole_blocks(static_cast<Index>(F.rows())));
    const size_t nh = static_cast<size_t>(whole_blocks(static_cast<Index>(H.rows())));
    face_first_.assign(nf, 0);
    for (std::vector<Index>* v : {&faces_.a, &faces_.b}) v->assign(nf, 0);
    for (std::vector<double>* v : {&faces_.da0, &faces_.da1, &faces_.db0, &faces_.db1, &faces_.area_thickness}) v->assign(nf, 0.0);
    for (Eigen::Index face = 0; face < F.rows(); ++face) {
        const size_t k = static_cast<size_t>(face);
        const double area = energy_.face_area()[static_cast<Index>(face)];
        if (area == 0.0) continue;   // no area at rest: no membrane energy (padding)
        const Eigen::Matrix<double, 2, 3> d = detail::corner_vectors(energy_.dm_inverse()[k]);
        face_first_[k] = F(face, 0);
        faces_.a[k] = F(face, 1);
        faces_.b[k] = F(face, 2);
        faces_.da0[k] = d(0, 1);
        faces_.da1[k] = d(1, 1);
        faces_.db0[k] = d(0, 2);
        faces_.db1[k] = d(1, 2);
        faces_.area_thickness[k] = area * kThickness;
    }
    hinge_rest_.assign(nh, 0.0);
    for (std::vector<Index>* v : {&hinges_.v0, &hinges_.v1, &hinges_.v2, &hinges_.v3, &hinges_.hinge}) v->assign(nh, 0);
    for (std::vector<double>* v : {&hinges_.corner, &hinges_.weight, &hinges_.fade0, &hinges_.fade1}) v->assign(nh, 0.0);
    for (Eigen::Index h = 0; h < H.rows(); ++h) {
        const size_t k = static_cast<size_t>(h);
        hinges_.v0[k] = H(h, 0);
        hinges_.v1[k] = H(h, 1);
        hinges_.v2[k] = H(h, 2);
        hinges_.v3[k] = H(h, 3);
        hinges_.hinge[k] = static_cast<Index>(h);
        hinges_.weight[k] = energy_.hinge_weight()[static_cast<Index>(h)];
        hinges_.fade0[k] = energy_.hinge_fade()[k][0];
        hinges_.fade1[k] = energy_.hinge_fade()[k][1];
        hinge_rest_[k] = energy_.hinge_rest_angle()[static_cast<Index>(h)];
    }
    shift_parts_.assign(32, ShiftSums{});
    touching_.reserve(static_cast<size_t>(V));
}

void BlockDescent::add_contact_terms(const Frame& f, Index i, const Vec3d& xi, double& e, Vec3d* g,
                                     Eigen::Matrix3d* hess) const {
    if (f.body != nullptr) {
        const SurfacePoint& c = contacts_[static_cast<size_t>(i)];
        if (c.found()) {
            const Vec3d n = c.normal.cast<double>();
            const double depth = std::max(f.config.collision_epsilon - (xi - c.point.cast<double>()).dot(n), 0.0);
            const double w = f.config.collision_weight;
            e += w * depth * depth * depth;
            if (g != nullptr) {
                *g -= 3.0 * w * depth * depth * n;
                *hess += 6.0 * w * depth * n * n.transpose();
            }
        }
    }
    if (rubbing(f, i)) {
        const double mass = f.material.density * energy_.vertex_area()[i];
        const Vec3d n = row_of(f.now->normal, i);
        const Vec3d slip = xi - (row_of(*f.x_t, i) + row_of(f.now->body_motion, i));
        const Vec3d tangential = slip - slip.dot(n) * n;
        const double s = f.config.slip_smoothing;
        const double smooth = std::sqrt(tangential.squaredNorm() + s * s);
        const double k = f.config.friction * kGravity * mass;
        e += k * (smooth - s);
        if (g != nullptr) {
            const Eigen::Matrix3d P = Eigen::Matrix3d::Identity() - n * n.transpose();
            *g += k * tangential / smooth;
            *hess += k * (P / smooth - tangential * tangential.transpose() / (smooth * smooth * smooth));
        }
    }
}

void BlockDescent::collect_touching(const Frame& f) {
    touching_.clear();   // its capacity is V: no allocation
    const Index V = energy_.num_vertices();
    for (Index i = 0; i < V; ++i) {
        if ((f.body != nullptr && contacts_[static_cast<size_t>(i)].found()) || rubbing(f, i)) touching_.push_back(i);
    }
}

double BlockDescent::vertex_terms(const Frame& f, Index i, const Vec3d& xi, Vec3d* g, Eigen::Matrix3d* hess) const {
    const double mass = f.material.density * energy_.vertex_area()[i];
    const Vec3d xt = row_of(*f.x_t, i);
    double e = 0.5 * mass * f.inv_dt2 * (xi - xt - row_of(*f.v_t, i)).squaredNorm() - mass * (xi - xt).dot(f.acceleration);
    if (g != nullptr) {
        *g = mass * f.inv_dt2 * (xi - (xt + row_of(*f.v_t, i))) - mass * f.acceleration;
        hess->setZero();   // all but the inertia's m/dt² I
    }
    add_contact_terms(f, i, xi, e, g, hess);
    return e;
}

namespace {


/// Copies the upper triangle of a 3×3 matrix into its lower one.
inline void mirror_upper(Eigen::Matrix3d& h) {
    h(1, 0) = h(0, 1);
    h(2, 0) = h(0, 2);
    h(2, 1) = h(1, 2);
}


}  // namespace

double BlockDescent::local_energy(const Frame& f, const MatX3d& x, Index i, const Vec3d& xi, VertexScratch& scratch) {
    const Material& m = f.material;
    double e = vertex_terms(f, i, xi, nullptr, nullptr);
    const double* X = x.data();
    const double px = xi[0], py = xi[1], pz = xi[2];
    {
        alignas(64) double sum[kLanes] = {};
        const FaceSlots& fs = face_slots_;
        for (Index s0 = face_slot_[static_cast<size_t>(i)].begin; s0 < face_slot_[static_cast<size_t>(i)].end; s0 += kLanes) {
            alignas(64) double q[6][kLanes];   // corners a and b, coordinate-major
            gather_faces(fs, X, s0, q);
            PB4U_LANES
            for (int l = 0; l < kLanes; ++l) {
                const size_t k = static_cast<size_t>(s0 + l);
                const FaceLane r = face_lane(q[0][l] - px, q[1][l] - py, q[2][l] - pz, q[3][l] - px, q[4][l] - py,
                                             q[5][l] - pz, fs.da0[k], fs.da1[k], fs.db0[k], fs.db1[k],
                                             fs.area_thickness[k], m.mu, m.lambda);
                sum[l] += r.energy;
            }
        }
        e += lane_sum(sum);
    }
    if (m.bending == 0.0) return e;
    // each hinge's angle turned from its value at x, θ' = θ + atan2(sin(θ' − θ), cos(θ' − θ)),
    // with the sine and cosine of the difference from the two (unnormalised) pairs (sine,
    // cosine), scaled by |e|: (n0 × n1)·e and (n0·n1)|e|, as local_derivatives kept them; the
    // arctangent by its series to t¹⁷ (remainder below 1e-18 of the result) where |t| = |y/x| ≤
    // 1/8, which covers nearly every trial; the other hinges by std::atan2 or, where no angle was
    // kept or the hinge is degenerate, measured afresh
    constexpr double pi = 3.14159265358979323846;
    const HingeSlots& hs = hinge_slots_;
    const Index first = hinge_slot_[static_cast<size_t>(i)].begin, last = hinge_slot_[static_cast<size_t>(i)].end;
    const Index real_end = hinge_real_end(i);
    alignas(64) double sum[kLanes] = {};
    alignas(64) double y[kLanes], xx[kLanes], energy[kLanes], fade[kLanes];
    // 0: series, 1: std::atan2, 2: measured afresh (64-bit, as wide as the doubles: a narrower type
    // would set the vectors' lanes by its own width, and give the half block 2-wide vectors)
    alignas(64) std::int64_t route[kLanes];
    for (Index s0 = first; s0 < last; s0 += kLanes) {
        const int lanes = block_lanes(real_end, s0);
        double* trial = scratch.trial.data() + (s0 - first);
        const double* sines = scratch.sine.data() + (s0 - first);
        const double* cosines = scratch.cosine.data() + (s0 - first);
        alignas(64) double q[12][kLanes];   // the four corners, coordinate-major, the vertex at xi
        gather_hinges(hs, X, xi.data(), s0, q, lanes);
        alignas(64) double deltas[kLanes];
        gather_deltas(hs, delta_, s0, lanes, deltas);
        const auto lane = [&](int l) __attribute__((always_inline)) {
            const size_t k = static_cast<size_t>(s0 + l);
            const HingeGeometry h = hinge_geometry(q, l);
            const double sine = h.sine, cosine = h.cosine, len = h.clamped;
            const double s0v = sines[l], c0v = cosines[l];
            const bool fresh = !(s0v == s0v) | !(sine * sine + cosine * cosine > 1e-40 * len * len);
            const double yy = sine * c0v - cosine * s0v, xv = cosine * c0v + sine * s0v;
            const bool series = (xv > 0.0) & (std::abs(yy) <= 0.125 * xv);
            const double t = series ? yy / xv : 0.0;
            double dl = deltas[l] + t * detail::atan_series<17>(t * t);
            dl = dl > pi ? dl - 2.0 * pi : dl;
            dl = dl <= -pi ? dl + 2.0 * pi : dl;
            trial[l] = dl;
            const double s = lane_fade(h, hs.fade0[k], hs.fade1[k]);
            fade[l] = s;
            energy[l] = hinge_lane_energy(m.bending, hs.weight[k], dl, s);
            y[l] = yy;
            xx[l] = xv;
            const std::int64_t r = fresh ? 2 : series ? 0 : 1;
            route[l] = r;
        };
        for_lanes(lanes, lane);
        std::int64_t slow = 0;
        for (int l = 0; l < lanes; ++l) slow |= route[l];
        if (slow != 0) {
            const int n = static_cast<int>(std::min<Index>(kLanes, real_end - s0));
            for (int l = 0; l < n; ++l) {
                if (route[l] == 0) continue;
                const size_t k = static_cast<size_t>(s0 + l);
                const HingeCorner& hc = hinge_corners_[static_cast<size_t>(hinge_start_[static_cast<size_t>(i)] + (s0 + l - first))];
                double dl;
                if (route[l] == 2) {
                    Vec3d p[4];
                    for (int v = 0; v < 4; ++v) p[v] = row_of(x, hc.v[v]);
                    p[hc.corner] = xi;
                    dl = detail::bend_delta(p[0], p[1], p[2], p[3], hc.rest_angle);
                } else {
                    dl = delta_[static_cast<size_t>(hc.hinge)] + std::atan2(y[l], xx[l]);
                    if (dl > pi) dl -= 2.0 * pi;
                    else if (dl <= -pi) dl += 2.0 * pi;
                }
                trial[l] = dl;
                energy[l] = hinge_lane_energy(m.bending, hs.weight[k], dl, fade[l]);
            }
        }
        for (int l = 0; l < lanes; ++l) sum[l] += energy[l];
    }
    return e + lane_sum(sum);
}

double BlockDescent::local_derivatives(const Frame& f, const MatX3d& x, Index i, Vec3d& g, Eigen::Matrix3d& hess,
                                       VertexScratch& scratch) {
    const Material& m = f.material;
    const Vec3d xi = row_of(x, i);
    // the energy is summed in local_energy's order, so that the two agree to the last bit
    double e = vertex_terms(f, i, xi, &g, &hess);
    const double mu = m.mu, lambda = m.lambda;
    const double* X = x.data();
    const double px = xi[0], py = xi[1], pz = xi[2];
    // per lane: energy, gradient (3) and the upper triangle of the Hessian (6)
    alignas(64) double acc[10][kLanes] = {};
    {
        // per face, S = 2μG + λ tr(G) I; ∂E/∂x_i = A·h·F·S·d_i and the corner's block of the face's
        // Hessian, A·h·((d_iᵀSd_i) I + (μ + λ)(Fd_i)(Fd_i)ᵀ + μ|d_i|² FFᵀ)
        const FaceSlots& fs = face_slots_;
        for (Index s0 = face_slot_[static_cast<size_t>(i)].begin; s0 < face_slot_[static_cast<size_t>(i)].end; s0 += kLanes) {
            alignas(64) double q[6][kLanes];
            gather_faces(fs, X, s0, q);
            PB4U_LANES
            for (int l = 0; l < kLanes; ++l) {
                const size_t k = static_cast<size_t>(s0 + l);
                const double at = fs.area_thickness[k];
                const FaceLane r = face_lane(q[0][l] - px, q[1][l] - py, q[2][l] - pz, q[3][l] - px, q[4][l] - py,
                                             q[5][l] - pz, fs.da0[k], fs.da1[k], fs.db0[k], fs.db1[k], at, mu, lambda);
                const double tr = r.g00 + r.g11;
                const double s00 = 2.0 * mu * r.g00 + lambda * tr, s01 = 2.0 * mu * r.g01, s11 = 2.0 * mu * r.g11 + lambda * tr;
                const double d0 = fs.di0[k], d1 = fs.di1[k];
                const double sd0 = s00 * d0 + s01 * d1, sd1 = s01 * d0 + s11 * d1;
                const double fdx = d0 * r.f0x + d1 * r.f1x, fdy = d0 * r.f0y + d1 * r.f1y, fdz = d0 * r.f0z + d1 * r.f1z;
                const double diagonal = at * (d0 * sd0 + d1 * sd1), along = at * (mu + lambda);
                const double across = at * mu * (d0 * d0 + d1 * d1);
                acc[0][l] += r.energy;
                acc[1][l] += at * (sd0 * r.f0x + sd1 * r.f1x);
                acc[2][l] += at * (sd0 * r.f0y + sd1 * r.f1y);
                acc[3][l] += at * (sd0 * r.f0z + sd1 * r.f1z);
                acc[4][l] += along * fdx * fdx + across * (r.f0x * r.f0x + r.f1x * r.f1x) + diagonal;
                acc[5][l] += along * fdx * fdy + across * (r.f0x * r.f0y + r.f1x * r.f1y);
                acc[6][l] += along * fdx * fdz + across * (r.f0x * r.f0z + r.f1x * r.f1z);
                acc[7][l] += along * fdy * fdy + across * (r.f0y * r.f0y + r.f1y * r.f1y) + diagonal;
                acc[8][l] += along * fdy * fdz + across * (r.f0y * r.f0z + r.f1y * r.f1z);
                acc[9][l] += along * fdz * fdz + across * (r.f0z * r.f0z + r.f1z * r.f1z) + diagonal;
            }
        }
        e += lane_sum(acc[0]);
    }
    if (m.bending != 0.0) {
        // per hinge, E = ½ k w s δ² (s its fade): ∇E = k w s δ ∇θ + ½ k w δ² ∇s and the Hessian's
        // Gauss–Newton part k w s ∇θ ∇θᵀ
        // (its δ ∇²θ part, indefinite, is what a projection would mostly remove), with ∇θ of the
        // corner (detail::dihedral_gradient) where both faces have area; and the dihedral angle's
        // unnormalised sine and cosine at x (detail::dihedral's, times |e|), from which
        // local_energy measures how far a trial position turns it (NaN: measure afresh)
        const double nan = std::numeric_limits<double>::quiet_NaN();
        const HingeSlots& hs = hinge_slots_;
        alignas(64) double sum[kLanes] = {};
        const Index real_end = hinge_real_end(i);
        for (Index s0 = hinge_slot_[static_cast<size_t>(i)].begin; s0 < hinge_slot_[static_cast<size_t>(i)].end; s0 += kLanes) {
            const int lanes = block_lanes(real_end, s0);
            alignas(64) double q[12][kLanes];
            gather_hinges(hs, X, nullptr, s0, q, lanes);
            alignas(64) double deltas[kLanes];
            gather_deltas(hs, delta_, s0, lanes, deltas);
            // the angles go to lane arrays first: a store into a member inside the lanes could
            // alias the slots' fields the lanes read, which keeps the loop scalar
            alignas(64) double sines[kLanes], cosines[kLanes];
            alignas(64) std::int64_t faded[kLanes];   // 64-bit: see route in local_energy
            const auto lane = [&](int l) __attribute__((always_inline)) {
                const size_t k = static_cast<size_t>(s0 + l);
                const HingeGeometry h = hinge_geometry(q, l);
                const double ex = h.ex, ey = h.ey, ez = h.ez, n0x = h.n0x, n0y = h.n0y, n0z = h.n0z;
                const double n1x = h.n1x, n1y = h.n1y, n1z = h.n1z, len2 = h.len2, len = h.len, clamped = h.clamped;
                const double sine = h.sine, cosine = h.cosine;
                const double a0 = n0x * n0x + n0y * n0y + n0z * n0z, a1 = n1x * n1x + n1y * n1y + n1z * n1z;
                const bool angle = sine * sine + cosine * cosine > 1e-40 * clamped * clamped;
                sines[l] = angle ? sine : nan;
                cosines[l] = angle ? cosine : nan;
                const double w = hs.weight[k], kw = m.bending * w;
                const double scale = std::max(len2, 1e-30), least = 1e-24 * scale * scale;
                const bool ok = (a0 > least) & (a1 > least) & (kw != 0.0);
                const double w2 = -len / (ok ? a0 : 1.0), w3 = -len / (ok ? a1 : 1.0);
                const double inv_len2 = ok ? 1.0 / len2 : 0.0;
                const double g2x = w2 * n0x, g2y = w2 * n0y, g2z = w2 * n0z;
                const double g3x = w3 * n1x, g3y = w3 * n1y, g3z = w3 * n1z;
                const double x1 = q[3][l], y1 = q[4][l], z1 = q[5][l];
                const double p2 = ((q[6][l] - x1) * ex + (q[7][l] - y1) * ey + (q[8][l] - z1) * ez) * inv_len2;
                const double p3 = ((q[9][l] - x1) * ex + (q[10][l] - y1) * ey + (q[11][l] - z1) * ez) * inv_len2;
                const double g0x = p2 * g2x + p3 * g3x, g0y = p2 * g2y + p3 * g3y, g0z = p2 * g2z + p3 * g3z;
                const double c = hs.corner[k];
                const double ux = c == 0.0 ? g0x : c == 1.0 ? -g0x - g2x - g3x : c == 2.0 ? g2x : g3x;
                const double uy = c == 0.0 ? g0y : c == 1.0 ? -g0y - g2y - g3y : c == 2.0 ? g2y : g3y;
                const double uz = c == 0.0 ? g0z : c == 1.0 ? -g0z - g2z - g3z : c == 2.0 ? g2z : g3z;
                const double delta = deltas[l];   // bend_delta at x, kept up to date
                const double s = lane_fade(a0, hs.fade0[k], a1, hs.fade1[k]);
                const double force = ok ? kw * s * delta : 0.0, stiff = ok ? kw * s : 0.0;
                faded[l] = ok & (s < 1.0);
                sum[l] += hinge_lane_energy(m.bending, w, delta, s);
                acc[1][l] += force * ux;
                acc[2][l] += force * uy;
                acc[3][l] += force * uz;
                acc[4][l] += stiff * ux * ux;
                acc[5][l] += stiff * ux * uy;
                acc[6][l] += stiff * ux * uz;
                acc[7][l] += stiff * uy * uy;
                acc[8][l] += stiff * uy * uz;
                acc[9][l] += stiff * uz * uz;
            };
            for_lanes(lanes, lane);
            // a hinge whose face has collapsed below kBendFadeArea: the fade's own gradient,
            // ½ k w δ² ∇s, from the closed form (rare, so outside the lanes)
            std::int64_t any = 0;
            for (int l = 0; l < lanes; ++l) any |= faded[l];
            if (any != 0) {
                for (int l = 0; l < lanes; ++l) {
                    if (faded[l] == 0) continue;
                    const size_t k = static_cast<size_t>(s0 + l);
                    Vec3d p[4];
                    for (int corner = 0; corner < 4; ++corner)
                        p[corner] = Vec3d(q[3 * corner][l], q[3 * corner + 1][l], q[3 * corner + 2][l]);
                    const double delta = delta_[static_cast<size_t>(hs.hinge[k])];
                    const Eigen::Matrix<double, 12, 1> gs =
                        detail::hinge_fade_gradient<double>(p[0], p[1], p[2], p[3], HingeFade{hs.fade0[k], hs.fade1[k]});
                    const Vec3d u = (0.5 * m.bending * hs.weight[k] * delta * delta) *
                                    gs.segment<3>(3 * static_cast<Eigen::Index>(hs.corner[k]));
                    acc[1][l] += u[0];
                    acc[2][l] += u[1];
                    acc[3][l] += u[2];
                }
            }
            const Index at = s0 - hinge_slot_[static_cast<size_t>(i)].begin;
            std::copy(sines, sines + lanes, scratch.sine.begin() + at);
            std::copy(cosines, cosines + lanes, scratch.cosine.begin() + at);
        }
        e += lane_sum(sum);
    }
    g[0] += lane_sum(acc[1]);
    g[1] += lane_sum(acc[2]);
    g[2] += lane_sum(acc[3]);
    hess(0, 0) += lane_sum(acc[4]);
    hess(0, 1) += lane_sum(acc[5]);
    hess(0, 2) += lane_sum(acc[6]);
    hess(1, 1) += lane_sum(acc[7]);
    hess(1, 2) += lane_sum(acc[8]);
    hess(2, 2) += lane_sum(acc[9]);
    mirror_upper(hess);
    return e;
}

void BlockDescent::query_contacts(const Frame& f, const MatX3d& x, bool near) {
    const Scalar radius = static_cast<Scalar>(f.options.contact_radius);
    if (!near) {
        query_points_ = x.cast<Scalar>();
        f.body->closest(query_points_, radius, contacts_);
        collect_touching(f);
        return;
    }
    // a vertex that moved by less than 5% of its distance to the body (of the contact radius,
    // where none was found) since its last query keeps its contact: its nearest body point moved
    // by no more than that; the others are queried again, from their earlier body face
    const Index V = energy_.num_vertices();
    detail::parallel_for_dynamic(V, 256, [&](Index i, int) {
        const Vec3 p = x.row(i).transpose().cast<Scalar>();
        SurfacePoint& c = contacts_[static_cast<size_t>(i)];
        const Scalar reach = c.found() ? std::abs(c.distance) : radius;
        if ((p - query_points_.row(i).transpose()).norm() <= Scalar(0.05) * reach) return;
        query_points_.row(i) = p.transpose();
        c = f.body->closest(p, radius, c.face);
    });
    collect_touching(f);
}

const char* start_name(BlockDescentStart start) {
    switch (start) {
        case BlockDescentStart::Guess: return "guess";
        case BlockDescentStart::Inertial: return "inertial";
        case BlockDescentStart::Accelerated: return "accelerated";
    }
    return "guess";
}

BlockDescentStart BlockDescent::search_start(const Frame& f, const MatX3d* inertial, MatX3d& x) {
    const Index V = energy_.num_vertices();
    guess_ = x;
    if (inertial != nullptr) {
        coast_ = *inertial;
    } else {
        coast_ = *f.x_t + *f.v_t;
    }
    const std::vector<std::uint8_t>& pinned = *f.pinned;
    const Vec3d fall = (f.dt * f.dt) * f.acceleration;
    auto candidate = [&](BlockDescentStart which) {
        switch (which) {
            case BlockDescentStart::Guess: x = guess_; break;
            case BlockDescentStart::Inertial: x = coast_; break;
            case BlockDescentStart::Accelerated: x = coast_.rowwise() + fall.transpose(); break;
        }
        if (!pinned.empty()) {   // pinned vertices sit at their targets (the guess's were set)
            for (Index i = 0; i < V; ++i) {
                if (pinned[static_cast<size_t>(i)]) x.row(i) = guess_.row(i);
            }
        }
    };
    BlockDescentStart best_start = BlockDescentStart::Guess;
    double best = std::numeric_limits<double>::infinity();
    // the external acceleration is tried only on a garment clear of the body: where it rests on
    // the body, that start lowers the potential of the frame (gravity's work on every free vertex)
    // but sinks the garment by dt²·|a| into its supports, which a few sweeps do not lift back
    bool clear = true;
    // (the point halfway between the guess and the inertial prediction was tried too: on the
    // walking demo it won half the frames and let the shirt sink down the body)
    for (const BlockDescentStart which :
         {BlockDescentStart::Guess, BlockDescentStart::Inertial, BlockDescentStart::Accelerated}) {
        if (which == BlockDescentStart::Accelerated && (fall.squaredNorm() == 0.0 || !clear)) continue;
        candidate(which);
        if (f.body != nullptr) {
            query_contacts(f, x, which != BlockDescentStart::Guess);
            if (which != BlockDescentStart::Accelerated) {
                clear = clear && std::none_of(contacts_.begin(), contacts_.end(),
                                              [](const SurfacePoint& c) { return c.found(); });
            }
        }
        double e = std::numeric_limits<double>::infinity();
        if (f.options.start_sweeps == 0) {
            e = potential(f, x, delta_);
        } else if (x.allFinite()) {
            // what the sweeps make of it: the same iterations, start_sweeps of them, from here (their
            // own contacts and hinges; refine measures both again for the start it takes)
            BlockDescentOptions trial = f.options;
            trial.start_search = false;
            trial.start_sweeps = 0;
            trial.iterations = f.options.start_sweeps;
            trial.record_energy = false;
            trial.record_time = false;
            trial_ = x;
            refine(*f.x_t, *f.v_t, f.material, f.dt, f.acceleration, f.config, f.body, f.now, pinned, &guess_, trial,
                   trial_);
            e = potential(f, trial_, delta_);
        }
        if (e < best) {   // a non-finite guess never wins
            best = e;
            best_start = which;
        }
    }
    candidate(best_start);
    return best_start;
}

double BlockDescent::total_energy(const Frame& f, const MatX3d& x) const {
    VertexContacts next;
    if (f.body != nullptr) next = vertex_contacts(contacts_, energy_.num_vertices());
    return energy_
        .terms(x, *f.x_t, *f.v_t, f.material, f.dt, f.acceleration, f.config, f.body != nullptr ? &next : nullptr,
               f.now, nullptr)
        .total();
}

double BlockDescent::potential(const Frame& f, const MatX3d& x, std::vector<double>& deltas) {
    // summed in fixed chunks of whole blocks of lanes, so that the total is the same on any
    // number of threads; faces and hinges kLanes at a time, as the vertices' solves measure them
    constexpr Index kChunks = 32;
    constexpr double pi = 3.14159265358979323846;
    partial_.assign(static_cast<size_t>(3 * kChunks), 0.0);
    const Material& m = f.material;
    const Index face_blocks = static_cast<Index>(faces_.a.size()) / kLanes;
    const Index hinge_blocks = m.bending == 0.0 ? 0 : static_cast<Index>(hinges_.v0.size()) / kLanes;
    const Index nh = static_cast<Index>(energy_.hinges().rows());
    const Index nv = energy_.num_vertices();
    const double* X = x.data();
    detail::parallel_for(3 * kChunks, [&](Index chunk, int) {
        const Index part = chunk / kChunks, c = chunk % kChunks;
        double sum = 0.0;
        if (part == 0) {
            alignas(64) double lanes[kLanes] = {};
            for (Index block = face_blocks * c / kChunks; block < face_blocks * (c + 1) / kChunks; ++block) {
                const Index s0 = block * kLanes;
                alignas(64) double q[6][kLanes], o[3][kLanes];   // corners a and b; the first corner
                gather_faces(faces_, X, s0, q);
                const double* first[kLanes];
                for (int l = 0; l < kLanes; ++l) first[l] = X + 3 * static_cast<size_t>(face_first_[static_cast<size_t>(s0 + l)]);
                gather_points(first, o[0], o[1], o[2]);
                PB4U_LANES
                for (int l = 0; l < kLanes; ++l) {
                    const size_t k = static_cast<size_t>(s0 + l);
                    const double at = faces_.area_thickness[k];
                    const FaceLane r = face_lane(q[0][l] - o[0][l], q[1][l] - o[1][l], q[2][l] - o[2][l], q[3][l] - o[0][l],
                                                 q[4][l] - o[1][l], q[5][l] - o[2][l], faces_.da0[k], faces_.da1[k],
                                                 faces_.db0[k], faces_.db1[k], at, m.mu, m.lambda);
                    lanes[l] += at == 0.0 ? 0.0 : r.energy;
                }
            }
            sum = lane_sum(lanes);
        } else if (part == 1) {
            alignas(64) double lanes[kLanes] = {};
            for (Index block = hinge_blocks * c / kChunks; block < hinge_blocks * (c + 1) / kChunks; ++block) {
                const Index s0 = block * kLanes;
                alignas(64) double q[12][kLanes], delta[kLanes];
                gather_hinges(hinges_, X, nullptr, s0, q);
                PB4U_LANES
                for (int l = 0; l < kLanes; ++l) {
                    const size_t k = static_cast<size_t>(s0 + l);
                    // detail::bend_delta's angle: atan2 of the sine and cosine, both scaled by |e|
                    const HingeGeometry h = hinge_geometry(q, l);
                    const bool angle = h.sine * h.sine + h.cosine * h.cosine > 1e-40 * h.clamped * h.clamped;
                    double d = (angle ? detail::lane_atan2(h.sine, h.cosine) : 0.0) - hinge_rest_[k];
                    d = d > pi ? d - 2.0 * pi : d;
                    d = d <= -pi ? d + 2.0 * pi : d;
                    delta[l] = d;
                    lanes[l] += hinge_lane_energy(m.bending, hinges_.weight[k], d, lane_fade(h, hinges_.fade0[k], hinges_.fade1[k]));
                }
                const Index n = std::min<Index>(kLanes, nh - s0);
                std::copy(delta, delta + n, deltas.begin() + s0);
            }
            sum = lane_sum(lanes);
        } else {
            // the inertia and gravity of every vertex, the contact terms of those that have them
            const double* P = f.x_t->data();
            const double* W = f.v_t->data();
            const double* area = energy_.vertex_area().data();
            const double ax = f.acceleration[0], ay = f.acceleration[1], az = f.acceleration[2];
            double inertia = 0.0, gravity = 0.0;
            for (Index i = nv * c / kChunks; i < nv * (c + 1) / kChunks; ++i) {
                const size_t k = 3 * static_cast<size_t>(i);
                const double ux = X[k] - P[k], uy = X[k + 1] - P[k + 1], uz = X[k + 2] - P[k + 2];
                const double rx = ux - W[k], ry = uy - W[k + 1], rz = uz - W[k + 2];
                inertia += area[i] * (rx * rx + ry * ry + rz * rz);
                gravity += area[i] * (ux * ax + uy * ay + uz * az);
            }
            sum = m.density * (0.5 * f.inv_dt2 * inertia - gravity);
            const Index T = static_cast<Index>(touching_.size());
            for (Index k = T * c / kChunks; k < T * (c + 1) / kChunks; ++k) {
                const Index i = touching_[static_cast<size_t>(k)];
                add_contact_terms(f, i, row_of(x, i), sum, nullptr, nullptr);
            }
        }
        partial_[static_cast<size_t>(chunk)] = sum;
    });
    double total = 0.0;
    for (const double p : partial_) total += p;
    return total;
}

Vec3d BlockDescent::shift(const Frame& f, MatX3d& x, double& energy_change) {
    // one Newton step on the translation t, from t = 0, halved until the potential falls with no
    // vertex past its contact bound. Under a translation the elastic terms stay as they are and
    // the inertia and gravity change by the quadratic t·G + ½ (M/dt²)|t|², G their gradient
    // (1/dt²) Σ m (x − x̃) − M a and M the garment's mass, so only the vertices with contact terms
    // (touching_) are measured one by one. Sums go over fixed chunks, so that the result is the
    // same on any number of threads. (More steps a sweep were tried on the Lv4 walk: the sweeps in
    // between do more for the same time.)
    energy_change = 0.0;
    const Index V = energy_.num_vertices();
    const Index T = static_cast<Index>(touching_.size());
    const Index chunks = static_cast<Index>(shift_parts_.size());
    const double* X = x.data();
    const double* P = f.x_t->data();
    const double* W = f.v_t->data();
    const double* area = energy_.vertex_area().data();
    detail::parallel_for(chunks, [&](Index c, int) {
        ShiftSums s;
        double sx = 0.0, sy = 0.0, sz = 0.0, sa = 0.0;
        for (Index i = V * c / chunks; i < V * (c + 1) / chunks; ++i) {
            const double a = area[i];
            const size_t k = 3 * static_cast<size_t>(i);
            sx += a * (X[k] - P[k] - W[k]);
            sy += a * (X[k + 1] - P[k + 1] - W[k + 1]);
            sz += a * (X[k + 2] - P[k + 2] - W[k + 2]);
            sa += a;
        }
        s.moment = Vec3d(sx, sy, sz);
        s.area = sa;
        for (Index k = T * c / chunks; k < T * (c + 1) / chunks; ++k) {
            const Index i = touching_[static_cast<size_t>(k)];
            add_contact_terms(f, i, row_of(x, i), s.energy, &s.gradient, &s.hessian);
        }
        shift_parts_[static_cast<size_t>(c)] = s;
    });
    ShiftSums here;
    for (const ShiftSums& s : shift_parts_) {
        here.energy += s.energy;
        here.gradient += s.gradient;
        here.hessian += s.hessian;
        here.moment += s.moment;
        here.area += s.area;
    }
    const double mass = f.material.density * here.area;
    const Vec3d inertia_gradient = f.material.density * (f.inv_dt2 * here.moment) - mass * f.acceleration;
    Eigen::Matrix3d hessian = here.hessian;
    hessian.diagonal().array() += mass * f.inv_dt2;
    Eigen::LLT<Eigen::Matrix3d> llt(hessian);
    if (llt.info() != Eigen::Success) return Vec3d::Zero();   // the inertia alone is positive definite
    const Vec3d step = -llt.solve(inertia_gradient + here.gradient);
    if (!step.allFinite() || !(step.squaredNorm() > 0.0)) return Vec3d::Zero();
    double alpha = 1.0;
    for (int ls = 0; ls < f.options.line_search_steps; ++ls, alpha *= 0.5) {
        const Vec3d t = alpha * step;
        detail::parallel_for(chunks, [&](Index c, int) {
            ShiftSums s;
            for (Index i = V * c / chunks; i < V * (c + 1) / chunks && s.inside_bounds; ++i) {
                const Vec3d at = row_of(x, i);
                s.inside_bounds = within_contact_bound(f, i, at, at + t);
            }
            for (Index k = T * c / chunks; k < T * (c + 1) / chunks; ++k) {
                const Index i = touching_[static_cast<size_t>(k)];
                add_contact_terms(f, i, row_of(x, i) + t, s.energy, nullptr, nullptr);
            }
            shift_parts_[static_cast<size_t>(c)] = s;
        });
        double contact = 0.0;
        bool inside = true;
        for (const ShiftSums& s : shift_parts_) {
            contact += s.energy;
            inside = inside && s.inside_bounds;
        }
        const double change = t.dot(inertia_gradient) + 0.5 * mass * f.inv_dt2 * t.squaredNorm() + (contact - here.energy);
        if (inside && change < 0.0) {
            x.rowwise() += t.transpose();
            energy_change = change;
            return t;
        }
    }
    return Vec3d::Zero();
}

bool BlockDescent::within_contact_bound(const Frame& f, Index i, const Vec3d& from, const Vec3d& to) const {
    if (f.body == nullptr) return true;
    const SurfacePoint& s = contacts_[static_cast<size_t>(i)];
    if (!s.found()) return (to - row_of(query_points_, i)).norm() <= 0.9 * f.options.contact_radius;
    const Vec3d n = s.normal.cast<double>(), p = s.point.cast<double>();
    const double d = (from - p).dot(n);
    return d < 0.0 || (to - p).dot(n) >= 0.1 * d;
}

bool BlockDescent::accelerate(const Frame& f, double omega, double swept_energy, MatX3d& x, double& energy) {
    const Index V = energy_.num_vertices();
    detail::parallel_for(V, [&](Index i, int) {
        const bool pinned = !f.pinned->empty() && (*f.pinned)[static_cast<size_t>(i)];
        const Vec3d swept = row_of(x, i);
        const Vec3d jump = row_of(before_previous_, i) + omega * (swept - row_of(before_previous_, i));
        extrapolated_.row(i) = (!pinned && within_contact_bound(f, i, swept, jump) ? jump : swept).transpose();
    });
    const double jumped = potential(f, extrapolated_, delta_other_);
    if (!(jumped < swept_energy)) {
        energy = swept_energy;
        return false;
    }
    energy = jumped;
    x.swap(extrapolated_);
    delta_.swap(delta_other_);
    return true;
}

void BlockDescent::measure_hinges(const MatX3d& x) {
    const MatX4i& H = energy_.hinges();
    detail::parallel_for(static_cast<Index>(H.rows()), [&](Index h, int) {
        delta_[static_cast<size_t>(h)] = detail::bend_delta(row_of(x, H(h, 0)), row_of(x, H(h, 1)), row_of(x, H(h, 2)),
                                                            row_of(x, H(h, 3)), energy_.hinge_rest_angle()[h]);
    });
}

void BlockDescent::update_vertex(const Frame& f, MatX3d& x, Index i, VertexScratch& scratch) {
    Vec3d g;
    Eigen::Matrix3d h;
    const double e0 = local_derivatives(f, x, i, g, h, scratch);
    if (!(g.squaredNorm() > 0.0) || !g.allFinite()) return;
    const double mass = f.material.density * energy_.vertex_area()[i];
    const double inertia = mass * f.inv_dt2;
    Eigen::Matrix3d a = h;
    a.diagonal().array() += inertia;
    Vec3d dx;
    if (!solve_spd3(a, g, dx)) {
        a = project_psd3(h);
        a.diagonal().array() += inertia;
        if (!solve_spd3(a, g, dx)) return;
    }
    dx = -dx;
    if (!dx.allFinite()) return;
    const Vec3d xi = row_of(x, i);
    // a vertex outside the body stays outside: it covers at most 90% of its distance to the
    // tangent plane at its body point, or, with no body point within the contact radius, stays
    // within 90% of that radius of where it was queried
    double alpha = 1.0;
    if (f.body != nullptr) {
        const SurfacePoint& s = contacts_[static_cast<size_t>(i)];
        if (s.found()) {
            const Vec3d n = s.normal.cast<double>();
            const double d = (xi - s.point.cast<double>()).dot(n), toward = -n.dot(dx);
            if (d >= 0.0 && toward > 0.9 * d) alpha = 0.9 * d / toward;
        } else {
            const double room = 0.9 * f.options.contact_radius - (xi - row_of(query_points_, i)).norm();
            const double step = dx.norm();
            if (step > room) alpha = std::max(room, 0.0) / step;
        }
    }
    for (int ls = 0; ls < f.options.line_search_steps; ++ls, alpha *= 0.5) {
        const Vec3d trial = xi + alpha * dx;
        const double e = local_energy(f, x, i, trial, scratch);
        if (e <= e0) {
            x.row(i) = trial.transpose();
            if (f.material.bending != 0.0) {
                const Index begin = hinge_slot_[static_cast<size_t>(i)].begin, end = hinge_real_end(i);
                for (Index k = begin; k < end; ++k) {
                    delta_[static_cast<size_t>(hinge_slots_.hinge[static_cast<size_t>(k)])] =
                        scratch.trial[static_cast<size_t>(k - begin)];
                }
            }
            gain_[static_cast<size_t>(i)] = e - e0;
            move_[static_cast<size_t>(i)] = alpha * dx.norm();
            return;
        }
    }
    move_[static_cast<size_t>(i)] = -1.0;   // refused
}

void BlockDescent::sweep(const Frame& f, MatX3d& x, BlockDescentReport& report) {
    // per-vertex results (no two threads write one cache line but at their ranges' ends)
    gain_.assign(static_cast<size_t>(energy_.num_vertices()), 0.0);
    move_.assign(static_cast<size_t>(energy_.num_vertices()), 0.0);
    for (int c = 0; c < num_colours(); ++c) {
        const Index first = colour_start_[static_cast<size_t>(c)];
        const Index count = colour_start_[static_cast<size_t>(c) + 1] - first;
        detail::parallel_for(count, [&](Index k, int thread) {
            const Index i = colour_vertices_[static_cast<size_t>(first + k)];
            if (f.pinned->empty() || !(*f.pinned)[static_cast<size_t>(i)]) update_vertex(f, x, i, scratch_[static_cast<size_t>(thread)]);
        });
    }
    report.rejected = 0;
    report.largest_move = 0.0;
    for (const double m : move_) {
        if (m < 0) ++report.rejected;
        report.largest_move = std::max(report.largest_move, m);
    }
}

BlockDescentReport BlockDescent::step(const MatX3d& x_t, const MatX3d& v_t, const Material& material, double dt,
                                      const Vec3d& acceleration, const EnergyConfig& config, const BodyQuery* body_next,
                                      const VertexContacts* contact_now, const std::vector<std::uint8_t>& pinned,
                                      const MatX3d* pin_targets, const BlockDescentOptions& options, MatX3d& x) {
    const Index V = energy_.num_vertices();
    PB4U_CHECK(x_t.rows() == V && v_t.rows() == V, "Block descent needs positions and velocities of ", V,
               " vertices; got ", x_t.rows(), " and ", v_t.rows(), " rows.");
    x = x_t + v_t;   // the inertial prediction
    if (!pinned.empty() && pin_targets != nullptr && pin_targets->rows() == V && static_cast<Index>(pinned.size()) == V) {
        for (Index i = 0; i < V; ++i) {
            if (pinned[static_cast<size_t>(i)]) x.row(i) = pin_targets->row(i);
        }
    }
    return refine(x_t, v_t, material, dt, acceleration, config, body_next, contact_now, pinned, pin_targets, options, x);
}

namespace {

/// Throws pb4u::Error with a sentence for any input block descent cannot use.
void check_inputs(Index V, const MatX3d& x, const MatX3d& x_t, const MatX3d& v_t, double dt,
                  const VertexContacts* contact_now, const std::vector<std::uint8_t>& pinned, const MatX3d* pin_targets,
                  const BlockDescentOptions& options) {
    PB4U_CHECK(x.rows() == V && x_t.rows() == V && v_t.rows() == V, "Block descent needs positions of ", V,
               " vertices; got ", x.rows(), ", ", x_t.rows(), " and ", v_t.rows(), " rows.");
    PB4U_CHECK(dt > 0 && std::isfinite(dt), "The time step must be positive.");
    PB4U_CHECK(options.iterations >= 0, "The number of block descent iterations must not be negative, not ",
               options.iterations, ".");
    PB4U_CHECK(options.requery_iterations >= 0, "Block descent's requery_iterations must not be negative.");
    PB4U_CHECK(options.line_search_steps >= 1, "Block descent needs at least one line search step.");
    PB4U_CHECK(options.contact_radius > 0, "Block descent's contact radius must be positive.");
    PB4U_CHECK(options.start_sweeps >= 0, "Block descent's start_sweeps must not be negative, not ",
               options.start_sweeps, ".");
    PB4U_CHECK(options.chebyshev_rho >= 0 && options.chebyshev_rho < 1,
               "Block descent's Chebyshev spectral radius must lie in [0, 1), not ", options.chebyshev_rho, ".");
    PB4U_CHECK(pinned.empty() || (static_cast<Index>(pinned.size()) == V && pin_targets != nullptr && pin_targets->rows() == V),
               "Pinned vertices need a mask of ", V, " entries and their targets.");
    PB4U_CHECK(contact_now == nullptr ||
                   (static_cast<Index>(contact_now->active.size()) == V && contact_now->normal.rows() == V &&
                    contact_now->point.rows() == V && contact_now->body_motion.rows() == V),
               "The friction contacts must have one entry per garment vertex (", V, ").");
}

}  // namespace

BlockDescentReport BlockDescent::refine(const MatX3d& x_t, const MatX3d& v_t, const Material& material, double dt,
                                        const Vec3d& acceleration, const EnergyConfig& config,
                                        const BodyQuery* body_next, const VertexContacts* contact_now,
                                        const std::vector<std::uint8_t>& pinned, const MatX3d* pin_targets,
                                        const BlockDescentOptions& options, MatX3d& x, const MatX3d* inertial) {
    check_inputs(energy_.num_vertices(), x, x_t, v_t, dt, contact_now, pinned, pin_targets, options);
    PB4U_CHECK(inertial == nullptr || (inertial->rows() == x.rows() && inertial->cols() == 3),
               "The inertial start must be V×3 like the guess.");
    const Index V = energy_.num_vertices();
    const bool has_pins = !pinned.empty();
    BlockDescentReport report;
    if (options.iterations == 0) return report;
    // one vertex scratch per thread, made when the thread count first grows (not in later steps);
    // a block of lanes more than a vertex needs, so that two threads' scratch share no cache line
    if (scratch_.size() < static_cast<size_t>(num_threads())) {
        scratch_.resize(static_cast<size_t>(num_threads()));
        for (VertexScratch& s : scratch_) {
            for (std::vector<double>* v : {&s.sine, &s.cosine, &s.trial})
                v->assign(static_cast<size_t>(max_hinge_slots_ + kLanes), 0.0);
        }
    }
    Frame f;
    f.x_t = &x_t;
    f.v_t = &v_t;
    f.material = material;
    f.dt = dt;
    f.inv_dt2 = 1.0 / (dt * dt);
    f.acceleration = acceleration;
    f.config = config;
    f.body = body_next;
    f.now = config.friction > 0 ? contact_now : nullptr;
    f.pinned = &pinned;
    f.options = options;
    if (has_pins) {
        for (Index i = 0; i < V; ++i) {
            if (pinned[static_cast<size_t>(i)]) x.row(i) = pin_targets->row(i);
        }
    }
    if (body_next == nullptr) collect_touching(f);   // friction alone (otherwise each contact query does it)
    if (options.start_search) report.start = search_start(f, inertial, x);
    if (body_next != nullptr) query_contacts(f, x, options.start_search);
    if (material.bending != 0.0) measure_hinges(x);
    if (options.record_energy) report.energy_history.push_back(total_energy(f, x));
    const double rho = options.chebyshev_rho;
    if (rho > 0) {
        previous_.resize(V, 3);
        before_previous_.resize(V, 3);
        extrapolated_.resize(V, 3);
    }
    int order = 0;   // of the Chebyshev sequence: 1 after a restart
    double omega = 1.0;
    // the potential at x, kept across sweeps: a sweep changes it by the sum of its vertices' gains
    double energy = 0.0;
    bool energy_known = false;
    const bool shifting = options.rigid_shift && std::none_of(pinned.begin(), pinned.end(), [](std::uint8_t p) { return p != 0; });
    Vec3d total_shift = Vec3d::Zero();
    // the clock is read only with record_time
    using Clock = std::chrono::steady_clock;
    const auto now_if_timed = [&options] { return options.record_time ? Clock::now() : Clock::time_point{}; };
    const auto ms_since = [](Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); };
    if (options.record_time) {
        report.sweep_ms.reserve(static_cast<size_t>(options.iterations));   // positive here (checked, and 0 returned)
        report.iteration_ms.reserve(static_cast<size_t>(options.iterations));
    }
    for (int k = 0; k < options.iterations; ++k) {
        const Clock::time_point iteration_start = now_if_timed();
        if (k > 0 && k < options.requery_iterations && body_next != nullptr) {
            query_contacts(f, x, true);
            energy_known = false;
        }
        if (shifting) {
            double change = 0.0;
            total_shift += shift(f, x, change);
            energy += change;   // the elastic terms do not change under a translation
        }
        if (rho > 0) {
            previous_ = x;
            if (!energy_known) energy = potential(f, x, delta_);
        }
        const Clock::time_point sweep_start = now_if_timed();
        sweep(f, x, report);
        if (options.record_time) report.sweep_ms.push_back(ms_since(sweep_start));
        ++report.iterations;
        if (rho > 0) {
            double swept = energy;
            for (const double g : gain_) swept += g;   // in vertex order: the same on any number of threads
            ++order;
            omega = order == 1 ? 1.0 : order == 2 ? 2.0 / (2.0 - rho * rho) : 4.0 / (4.0 - rho * rho * omega);
            energy = swept;
            if (order > 1) {
                if (accelerate(f, omega, swept, x, energy)) {
                    ++report.accelerated;
                } else {
                    order = 0;
                }
            }
            energy_known = true;
            before_previous_.swap(previous_);
        }
        if (options.record_time) report.iteration_ms.push_back(ms_since(iteration_start));
        if (options.record_energy) report.energy_history.push_back(total_energy(f, x));
    }
    report.shift = total_shift.norm();
    return report;
}

}  // namespace pb4u
