#include "pb4u/body_query.hpp"

#include "../core/parallel.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

#include <embree3/rtcore.h>

#include "pb4u/error.hpp"
#include "pb4u/mesh.hpp"
#include "pb4u/threads.hpp"
#include "pb4u/topology.hpp"

namespace pb4u {

struct BodyQuery::Impl {
    RTCDevice device = nullptr;
    RTCScene scene = nullptr;
    RTCGeometry geometry = nullptr;
    float* embree_vertices = nullptr;     ///< Embree's own (padded) copy of the vertex buffer
    MatX3 vertices;                       ///< (V×3)
    MatX3i faces;                         ///< (F×3)
    MatX3i face_edges;                    ///< (F×3) edge id of sides 01, 12, 20
    MatX3 face_normals, edge_normals, vertex_normals;  ///< unit pseudo-normals, (F|E|V)×3
    /// (F×4) a sphere around each face, centre and radius: a query skips a face whose sphere is
    /// farther than the nearest point found so far
    RowMat<double, 4> face_spheres;
    /// −1 where the faces wind inward (an inside-out body): every normal is turned outward
    double orientation = 1.0;

    ~Impl() {
        if (scene) rtcReleaseScene(scene);
        if (device) rtcReleaseDevice(device);
    }

    Vec3d corner(Index face, int c) const { return vertices.row(faces(face, c)).transpose().cast<double>(); }

    void compute_pseudo_normals() {
        face_spheres.resize(faces.rows(), 4);
        for (Index f = 0; f < static_cast<Index>(faces.rows()); ++f) {
            const Vec3d centre = (corner(f, 0) + corner(f, 1) + corner(f, 2)) / 3.0;
            double r = 0.0;
            for (int c = 0; c < 3; ++c) r = std::max(r, (corner(f, c) - centre).norm());
            // a fixed-size segment, not a comma initialiser (GCC 12 reads a 4-wide packet from the Vec3d)
            face_spheres.row(f).head<3>() = centre.transpose();
            face_spheres(f, 3) = r * (1.0 + 1e-9) + 1e-12;   // a margin for rounding
        }
        face_normals.setZero(faces.rows(), 3);
        edge_normals.setZero(face_edges.maxCoeff() + 1, 3);
        vertex_normals.setZero(vertices.rows(), 3);
        for (Index f = 0; f < static_cast<Index>(faces.rows()); ++f) {
            const Vec3d p[3] = {corner(f, 0), corner(f, 1), corner(f, 2)};
            const Vec3d cross = (p[1] - p[0]).cross(p[2] - p[0]);
            const double len = cross.norm();
            if (!(len > 0.0)) continue;  // a degenerate face votes for nothing
            const Vec3d n = orientation * cross / len;
            face_normals.row(f) = n.transpose().cast<Scalar>();
            for (int c = 0; c < 3; ++c) {
                edge_normals.row(face_edges(f, c)) += n.transpose().cast<Scalar>();
                const Vec3d u = p[(c + 1) % 3] - p[c], w = p[(c + 2) % 3] - p[c];
                const double angle = std::atan2(u.cross(w).norm(), u.dot(w));
                vertex_normals.row(faces(f, c)) += static_cast<Scalar>(angle) * n.transpose().cast<Scalar>();
            }
        }
        for (MatX3* m : {&edge_normals, &vertex_normals}) {
            for (Eigen::Index i = 0; i < m->rows(); ++i) {
                const Scalar len = m->row(i).norm();
                if (len > 0) m->row(i) /= len;
            }
        }
    }

    Vec3 pseudo_normal(Index face, TriangleRegion region) const {
        switch (region) {
            case TriangleRegion::Face: return face_normals.row(face).transpose();
            case TriangleRegion::Edge01: return edge_normals.row(face_edges(face, 0)).transpose();
            case TriangleRegion::Edge12: return edge_normals.row(face_edges(face, 1)).transpose();
            case TriangleRegion::Edge20: return edge_normals.row(face_edges(face, 2)).transpose();
            case TriangleRegion::Vertex0: return vertex_normals.row(faces(face, 0)).transpose();
            case TriangleRegion::Vertex1: return vertex_normals.row(faces(face, 1)).transpose();
            case TriangleRegion::Vertex2: return vertex_normals.row(faces(face, 2)).transpose();
        }
        return Vec3::Zero();
    }

