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
* **Light cost bounded per point.** The renderer hands the integrator per-cell lists of the
  spot and point lights whose cone reaches each 8 x 8 x 4 m cell (``set_light_cells``,
  :class:`plvo_bench.render.photometry.LightGrid`); the two rules above then run over the
  point's list (virtual calls on the scene's emitter array in a symbolic loop), so a town
  with 100 lamps costs per point what one with 30 does. Directional lights stay exact.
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
  noise). The fog glow is the only *ambient* light in fog, so the illumination is diffuse and
  shadowless, as under a real fog bank, and airlight does not depend on height.
* **Lamps in fog** (``fog_sigma_s > 0``; condition keys ``fog_scatter_lights``, ``fog_albedo``,
  ``fog_phase_g``, ``fog_scatter_samples``): each camera ray segment adds the single
  scattering of the spot/point lights, ``L_s = int_0^s sigma_s T(x) p(cos) I(dir) / d^2
  T(d) V dx`` with ``sigma_s = albedo x sigma_t`` and a Henyey-Greenstein phase ``p`` (g =
  0.85 by default: fog droplets scatter forward), estimated with ``fog_scatter_samples``
  stratified *equiangular* samples per light (Kulla & Fajardo 2012: the pdf follows the
  light's 1/d^2 along the ray, so the estimate stays bounded next to the lamp) and one
  shadow ray each (halos are shadowed: a pole or a car cuts its beam). The fog's source
  function is then ``J = L_fog + albedo x (lamp in-scattering)``: ``L_fog`` stays the
  ambient term (the diffused sky light of the fog bank, which holds no lamp light), the
  extinction stays ``sigma_t``, so nothing is counted twice. Left out: multiple scattering of
  lamp light and lamp light the fog scatters onto surfaces. Cost is bounded: the ray is
  integrated up to optical depth ``FOG_SCATTER_OPTICAL_DEPTH``, and with per-cell light lists
  it is cut into ``FOG_SCATTER_PIECES`` pieces that each scatter the lights their midpoint's
  cell lists. Checked against Mitsuba's ``volpath`` (single scattering only,
  tools/fog_halo_check.py, results/fog_halo_check.json).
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
import numpy as np

NAME = "plvo_path"
AOV_NAMES = ["albedo.R", "albedo.G", "albedo.B", "nn.X", "nn.Y", "nn.Z", "dist"]
# Below this rotation angle (rad) the Rodrigues / SE(3) coefficients use their Taylor series:
# (theta - sin theta) / theta^3 loses all float32 digits for small theta. At 0.5 rad the
# series (to theta^6) is exact to 1e-8.
SERIES_THETA = 0.5
# Single scattering of the lamps in fog is integrated over a camera ray up to this optical
# depth: beyond it the camera sees exp(-6) = 0.25 % of any halo (and the light reaching the
# point is attenuated further), so the cap costs < 0.25 % of the in-scattered radiance.
FOG_SCATTER_OPTICAL_DEPTH = 6.0
# With per-cell light lists the capped camera ray is cut into this many equal pieces; each
# piece scatters the lights its midpoint's cell lists (bounded cost: pieces x list length).
FOG_SCATTER_PIECES = 6
GOLDEN = 0.6180339887498949  # additive recurrence: decorrelated uniforms from one draw


def hg_phase(cos_theta, g):
    """Henyey-Greenstein phase function (1/sr); ``cos_theta`` between the light's propagation
    direction and the scattered one (g > 0: forward). Works on floats, numpy and Dr.Jit."""
    return (1.0 - g * g) / (4.0 * np.pi * (1.0 + g * g - 2.0 * g * cos_theta) ** 1.5)


def _frac(x):
    return x - dr.floor(x)


