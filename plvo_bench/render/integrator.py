"""``plvo_path``: a path tracer that hands (nearly) converged radiance to the camera model.

Why our own integrator (Mitsuba's ``path`` / ``volpath`` gave fog and night frames that
were 97-99 % renderer noise at 16 spp, ENVIRONMENT.md):

* **Delta lights without Monte Carlo variance.** Street lamps, headlights and the sun are
  delta lights (spot / directional). At the first surface a camera ray hits, *every*
  delta light is evaluated with its own shadow ray (a light whose cone or cosine gives
  zero costs no ray), so the direct light of the view is exact: it has zero variance.
  At deeper vertices one delta light is picked with probability proportional to its
  unshadowed contribution at that point (cheap arithmetic over all lights, then one
  shadow ray): unbiased, and a point lit by one lamp never wastes samples on the other
  thirty. Mitsuba's global emitter selection picked lamps by one per-frame weight, so
  walls far from the camera rarely sampled the lamp that lights them (night fireflies).
* **Visible-only light geometry.** Lamp heads, headlight lenses and the sun disk are
  emissive meshes so that the camera *sees* them; their light is carried by the paired
  delta light, so their emission counts only on camera rays (no double counting, and no
  fireflies from BSDF-sampled paths that hit a 20-cm lamp head).
* **Fog in closed form.** Fog is a homogeneous absorbing and emitting medium of
  extinction ``sigma_t = 3.912 / V`` and emitted radiance ``L_fog`` (the equilibrium
  radiance field of a deep, horizontally uniform fog layer, in which the sun is fully
  diffused). Along any segment of length ``s`` the radiative transfer equation then has
  the exact solution ``L = t L_behind + (1 - t) L_fog`` with ``t = exp(-sigma_t s)``,
  which is Koschmieder's law for every ray — camera rays and the rays that light a
  surface alike. We integrate it exactly instead of sampling free-flight distances
  (volpath's estimator of the same integral is a Bernoulli draw per sample, hence the
  noise). The fog glow is the only light in fog, so the illumination is diffuse and
  shadowless, as under a real fog bank, and airlight does not depend on height.
* **Environment light** (the constant sky) is reached by BSDF sampling only: for a
  constant environment and diffuse surfaces cosine sampling is already near-optimal and
  keeps the estimator free of MIS weights.

The integrator also writes first-hit albedo and normal AOVs, the auxiliary buffers the
denoiser (Intel Open Image Denoise, :mod:`plvo_bench.render.denoise`) can use, and the
first-hit ray distance (the metering pass turns it into the depth that predicts blur).

**Motion blur and rolling shutter** (Mitsuba 3.9.1 has no animated transforms): the sensor
stands at the camera pose of the *start* of the frame's time span and has a shutter of
[0, 1], so each camera ray arrives with its own ``ray.time`` (stratified by the
multi-jittered sampler). :meth:`set_motion` hands the integrator the camera's motion over
the span as a constant twist (:mod:`plvo_bench.render.motion`); each camera ray is moved
to the pose at its normalised span time ``u = time * exposure / span + row / H * readout
/ span`` before it is traced. The values are opaque Dr.Jit variables, so a new frame's
motion reuses the compiled kernel. With no motion set the traced code is the static one.

It is a Python integrator traced into the same LLVM/CUDA kernel as Mitsuba's own, so it
needs a JIT variant; on ``scalar_rgb`` (called per sample from C++) use Mitsuba's
integrators (``render.integrator = "mitsuba"``).
"""

from __future__ import annotations

# Module-level imports (not inside _make_class): @dr.syntax recompiles ``sample`` against the
# module globals, so ``mi``/``dr`` must live here. Importing sets no variant.
import drjit as dr
import mitsuba as mi

NAME = "plvo_path"
AOV_NAMES = ["albedo.R", "albedo.G", "albedo.B", "nn.X", "nn.Y", "nn.Z", "dist"]
# Below this rotation angle (rad) the Rodrigues / SE(3) coefficients use their Taylor series:
# (theta - sin theta) / theta^3 loses all float32 digits for small theta. At 0.5 rad the
# series (to theta^6) is exact to 1e-8.
SERIES_THETA = 0.5

_registered: set[str] = set()


def register() -> None:
    """Register ``plvo_path`` with Mitsuba for the current variant (idempotent)."""
    variant = mi.variant()
    if variant in _registered:
        return
    cls = _make_class()
    mi.register_integrator(NAME, lambda props: cls(props))
    _registered.add(variant)