    void upload_vertices() {
        std::memcpy(embree_vertices, vertices.data(), sizeof(float) * static_cast<size_t>(vertices.size()));
        rtcUpdateGeometryBuffer(geometry, RTC_BUFFER_TYPE_VERTEX, 0);
        rtcCommitGeometry(geometry);
        rtcCommitScene(scene);
    }
};

namespace {

/// State of one point query, handed to Embree's callback.
struct QueryState {
    const BodyQuery::Impl* body;
    Vec3d p;
    Index face = -1;
    Vec3d bary = Vec3d::Zero();
    TriangleRegion region = TriangleRegion::Face;
    double best = std::numeric_limits<double>::infinity();   ///< distance to `face`, or the radius
};

/// The smallest float not below d: a query radius that keeps a triangle at distance d.
float radius_above(double d) {
    const float r = static_cast<float>(d);
    return static_cast<double>(r) >= d ? r : std::nextafter(r, std::numeric_limits<float>::infinity());
}

/// Takes face f as the query's answer when it is nearer than the best so far; shrinks `radius`.
bool try_face(QueryState& q, Index f, float& radius) {
    Vec3d bary;
    const Vec3d a = q.body->corner(f, 0), b = q.body->corner(f, 1), c = q.body->corner(f, 2);
    const TriangleRegion region = closest_point_on_triangle(q.p, a, b, c, bary);
    const double d = (q.p - (bary[0] * a + bary[1] * b + bary[2] * c)).norm();
    if (!(d < q.best)) return false;
    q.best = d;
    radius = radius_above(d);
    q.face = f;
    q.bary = bary;
    q.region = region;
    return true;
}

bool visit_triangle(RTCPointQueryFunctionArguments* args) {
    auto* q = static_cast<QueryState*>(args->userPtr);
    const Index f = static_cast<Index>(args->primID);
    const double reach = q->body->face_spheres(f, 3) + q->best;   // no point of the face is nearer than best beyond it
    if (std::isfinite(reach)) {
        const Vec3d centre = q->body->face_spheres.row(f).head<3>().transpose();
        if ((q->p - centre).squaredNorm() > reach * reach) return false;
    }
    return try_face(*q, f, args->query->radius);
}

MatX3i face_edge_ids(const Topology& topo) {
    MatX3i ids(topo.num_faces(), 3);
    const auto find_edge = [&](Index a, Index b) {
        const Index lo = std::min(a, b), hi = std::max(a, b);
        // the senders of lo's CSR row are sorted, and each slot knows its undirected edge
        const Index* first = topo.senders.data() + topo.receiver_offsets[lo];
        const Index* last = topo.senders.data() + topo.receiver_offsets[lo + 1];
        const Index* it = std::lower_bound(first, last, hi);
        return topo.directed_edge[static_cast<Index>(it - topo.senders.data())];
    };
    for (Index f = 0; f < topo.num_faces(); ++f) {
        for (int c = 0; c < 3; ++c) ids(f, c) = find_edge(topo.faces(f, c), topo.faces(f, (c + 1) % 3));
    }
    return ids;
}

}  // namespace

bool winds_inward(ConstRef<MatX3> vertices, ConstRef<MatX3i> faces) {
    if (vertices.rows() == 0 || faces.rows() == 0) return false;
    // the volume the faces enclose, signed by their winding, about the vertices' centroid, so that
    // an open sheet (a floor) encloses about none wherever it lies
    const Vec3d centre = vertices.cast<double>().colwise().mean().transpose();
    const Vec3d lo = vertices.cast<double>().colwise().minCoeff().transpose();
    const Vec3d hi = vertices.cast<double>().colwise().maxCoeff().transpose();
    double volume = 0.0;
    for (Eigen::Index f = 0; f < faces.rows(); ++f) {
        const Vec3d a = vertices.row(faces(f, 0)).transpose().cast<double>() - centre;
        const Vec3d b = vertices.row(faces(f, 1)).transpose().cast<double>() - centre;
        const Vec3d c = vertices.row(faces(f, 2)).transpose().cast<double>() - centre;
        volume += a.dot(b.cross(c)) / 6.0;
    }
    return volume < -0.01 * (hi - lo).prod();
}

BodyQuery::BodyQuery(ConstRef<MatX3> vertices, ConstRef<MatX3i> faces) : impl_(std::make_unique<Impl>()) {
    validate_mesh(vertices, faces, "body");
    Impl& s = *impl_;
    s.vertices = vertices;
    s.faces = faces;
    s.face_edges = face_edge_ids(build_topology(static_cast<Index>(vertices.rows()), faces));
    s.orientation = winds_inward(vertices, faces) ? -1.0 : 1.0;
    s.device = rtcNewDevice("threads=1");
    PB4U_CHECK(s.device != nullptr, "Embree could not start (rtcNewDevice failed).");
    s.scene = rtcNewScene(s.device);
    rtcSetSceneFlags(s.scene, RTC_SCENE_FLAG_DYNAMIC);
    rtcSetSceneBuildQuality(s.scene, RTC_BUILD_QUALITY_LOW);
    s.geometry = rtcNewGeometry(s.device, RTC_GEOMETRY_TYPE_TRIANGLE);
    rtcSetGeometryBuildQuality(s.geometry, RTC_BUILD_QUALITY_REFIT);
    s.embree_vertices = static_cast<float*>(rtcSetNewGeometryBuffer(
        s.geometry, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), static_cast<size_t>(vertices.rows())));
    auto* index = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
        s.geometry, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), static_cast<size_t>(faces.rows())));
    PB4U_CHECK(s.embree_vertices != nullptr && index != nullptr, "Embree could not allocate the body's buffers.");
    for (Eigen::Index i = 0; i < faces.size(); ++i) index[i] = static_cast<unsigned>(s.faces.data()[i]);
    rtcAttachGeometry(s.scene, s.geometry);
    rtcReleaseGeometry(s.geometry);  // the scene holds it
    s.upload_vertices();
    s.compute_pseudo_normals();
}