def equiangular(u, delta, dist, a, b, lib=np):
    """Kulla & Fajardo (2012) equiangular sample of t in [a, b] for a point light at ray
    parameter ``delta`` and perpendicular distance ``dist`` from the ray: (t, 1 / pdf).

    The pdf is proportional to 1 / (dist^2 + (t - delta)^2), the light's inverse-square
    falloff along the ray, so (intensity / d^2) / pdf is bounded: no variance spike near the
    lamp. ``lib``: numpy (tests, tools) or drjit (the kernel).
    """
    atan = lib.arctan if lib is np else lib.atan
    th_a, th_b = atan((a - delta) / dist), atan((b - delta) / dist)
    t = delta + dist * lib.tan(th_a + u * (th_b - th_a))
    return t, (th_b - th_a) * (dist * dist + (t - delta) ** 2) / dist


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
            # Single scattering of the spot/point lights on camera rays (0: off): sigma_s =
            # albedo x sigma_t, HG phase of asymmetry fog_phase_g, equiangular samples per light.
            self.fog_sigma_s = float(props.get("fog_sigma_s", 0.0))
            self.fog_phase_g = float(props.get("fog_phase_g", 0.85))
            self.fog_scatter_samples = int(props.get("fog_scatter_samples", 1))
            self.write_aux = bool(props.get("aux", True))
            # Diagnostic: False leaves the camera ray's own segment out of the fog (surfaces
            # are still lit through it), giving the J of Koschmieder's I = J t + A (1 - t).
            self.fog_camera = bool(props.get("fog_camera", True))
            self._cells = None  # per-cell light lists (set_light_cells), None: every light exactly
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
            """Exact direct light: every delta light, one shadow ray each (zero variance).

            With light cells: the directional lights and every light the cell lists."""
            L = mi.Spectrum(0.0)
            for e in self._global_lights(delta):
                c, ok, ray = self._delta_contrib(scene, si, bsdf, ctx, e, active)
                vis = ok & ~scene.ray_test(ray, ok)
                L += dr.select(vis, c, 0.0)
            if self._cells is not None:
                L += self._direct_cells(scene, si, bsdf, ctx, active)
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
            for ds, w, ok in self._candidates(scene, sampler, si, delta, active):
                cos = dr.abs(dr.dot(si.n, ds.d))
                weight = dr.select(ok & (ds.pdf > 0), mi.luminance(w) * cos, 0.0)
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

        # ---------------------------------------------------------------- light cells
        # Night cost independent of the number of emitters (issue 22, item 8): with
        # set_light_cells the spot/point lights are not looped over. Each shading point looks
        # up its cell's list of at most ``slots`` lights (those whose cone reaches the cell,
        # best ranked first: photometry.LightGrid) and evaluates them through virtual calls
        # on the scene's emitter array: at a camera ray's hit every listed light exactly,
        # with one shadow ray each (still zero variance); at a bounce one listed light drawn
        # in proportion to its value there (unbiased over the list), one shadow ray. Work per
        # point follows the cell's list, not the town's lamp count; lights a full list had
        # no room for are the only bias (LightGrid.table reports them). Directional lights
        # stay exact.

        def set_light_cells(self, grid, table, positions, axes, cos_cutoff, peak_cd) -> None:
            """Per-cell light lists (photometry.LightGrid.table): emitter indices in
            ``scene.emitters()`` order (-1 = empty, listed lights first), and per emitter
            index its world position, axis, cosine of the cutoff and peak intensity (bounce
            pick weights).


            Grid geometry becomes kernel literals (keep it fixed per scene); the tables are
            data and may change every frame without recompiling.
            """
            k = int(grid.slots)
            t = np.asarray(table, np.int64).reshape(-1, k)
            self._cells = {
                "origin": (float(grid.x0), float(grid.y0), float(grid.z0)),
                "size": (float(grid.cell_m), float(grid.cell_m), float(grid.layer_m)),
                "n": (int(grid.nx), int(grid.ny), int(grid.nz)),
                "slots": k,
                "table": mi.UInt32(np.where(t < 0, 0xFFFFFFFF, t).astype(np.uint32).ravel()),
                "count": mi.UInt32((t >= 0).sum(axis=1).astype(np.uint32)),
                "pos": mi.Point3f(*np.asarray(positions, np.float32).reshape(-1, 3).T),
                "peak": mi.Float(np.asarray(peak_cd, np.float32).ravel()),
                "axis": mi.Vector3f(*np.asarray(axes, np.float32).reshape(-1, 3).T),
                "cos_cut": mi.Float(np.asarray(cos_cutoff, np.float32).ravel()),
            }

        def _global_lights(self, delta):
            """The delta lights evaluated one by one: all of them, or only directional ones with cells."""
            if self._cells is None:
                return delta
            return [e for e in delta if not mi.has_flag(e.flags(), mi.EmitterFlags.DeltaPosition)]

        def _cell_base(self, si):
            """First table entry of the point's cell (points outside the grid: the nearest cell)."""
            return self._cell_base_at(si.p)

        def _cell_base_at(self, p):
            c = self._cells
            i = [
                dr.clip(mi.Int32(dr.floor((p[a] - c["origin"][a]) / c["size"][a])), 0, c["n"][a] - 1) for a in range(3)
            ]
            return mi.UInt32((i[0] * c["n"][1] + i[1]) * c["n"][2] + i[2]) * c["slots"]

        def _cell_slot(self, scene, base, k, active):
            """Slot ``k`` (a UInt32 or int) of the cell at ``base``: (emitter pointer, valid mask)."""
            idx = dr.gather(mi.UInt32, self._cells["table"], base + k, active)
            ok = active & (idx != 0xFFFFFFFF)
            return dr.gather(mi.EmitterPtr, scene.emitters_dr(), idx, ok), ok

        def _cell_weight(self, scene, si, base, k, active):
            """Slot k's pick weight here: peak intensity x cosine / distance^2 inside the cone.

            Gathers, no virtual call: within the cone the profile is left out, so the weight
            bounds the light's value (relative profile <= 1) and value / probability never
            exceeds the list's total weight (no fireflies)."""
            c = self._cells
            idx = dr.gather(mi.UInt32, c["table"], base + k, active)
            ok = active & (idx != 0xFFFFFFFF)
            v = dr.gather(mi.Point3f, c["pos"], idx, ok) - si.p
            d2 = dr.maximum(dr.squared_norm(v), 1e-6)
            inv_d = dr.rsqrt(d2)
            cos = dr.abs(dr.dot(si.n, v)) * inv_d
            inside = -dr.dot(dr.gather(mi.Vector3f, c["axis"], idx, ok), v) * inv_d > dr.gather(
                mi.Float, c["cos_cut"], idx, ok
            )
            return dr.select(ok & inside, dr.gather(mi.Float, c["peak"], idx, ok) * cos / d2, 0.0)

        @dr.syntax
        def _cell_pick(self, scene, sampler, si, base, active):
            """One listed light drawn in proportion to its weight at this point.

            One symbolic loop over the cell's list (_cell_weight), weighted reservoir
            sampling with a single uniform number (rescaled after each decision, so it stays
            uniform), then one virtual call: the chosen light's direction sample and its
            value scaled by total / weight, an unbiased estimate of the whole list's sum.
            """
            n = dr.gather(mi.UInt32, self._cells["count"], base // self._cells["slots"], active)
            u = sampler.next_1d(active)
            total = mi.Float(0.0)
            chosen = mi.UInt32(0xFFFFFFFF)
            w_chosen = mi.Float(0.0)
            k = mi.UInt32(0)
            todo = mi.Bool(active) & (k < n)
            while todo:
                weight = self._cell_weight(scene, si, base, k, todo)
                total += weight
                p = dr.select(total > 0, weight / dr.maximum(total, 1e-30), 0.0)
                take = todo & (weight > 0) & (u < p)
                chosen = dr.select(take, k, chosen)
                w_chosen = dr.select(take, weight, w_chosen)
                u = dr.select(take, u / dr.maximum(p, 1e-30), dr.select(p > 0, (u - p) / dr.maximum(1 - p, 1e-30), u))
                u = dr.minimum(u, 0.99999994)  # keep it in [0, 1) against rounding
                k += 1
                todo &= k < n
            e, ok = self._cell_slot(scene, base, chosen, active & (chosen != 0xFFFFFFFF))
            ds, w = e.sample_direction(si, mi.Point2f(0.5, 0.5), ok)
            return ds, w * (total / dr.maximum(w_chosen, 1e-30)), ok

        def _cell_contrib(self, scene, si, bsdf, ctx, e, ok0):
            """BSDF-weighted, shadowed contribution of one listed light."""
            ds, w = e.sample_direction(si, mi.Point2f(0.5, 0.5), ok0)
            f = bsdf.eval(ctx, si, si.to_local(ds.d), ok0)
            c = f * w * self._transmittance(ds.dist)
            ok = ok0 & (ds.pdf > 0) & (dr.max(mi.unpolarized_spectrum(c)) > 0)
            vis = ok & ~scene.ray_test(si.spawn_ray_to(ds.p), ok)
            return dr.select(vis, c, 0.0)

        @dr.syntax
        def _direct_cells(self, scene, si, bsdf, ctx, active):
            """Exact direct light of every light the cell lists, one shadow ray each.

            A symbolic loop over the cell's ``count`` lights: a point pays for the lights its
            cell lists, not for every slot (unrolled slots cost ~9 % of a clear frame each,
            listed or not)."""
            base = self._cell_base(si)
            n = dr.gather(mi.UInt32, self._cells["count"], base // self._cells["slots"], active)
            L = mi.Spectrum(0.0)
            k = mi.UInt32(0)
            todo = mi.Bool(active) & (k < n)
            while todo:
                e, ok = self._cell_slot(scene, base, k, todo)
                L += self._cell_contrib(scene, si, bsdf, ctx, e, ok)
                k += 1
                todo &= k < n
            return L

        def _candidates(self, scene, sampler, si, delta, active):
            """(direction sample, value, valid) of the lights one bounce may pick.

            With cells: the directional lights and ONE light of the cell's list, drawn in
            proportion to its value here (_cell_pick) and scaled to an unbiased estimate of
            the whole list's: one pass over the list, one shadow ray.
            """
            out = []
            for e in self._global_lights(delta):
                ds, w = e.sample_direction(si, mi.Point2f(0.5, 0.5), active)
                out.append((ds, w, active))
            if self._cells is not None:
                out.append(self._cell_pick(scene, sampler, si, self._cell_base(si), active))
            return out

        # ---------------------------------------------------------------- fog

        def _segment(self, si, L, beta, active):
            """Attenuate the throughput over the segment to ``si`` and add its fog glow."""
            if self.fog_sigma_t <= 0.0:
                return L, beta
            t = self._transmittance(dr.select(si.is_valid(), si.t, dr.inf))
            L = dr.select(active, L + beta * (1.0 - t) * self.fog_radiance, L)
            return L, dr.select(active, beta * t, beta)

        # ---------------------------------------------------------------- lamps in fog
        # The fog's source function is J = L_fog + albedo x (single-scattered delta light).
        # L_fog stays the ambient term (the diffused sky light the fog holds); it contains
        # no lamp light, so adding the lamps' in-scattering counts nothing twice. Extinction
        # stays sigma_t on every segment (absorption and out-scattering alike). Only camera
        # rays get the lamps' in-scattering: halos and beams are what the camera sees;
        # light scattered by the fog onto surfaces (and multiple scattering) is left out.

        def _scatter_sample(self, scene, ray, t0, t1, u, e, pos, ok):
            """One equiangular sample of light ``e`` (at ``pos``) scattered into ``ray`` on [t0, t1]."""
            v = pos - ray.o
            delta = dr.dot(v, ray.d)
            perp = dr.maximum(dr.norm(v - delta * ray.d), 1e-4)
            t, inv_pdf = equiangular(u, delta, perp, t0, t1, dr)
            t = dr.clip(t, t0, t1)
            it = dr.zeros(mi.Interaction3f)
            it.p = ray.o + t * ray.d
            it.time = ray.time
            it.wavelengths = ray.wavelengths
            ds, w = e.sample_direction(it, mi.Point2f(0.5, 0.5), ok)
            # cos of the scattering angle: light travels along -ds.d, then on towards the camera (-ray.d)
            phase = hg_phase(dr.dot(ds.d, ray.d), self.fog_phase_g)
            c = w * (self.fog_sigma_s * phase * inv_pdf) * self._transmittance(t + ds.dist)
            live = ok & (ds.pdf > 0) & (t1 > t0) & (dr.max(mi.unpolarized_spectrum(c)) > 0)
            shadow = mi.Ray3f(it.p, ds.d, ds.dist * (1.0 - 1e-4), ray.time, ray.wavelengths)
            vis = live & ~scene.ray_test(shadow, live)
            return dr.select(vis, c, 0.0)

        def _scatter_light(self, scene, ray, t0, t1, u0, e, pos, ok):
            """Stratified equiangular estimate of one light's in-scattering on [t0, t1]."""
            n = self.fog_scatter_samples
            L = mi.Spectrum(0.0)
            for k in range(n):
                u = dr.minimum((k + _frac(u0 + k * GOLDEN)) / n, 0.99999994)
                L += self._scatter_sample(scene, ray, t0, t1, u, e, pos, ok)
            return L / n

        def _scatter_end(self, si):
            """Where a camera ray's in-scattering ends: its hit, capped at FOG_SCATTER_OPTICAL_DEPTH."""
            cap = FOG_SCATTER_OPTICAL_DEPTH / self.fog_sigma_t
            return dr.minimum(dr.select(si.is_valid(), si.t, cap), cap)

        def _fog_lights(self, scene, sampler, ray, si, delta, active):
            """In-scattered radiance of the spot/point lights along the camera ray (no cells: every light)."""
            if self.fog_sigma_s <= 0.0 or self.fog_sigma_t <= 0.0:
                return mi.Spectrum(0.0)
            t1 = self._scatter_end(si)
            if self._cells is not None:
                return self._fog_lights_cells(scene, sampler, ray, t1, active)
            L = mi.Spectrum(0.0)
            probe = dr.zeros(mi.Interaction3f)
            probe.p, probe.time, probe.wavelengths = ray.o, ray.time, ray.wavelengths
            for e in delta:
                if not mi.has_flag(e.flags(), mi.EmitterFlags.DeltaPosition):
                    continue
                pos = e.sample_direction(probe, mi.Point2f(0.5, 0.5), active)[0].p
                L += self._scatter_light(scene, ray, 0.0, t1, sampler.next_1d(active), e, pos, active)
            return L

        @dr.syntax
        def _fog_lights_cells(self, scene, sampler, ray, t1, active):
            """The same over per-cell lists: FOG_SCATTER_PIECES pieces, each with its midpoint cell's lights.

            A light whose cone reaches a piece but not its midpoint's cell is missed there
            (a bias of the cell scheme, like a full list's); cost: pieces x listed lights."""
            c = self._cells
            u0 = sampler.next_1d(active)
            step = t1 / FOG_SCATTER_PIECES
            L = mi.Spectrum(0.0)
            j = mi.UInt32(0)
            i = mi.UInt32(0)  # running light index: a fresh uniform per (piece, light)
            while active & (j < FOG_SCATTER_PIECES):
                t0 = mi.Float(j) * step
                base = self._cell_base_at(ray.o + (t0 + 0.5 * step) * ray.d)
                n = dr.gather(mi.UInt32, c["count"], base // c["slots"], active)
                k = mi.UInt32(0)
                while active & (k < n):
                    e, ok = self._cell_slot(scene, base, k, active)
                    idx = dr.gather(mi.UInt32, c["table"], base + k, ok)
                    pos = dr.gather(mi.Point3f, c["pos"], idx, ok)
                    u = _frac(u0 + mi.Float(i) * GOLDEN)
                    L += self._scatter_light(scene, ray, t0, t0 + step, u, e, pos, ok)
                    k += 1
                    i += 1
                j += 1
            return L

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
                L += self._fog_lights(scene, sampler, ray, si, delta, active)  # halos, beams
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
