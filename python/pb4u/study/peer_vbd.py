"""The physics-based peer of tools/accuracy_vs_time.py: the VBD cloth solver of Newton-physics
(`pip install newton`, built on NVIDIA warp) on warp's CPU backend.

Each frame start becomes one Newton-physics model: the garment as cloth (our rest shape, StVK
membrane with our μ and λ, dihedral bending with our bending stiffness, our area density), the
body at t+1 as a static collision mesh, the state set to (x_t, v_t). Then one frame of VBD with its
own settings (substeps, iterations, contact stiffness) as its examples use them. Building the model
is not timed; colliding and stepping are.
"""
from __future__ import annotations

import time

import numpy as np

SUBSTEPS = 10
ITERATIONS = 10


class VbdPeer:
    def __init__(self, substeps: int = SUBSTEPS, iterations: int = ITERATIONS):
        import newton   # noqa: F401  (fails here when it is not installed)
        import warp as wp
        wp.config.quiet = True      # no banner, no per-module compile messages
        wp.config.verbose = False
        wp.init()
        self.wp = wp
        self.device = "cpu"
        self.substeps, self.iterations = substeps, iterations
        self.name = f"peer VBD ({substeps} substeps x {iterations} it)"
        self.description = (f"Newton-physics {newton.__version__} SolverVBD on warp {wp.__version__}'s CPU backend, "
                            f"{substeps} substeps of {iterations} iterations per frame (its cloth examples' "
                            "settings), our material, the body at t+1 as a static mesh; model building not timed")
        self._warm = False

    def step(self, rest: np.ndarray, faces: np.ndarray, frame, dt: float, material=None):
        import newton
        wp = self.wp
        mu, lam, bending, density = (23600.0, 44400.0, 4e-5, 0.20022) if material is None else (
            material.mu, material.lambda_, material.bending, material.density)
        builder = newton.ModelBuilder(up_axis=newton.Axis.Y, gravity=(0.0, -9.81, 0.0))
        builder.add_cloth_mesh(pos=wp.vec3(0.0, 0.0, 0.0), rot=wp.quat_identity(), scale=1.0, vel=wp.vec3(0.0, 0.0, 0.0),
                               vertices=[wp.vec3(*p) for p in np.asarray(rest, np.float64)],
                               indices=np.asarray(faces, np.int64).ravel().tolist(), density=density,
                               tri_ke=mu, tri_ka=lam, tri_kd=1e-2, edge_ke=bending, edge_kd=0.0, particle_radius=2e-3)
        body_mesh = newton.Mesh(np.asarray(frame.body_next, np.float32), np.asarray(frame.query_faces, np.int32).ravel())
        builder.add_shape_mesh(body=-1, mesh=body_mesh)
        builder.color(include_bending=True)
        model = builder.finalize(device=self.device)
        model.soft_contact_ke = 1e4
        model.soft_contact_kd = 1e-2
        model.soft_contact_mu = 0.5
        solver = newton.solvers.SolverVBD(model, iterations=self.iterations)
        pipeline = newton.CollisionPipeline(model)
        contacts = pipeline.contacts()
        control = model.control()

        def run():
            s0, s1 = model.state(), model.state()
            s0.particle_q.assign(np.ascontiguousarray(frame.x_t, np.float32))
            s0.particle_qd.assign(np.ascontiguousarray(frame.v_t / dt, np.float32))
            sub = dt / self.substeps
            started = time.perf_counter()
            for _ in range(self.substeps):
                s0.clear_forces()
                pipeline.collide(s0, contacts)
                solver.step(s0, s1, control, contacts, sub)
                s0, s1 = s1, s0
            wp.synchronize()
            return s0.particle_q.numpy().copy(), 1000.0 * (time.perf_counter() - started)

        if not self._warm:   # the first run compiles warp's kernels
            run()
            self._warm = True
        return run()