BodyQuery::~BodyQuery() = default;
BodyQuery::BodyQuery(BodyQuery&&) noexcept = default;
BodyQuery& BodyQuery::operator=(BodyQuery&&) noexcept = default;

void BodyQuery::update(ConstRef<MatX3> vertices) {
    PB4U_CHECK(vertices.rows() == impl_->vertices.rows(), "The body moved to ", vertices.rows(),
               " vertices, but it has ", impl_->vertices.rows(), ".");
    PB4U_CHECK(vertices.allFinite(), "The moving body has a non-finite vertex position.");
    impl_->vertices = vertices;
    impl_->upload_vertices();
    impl_->compute_pseudo_normals();
}

SurfacePoint BodyQuery::closest(const Vec3& p, Scalar radius) const { return closest(p, radius, -1); }

SurfacePoint BodyQuery::closest(const Vec3& p, Scalar radius, Index hint) const {
    QueryState state;
    state.body = impl_.get();
    state.p = p.cast<double>();
    state.best = static_cast<double>(radius);
    RTCPointQuery query;
    query.x = p.x();
    query.y = p.y();
    query.z = p.z();
    query.time = 0.f;
    query.radius = radius;
    // the hint's distance bounds the nearest one: the search need look no further
    if (hint >= 0 && hint < impl_->faces.rows()) try_face(state, hint, query.radius);
    RTCPointQueryContext context;
    rtcInitPointQueryContext(&context);
    rtcPointQuery(impl_->scene, &query, &context, visit_triangle, &state);
    SurfacePoint out;
    if (state.face < 0) return out;
    const Vec3d a = impl_->corner(state.face, 0), b = impl_->corner(state.face, 1), c = impl_->corner(state.face, 2);
    const Vec3d point = state.bary[0] * a + state.bary[1] * b + state.bary[2] * c;
    out.face = state.face;
    out.point = point.cast<Scalar>();
    out.barycentric = state.bary.cast<Scalar>();
    out.normal = impl_->pseudo_normal(state.face, state.region);
    const double d = (state.p - point).norm();
    out.distance = static_cast<Scalar>((state.p - point).dot(out.normal.cast<double>()) < 0.0 ? -d : d);
    return out;
}

void BodyQuery::closest(ConstRef<MatX3> points, Scalar radius, std::vector<SurfacePoint>& out) const {
    out.resize(static_cast<size_t>(points.rows()));
    const Eigen::Index n = points.rows();
    detail::parallel_for_dynamic(n, 256, [&](Eigen::Index i, int) {
        out[static_cast<size_t>(i)] = closest(points.row(i).transpose(), radius);
    });
}