def _make_class():
    # The class is built after the variant is set: mi.SamplingIntegrator and the Dr.Jit
    # types it uses belong to the active variant.

    class PlvoPathIntegrator(mi.SamplingIntegrator):
        def __init__(self, props: mi.Properties):
            super().__init__(props)
            self.max_depth = int(props.get("max_depth", 6))
            self.fog_sigma_t = float(props.get("fog_sigma_t", 0.0))
            self.fog_radiance = float(props.get("fog_radiance", 0.0))
            self.write_aux = bool(props.get("aux", True))
            # Diagnostic: False leaves the camera ray's own segment out of the fog (surfaces
            # are still lit through it), giving the J of Koschmieder's I = J t + A (1 - t).
            self.fog_camera = bool(props.get("fog_camera", True))
            self.motion = None  # set per frame and camera by set_motion

        def set_motion(self, m) -> None:
            """Camera motion of the next render (a :class:`motion.RayMotion`), or None: static."""
            if m is None:
                self.motion = None
                return

            def vec(x):
                return dr.opaque(mi.Vector3f, [float(v) for v in x])

            def num(x):
                return dr.opaque(mi.Float, float(x))

            self.motion = {
                "c0": vec(m.centre),
                "omega": vec(m.omega),
                "nu": vec(m.nu),
                "y_axis": vec(m.y_axis),
                "z_axis": vec(m.z_axis),
                "time_scale": num(m.time_scale),
                "row_scale": num(m.row_scale),
                "fy_h": num(m.fy / m.height),
                "cy_h": num((m.cy + 0.5) / m.height),
            }

        def aov_names(self):
            return list(AOV_NAMES) if self.write_aux else []

        # ---------------------------------------------------------------- lights

        def _lights(self, scene):
            emitters = list(scene.emitters())
            delta = [e for e in emitters if mi.has_flag(e.flags(), mi.EmitterFlags.Delta)]
            env = scene.environment()
            return delta, env

        def _transmittance(self, dist):
            if self.fog_sigma_t <= 0.0:
                return mi.Float(1.0)
            return dr.exp(-self.fog_sigma_t * dr.minimum(dist, 1e6))

        def _delta_contrib(self, scene, si, bsdf, ctx, e, active):
            """Unshadowed contribution of one delta light and its shadow ray."""
            ds, w = e.sample_direction(si, mi.Point2f(0.5, 0.5), active)
            wo = si.to_local(ds.d)
            f = bsdf.eval(ctx, si, wo, active)
            c = f * w * self._transmittance(ds.dist)
            ok = active & (ds.pdf > 0) & (dr.max(mi.unpolarized_spectrum(c)) > 0)
            return c, ok, si.spawn_ray_to(ds.p)

        def _direct_all(self, scene, si, bsdf, ctx, delta, active):
            """Exact direct light: every delta light, one shadow ray each (zero variance)."""
            L = mi.Spectrum(0.0)
            for e in delta:
                c, ok, ray = self._delta_contrib(scene, si, bsdf, ctx, e, active)
                vis = ok & ~scene.ray_test(ray, ok)
                L += dr.select(vis, c, 0.0)
            return L

        def _direct_one(self, scene, sampler, si, bsdf, ctx, delta, active):
            """One delta light, picked in proportion to its unshadowed irradiance here.

            The pick weight is the light's value times the cosine at the surface (no BSDF:
            evaluating 30+ glossy BSDFs per bounce cost more than it saved); the chosen
            light's BSDF value and shadow ray follow. Unbiased: every light that can
            reach the point has a positive probability.
            """
            picks = []
            total = mi.Float(0.0)
            for e in delta:
                ds, w = e.sample_direction(si, mi.Point2f(0.5, 0.5), active)
                cos = dr.abs(dr.dot(si.n, ds.d))
                weight = dr.select(active & (ds.pdf > 0), mi.luminance(w) * cos, 0.0)
                picks.append((ds, w, weight))
                total += weight
            u = sampler.next_1d(active) * total
            acc = mi.Float(0.0)
            w_sel = mi.Spectrum(0.0)
            p_sel = mi.Float(0.0)
            d_sel, dist_sel, pt_sel = mi.Vector3f(0.0), mi.Float(0.0), mi.Point3f(0.0)
            for ds, w, weight in picks:
                sel = (weight > 0) & (u >= acc) & (u < acc + weight)
                w_sel = dr.select(sel, w, w_sel)
                p_sel = dr.select(sel, weight, p_sel)
                d_sel = dr.select(sel, ds.d, d_sel)
                dist_sel = dr.select(sel, ds.dist, dist_sel)
                pt_sel = dr.select(sel, ds.p, pt_sel)
                acc += weight
            have = active & (p_sel > 0)
            f = bsdf.eval(ctx, si, si.to_local(d_sel), have)
            c = f * w_sel * self._transmittance(dist_sel) * (total / dr.maximum(p_sel, 1e-30))
            vis = have & ~scene.ray_test(si.spawn_ray_to(pt_sel), have)
            return dr.select(vis, c, 0.0)

        # ---------------------------------------------------------------- fog

        def _segment(self, si, L, beta, active):
            """Attenuate the throughput over the segment to ``si`` and add its fog glow."""
            if self.fog_sigma_t <= 0.0:
                return L, beta
            t = self._transmittance(dr.select(si.is_valid(), si.t, dr.inf))
            L = dr.select(active, L + beta * (1.0 - t) * self.fog_radiance, L)
            return L, dr.select(active, beta * t, beta)

        # ---------------------------------------------------------------- motion

        def _move_camera_ray(self, ray):
            """The camera ray at its own time: pose(u) = exp(u twist) * pose(0) (see set_motion)."""
            m = self.motion
            d = ray.d
            # film row from the direction (pinhole: y = fy Y / Z + cy), as a fraction of H
            row = m["fy_h"] * dr.dot(d, m["y_axis"]) / dr.dot(d, m["z_axis"]) + m["cy_h"]
            u = ray.time * m["time_scale"] + dr.clip(row, 0.0, 1.0) * m["row_scale"]
            phi = u * m["omega"]
            th2 = dr.squared_norm(phi)
            th = dr.sqrt(th2)
            small = th < SERIES_THETA
            safe = dr.maximum(th, 1e-20)
            s_, c_ = dr.sincos(th)
            # R v = v + a phi x v + b phi x (phi x v);  V w = w + b phi x w + c phi x (phi x w)
            a_series = 1.0 - th2 / 6.0 * (1.0 - th2 / 20.0 * (1.0 - th2 / 42.0))
            b_series = 0.5 - th2 / 24.0 * (1.0 - th2 / 30.0 * (1.0 - th2 / 56.0))
            c_series = 1.0 / 6.0 - th2 / 120.0 * (1.0 - th2 / 42.0 * (1.0 - th2 / 72.0))
            a = dr.select(small, a_series, s_ / safe)
            b = dr.select(small, b_series, (1.0 - c_) / (safe * safe))
            c = dr.select(small, c_series, (safe - s_) / (safe * safe * safe))

            def rot(v):
                pv = dr.cross(phi, v)
                return v + a * pv + b * dr.cross(phi, pv)

            w = u * m["nu"]
            pw = dr.cross(phi, w)
            centre = m["c0"] + w + b * pw + c * dr.cross(phi, pw)
            out = mi.Ray3f(ray)
            out.o = mi.Point3f(centre + rot(ray.o - m["c0"]))
            out.d = dr.normalize(rot(d))
            return out

        # ---------------------------------------------------------------- main

        @dr.syntax
        def sample(self, scene, sampler, ray, medium=None, active=True):
            ctx = mi.BSDFContext()
            delta, env = self._lights(scene)
            ray = mi.Ray3f(ray)
            if self.motion is not None:
                ray = self._move_camera_ray(ray)
            active = mi.Bool(active)
            L = mi.Spectrum(0.0)
            beta = mi.Spectrum(1.0)

            # --- camera ray: visible emitters, exact direct light, first-hit AOVs
            si = scene.ray_intersect(ray, active)
            if self.fog_camera:
                L, beta = self._segment(si, L, beta, active)
            L += beta * si.emitter(scene, active).eval(si, active)  # lamp heads, sun disk, sky
            hit = active & si.is_valid()
            bsdf = si.bsdf(ray)
            aux = []
            if self.write_aux:
                albedo = dr.select(hit, bsdf.eval_diffuse_reflectance(si, hit), 0.0)
                n = dr.select(hit, si.sh_frame.n, 0.0)
                aux = [albedo[0], albedo[1], albedo[2], n[0], n[1], n[2], dr.select(hit, si.t, 0.0)]
            # max_depth counts path segments, as in Mitsuba: 1 = emitters seen directly,
            # 2 = direct light, each further unit one more bounce.
            if self.max_depth > 1:
                L += beta * self._direct_all(scene, si, bsdf, ctx, delta, hit)
            bs, bw = bsdf.sample(ctx, si, sampler.next_1d(hit), sampler.next_2d(hit), hit)
            beta *= bw
            ray = si.spawn_ray(si.to_world(bs.wo))
            active = hit & (dr.max(mi.unpolarized_spectrum(beta)) > 0) & (self.max_depth > 1)
            depth = mi.UInt32(1)  # path vertices so far

            # --- indirect bounces: environment by BSDF sampling, one delta light per vertex
            while active:
                si = scene.ray_intersect(ray, active)
                L, beta = self._segment(si, L, beta, active)
                if env is not None:
                    escaped = active & ~si.is_valid()
                    L += dr.select(escaped, beta * env.eval(si, escaped), 0.0)
                depth += 1
                hit = active & si.is_valid() & (depth < self.max_depth)
                bsdf = si.bsdf(ray)
                L += beta * self._direct_one(scene, sampler, si, bsdf, ctx, delta, hit)
                bs, bw = bsdf.sample(ctx, si, sampler.next_1d(hit), sampler.next_2d(hit), hit)
                beta *= bw
                ray = si.spawn_ray(si.to_world(bs.wo))
                active = hit & (dr.max(mi.unpolarized_spectrum(beta)) > 0)

            return L, mi.Bool(True), aux

    return PlvoPathIntegrator