void BodyQuery::closest_near(ConstRef<MatX3> points, Scalar radius, std::vector<SurfacePoint>& contacts) const {
    PB4U_CHECK(contacts.size() == static_cast<size_t>(points.rows()), "closest_near needs one earlier contact per point (",
               points.rows(), "), not ", contacts.size(), ".");
    const Eigen::Index n = points.rows();
    detail::parallel_for_dynamic(n, 256, [&](Eigen::Index i, int) {
        SurfacePoint& c = contacts[static_cast<size_t>(i)];
        c = closest(points.row(i).transpose(), radius, c.face);
    });
}

Vec3 BodyQuery::interpolate(ConstRef<MatX3> per_vertex, const SurfacePoint& at) const {
    PB4U_CHECK(per_vertex.rows() == impl_->vertices.rows(), "Per-vertex body values have ", per_vertex.rows(),
               " rows; the body has ", impl_->vertices.rows(), " vertices.");
    if (!at.found()) return Vec3::Zero();
    Vec3 v = Vec3::Zero();
    for (int c = 0; c < 3; ++c) v += at.barycentric[c] * per_vertex.row(impl_->faces(at.face, c)).transpose();
    return v;
}

const MatX3& BodyQuery::vertices() const { return impl_->vertices; }
bool BodyQuery::inside_out() const { return impl_->orientation < 0.0; }

const MatX3i& BodyQuery::faces() const { return impl_->faces; }
Index BodyQuery::num_vertices() const { return static_cast<Index>(impl_->vertices.rows()); }
Index BodyQuery::num_faces() const { return static_cast<Index>(impl_->faces.rows()); }

namespace {

/// The points' nearest body points (`nearest`, filled) and which of the points lie inside.
template <class Report>
Report penetrations(const BodyQuery& body, ConstRef<MatX3> points, std::vector<SurfacePoint>& nearest) {
    body.closest(points, std::numeric_limits<Scalar>::infinity(), nearest);
    Report report;
    for (size_t i = 0; i < nearest.size(); ++i) {
        if (nearest[i].found() && nearest[i].distance < 0) {
            report.vertices.push_back(static_cast<Index>(i));
            report.max_depth = std::max(report.max_depth, -nearest[i].distance);
        }
    }
    report.count = static_cast<Index>(report.vertices.size());
    return report;
}

/// Each listed point onto its nearest body point plus `margin` along the outward normal.
template <class Points>
void onto_surface(Points& points, const std::vector<Index>& which, const std::vector<SurfacePoint>& nearest,
                  Scalar margin) {
    for (const Index i : which) {
        const SurfacePoint& s = nearest[static_cast<size_t>(i)];
        points.row(i) = (s.point + margin * s.normal).transpose().template cast<typename Points::Scalar>();
    }
}

}  // namespace

PenetrationReport find_penetrations(const BodyQuery& body, ConstRef<MatX3> points) {
    std::vector<SurfacePoint> nearest;
    return penetrations<PenetrationReport>(body, points, nearest);
}

PenetrationReport push_out(const BodyQuery& body, Eigen::Ref<MatX3> points, Scalar margin) {
    PB4U_CHECK(margin >= 0 && std::isfinite(margin), "The push-out margin must be a non-negative length.");
    std::vector<SurfacePoint> nearest;
    const PenetrationReport report = penetrations<PenetrationReport>(body, points, nearest);
    onto_surface(points, report.vertices, nearest, margin);
    return report;
}

namespace {

/// The length of edge e of `points`, in double precision.
template <class Points>
double edge_length(const Points& points, ConstRef<MatX2i> edges, Eigen::Index e) {
    return (points.row(edges(e, 0)) - points.row(edges(e, 1))).template cast<double>().norm();
}

/// The largest ratio of an edge's length to its allowed length (at least 1).
template <class Points>
double largest_stretch(const Points& points, ConstRef<MatX2i> edges, const std::vector<double>& allowed) {
    double worst = 1.0;
    for (Eigen::Index e = 0; e < edges.rows(); ++e) {
        if (allowed[static_cast<size_t>(e)] > 0) worst = std::max(worst, edge_length(points, edges, e) / allowed[static_cast<size_t>(e)]);
    }
    return worst;
}

}  // namespace

PushOutReport push_out(const BodyQuery& body, Eigen::Ref<MatX3> points, ConstRef<MatX2i> edges,
                       ConstRef<VecX> rest_lengths, Scalar margin, int max_rounds) {
    PB4U_CHECK(margin >= 0 && std::isfinite(margin), "The push-out margin must be a non-negative length.");
    PB4U_CHECK(max_rounds >= 0, "The push-out's number of rounds must not be negative.");
    PB4U_CHECK(rest_lengths.size() == edges.rows(), "The push-out needs one rest length per edge: ", edges.rows(),
               " edges, ", rest_lengths.size(), " lengths.");
    const Eigen::Index V = points.rows();
    for (Eigen::Index e = 0; e < edges.rows(); ++e) {
        PB4U_CHECK(edges(e, 0) >= 0 && edges(e, 0) < V && edges(e, 1) >= 0 && edges(e, 1) < V, "Edge ", e,
                   " joins vertices that are not among the ", V, " points.");
    }
    std::vector<SurfacePoint> nearest;
    PushOutReport report = penetrations<PushOutReport>(body, points, nearest);
    if (report.count == 0) {
        report.converged = true;
        return report;
    }
    std::vector<double> allowed(static_cast<size_t>(edges.rows()));
    for (Eigen::Index e = 0; e < edges.rows(); ++e) {
        allowed[static_cast<size_t>(e)] = std::max(static_cast<double>(rest_lengths[e]), edge_length(points, edges, e));
    }
    {
        MatX3 alone = points;
        onto_surface(alone, report.vertices, nearest, margin);
        report.naive_stretch = largest_stretch(alone, edges, allowed);
    }
    // a point at distance d outside the body cannot reach it before it has moved d: each point is
    // queried again only once its moves since its last query add up to its distance then
    MatX3d x = points.cast<double>();
    std::vector<double> slack(static_cast<size_t>(V));
    for (Eigen::Index i = 0; i < V; ++i) {
        const SurfacePoint& s = nearest[static_cast<size_t>(i)];
        slack[static_cast<size_t>(i)] = s.found() ? static_cast<double>(s.distance) : std::numeric_limits<double>::infinity();
    }
    std::vector<Index> inside = report.vertices;
    constexpr int kPasses = 4;              // edge passes a round
    constexpr double kTolerance = 1.01;     // of the allowed length
    double checkpoint = std::numeric_limits<double>::infinity();   // the largest stretch 100 rounds ago
    for (;;) {
        onto_surface(x, inside, nearest, margin);   // as the overload above
        for (const Index i : inside) slack[static_cast<size_t>(i)] = margin;
        const double worst = largest_stretch(x, edges, allowed);
        report.max_stretch = worst;
        if (inside.empty() && worst <= kTolerance) {
            report.converged = true;
            break;
        }
        if (report.iterations >= max_rounds) break;
        // a mesh whose rest shape does not fit outside the body stays stretched however long it
        // is relaxed: it stops when 100 rounds took less than 0.5% off the largest stretch (the
        // points found inside have just been pushed out)
        if (report.iterations % 100 == 0) {
            if (worst > 0.995 * checkpoint) break;
            checkpoint = worst;
        }
        ++report.iterations;
        for (int pass = 0; pass < kPasses; ++pass) {
            for (Eigen::Index e = 0; e < edges.rows(); ++e) {
                const Eigen::Index a = edges(e, 0), b = edges(e, 1);
                const Eigen::RowVector3d d = x.row(b) - x.row(a);
                const double len = d.norm(), limit = allowed[static_cast<size_t>(e)];
                if (!(len > limit) || len == 0.0) continue;
                const Eigen::RowVector3d half = (0.5 * (len - limit) / len) * d;
                x.row(a) += half;
                x.row(b) -= half;
                const double moved = half.norm();
                slack[static_cast<size_t>(a)] -= moved;
                slack[static_cast<size_t>(b)] -= moved;
            }
        }
        inside.clear();
        for (Index i = 0; i < V; ++i) {
            if (slack[static_cast<size_t>(i)] > 0.5 * margin) continue;
            SurfacePoint& s = nearest[static_cast<size_t>(i)];
            s = body.closest(x.row(i).transpose().cast<Scalar>(), std::numeric_limits<Scalar>::infinity(), s.face);
            slack[static_cast<size_t>(i)] = s.found() ? static_cast<double>(s.distance) : std::numeric_limits<double>::infinity();
            if (s.found() && s.distance < 0) inside.push_back(i);
        }
    }
    points = x.cast<Scalar>();
    // float rounding may leave a point a hair inside: the last word is the plain push-out's
    push_out(body, points, margin);
    return report;
}

}  // namespace pb4u
