"""The closed-form truth generator (tacmc.truth.imu_truth) against the forward-mode-AD generator
it replaced, kept here verbatim as the reference: node quantities for random motion (sway
harmonics, a sailing turn, heave) to ~1e-12 relative, the earth terms' analytic
derivatives against AD, and 600 s of increments for a few realisations of the chain."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tacmc  # noqa: F401  (x64)
from tacmc import chain
from tacmc import schema as config
from tacmc.frames import earth
from tacmc.frames.rotation import euler_to_dcm, skew
from tacmc.truth import flexure, imu_truth, lever_arm, motion, mounting
from tacmc.units import ARCMIN, DEG

# ------------------------------------------------------------------ the reference (AD)
# tacmc.truth.imu_truth before the closed form (git e2ddb7c), unchanged but for names: ω̇ by a
# jvp of a function that itself jvps motion.euler / motion.velocity, Γ^n by jvps of
# earth.gravity, every earth term from llh.


def _ref_gravitation_gradient_n(llh):
    lat, h = llh[0], llh[2]
    rm, rn = earth.radii(lat)
    g, dg = jax.jvp(earth.gravity, (llh,), (jnp.array([1.0, 0.0, 0.0]),))
    dg_dh = jax.jvp(earth.gravity, (llh,), (jnp.array([0.0, 0.0, 1.0]),))[1]
    z = jnp.zeros_like(g)
    grav = jnp.stack([
        jnp.stack([-g / (rn + h), z, z]),
        jnp.stack([z, -g / (rm + h), z]),
        jnp.stack([z, -dg / (rm + h), -dg_dh]),
    ])
    w = skew(earth.omega_ie_n(llh))
    return grav + w @ w


def _ref_master_rates(p, t, llh):
    e, e_dot = jax.jvp(lambda s: motion.euler(p, s), (t,), (jnp.ones_like(t),))
    v, v_dot = jax.jvp(lambda s: motion.velocity(p, s), (t,), (jnp.ones_like(t),))
    c = euler_to_dcm(e)
    w_ie = earth.omega_ie_n(llh)
    w_en = earth.omega_en_n(llh, v)
    w_ib = c.T @ (w_ie + w_en) + imu_truth.body_rate(e, e_dot)
    f_n = v_dot + jnp.cross(2.0 * w_ie + w_en, v) - earth.gravity_n(llh)
    return w_ib, c.T @ f_n, c, v


def _ref_master_rates_with_derivative(p, t, llh, llh_dot):
    def at(tau):
        w_ib, f_b, c, v = _ref_master_rates(p, tau, llh + llh_dot * (tau - t))
        return w_ib, (f_b, c, v)

    w, w_dot, (f, c, v) = jax.jvp(at, (t,), (jnp.ones_like(t),), has_aux=True)
    return w, w_dot, f, c, v


def _ref_node(p, mount, r0, flex_lever, t, llh, llh_dot, theta, theta_dot):
    w, w_dot, f, c_m_n, v_m = _ref_master_rates_with_derivative(p, t, llh, llh_dot)
    c_s_m = mounting.c_s_m(mount, theta)
    c_m_s = c_s_m.T
    r, r_dot = imu_truth.lever_arm_of(mount, r0, flex_lever, theta, theta_dot)
    d_g = c_m_n.T @ (_ref_gravitation_gradient_n(llh) @ (c_m_n @ r))
    f_s = c_m_s @ (f + lever_arm.acceleration(w, w_dot, r, r_dot) - d_g)
    return imu_truth.NodeKinematics(c_m_n, v_m, llh, w, f, c_m_s @ w, f_s, c_s_m)


def _ref_interval(p, mount, r0, flex_lever, start, t0, h, theta0, theta_dot0, theta1,
                  theta_dot1):
    llh0 = start.llh_m
    rate0 = earth.llh_rate(llh0, start.v_m)
    theta_h = 0.5 * (theta0 + theta1) + h * (theta_dot0 - theta_dot1) / 8.0
    theta_dot_h = 0.5 * (theta_dot0 + theta_dot1)
    llh_h = llh0 + 0.5 * h * rate0
    v_h = motion.velocity(p, t0 + 0.5 * h)
    rate_h = earth.llh_rate(llh_h, v_h)
    mid = _ref_node(p, mount, r0, flex_lever, t0 + 0.5 * h, llh_h, rate_h, theta_h,
                    theta_dot_h)
    llh_pred = llh0 + h * rate_h
    v1 = motion.velocity(p, t0 + h)
    rate1 = earth.llh_rate(llh_pred, v1)
    llh1 = llh0 + h / 6.0 * (rate0 + 4.0 * rate_h + rate1)
    end = _ref_node(p, mount, r0, flex_lever, t0 + h, llh1, earth.llh_rate(llh1, v1),
                    theta1, theta_dot1)

    def simpson(a, b, c):
        return h / 6.0 * (a + 4.0 * b + c)

    dtheta_s = simpson(start.w_s, mid.w_s, end.w_s) + mounting.relative_rate(
        theta_h, theta1 - theta0)
    dv_s = simpson(start.f_s, mid.f_s, end.f_s)
    if flex_lever:
        d_theta_dot_m = mounting.flexure_in_master(mount, theta_dot1 - theta_dot0)
        dv_s = dv_s + mid.c_s_m.T @ lever_arm.offset_rate(r0, d_theta_dot_m)
    return imu_truth.Increments(simpson(start.w_m, mid.w_m, end.w_m),
                                simpson(start.f_m, mid.f_m, end.f_m), dtheta_s, dv_s, end)


def _ref_first_node(p, mount, r0, flex_lever, theta, theta_dot):
    t = jnp.zeros(())
    llh = p.llh0
    return _ref_node(p, mount, r0, flex_lever, t, llh,
                     earth.llh_rate(llh, motion.velocity(p, t)), theta, theta_dot)


# ------------------------------------------------------------------ random cases


def _random_case(seed, k=3):
    """Random motion (k sway harmonics per axis, heave, speed, a turn) and slave geometry."""
    ks = jax.random.split(jax.random.key(seed), 12)
    u = jax.random.uniform
    p = motion.MotionParams(
        sway_amp=u(ks[0], (3, k), minval=0.5, maxval=12.0) * DEG,
        sway_freq=u(ks[1], (3, k), minval=0.04, maxval=0.4),
        sway_phase=u(ks[2], (3, k), maxval=2 * jnp.pi),
        heave_amp=u(ks[3], (), minval=0.2, maxval=3.0),
        heave_freq=u(ks[4], (), minval=0.05, maxval=0.3),
        heave_phase=u(ks[5], (), maxval=2 * jnp.pi),
        speed=u(ks[6], (), minval=2.0, maxval=15.0),
        course0=u(ks[7], (), minval=-jnp.pi, maxval=jnp.pi),
        turn_start=jnp.asarray(20.0), turn_duration=jnp.asarray(60.0),
        turn_angle=u(ks[8], (), minval=-2.0, maxval=2.0),
        llh0=jnp.stack([u(ks[9], (), minval=-1.3, maxval=1.3), jnp.asarray(2.0),
                        u(ks[10], (), minval=-50.0, maxval=500.0)]))
    kk = jax.random.split(ks[11], 5)
    mount = mounting.Mounting(mounting.nominal(u(kk[0], (3,), minval=-1.0, maxval=1.0)),
                              jax.random.normal(kk[1], (3,)) * 30 * ARCMIN)
    r0 = jax.random.normal(kk[2], (3,)) * 10.0
    theta = jax.random.normal(kk[3], (3,)) * 10 * ARCMIN
    theta_dot = jax.random.normal(kk[4], (3,)) * 1 * ARCMIN
    return p, mount, r0, theta, theta_dot


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


# before, at the start of, inside, at the end of and after the turn (20 s to 80 s)
TIMES = (0.0, 7.3, 20.0, 21.7, 50.0, 79.99, 80.0, 133.4)


@pytest.mark.parametrize("seed", range(6))
def test_node_closed_form_matches_forward_mode_reference(seed):
    """ω_im^m, ω̇, f^m, C_m^n, v^n, w_s, f_s, C_s^m at times before, in and after the turn,
    with and without the flexure-induced lever arm. Measured: ≤ 5.5e-16 relative (norm of
    the difference over the reference's) for every quantity and seed; asserted < 1e-12."""
    p, mount, r0, theta, theta_dot = _random_case(seed, k=1 + seed % 3)
    llh = p.llh0
    llh_dot = earth.llh_rate(llh, motion.velocity(p, jnp.asarray(50.0))) * 3.0  # any rate
    new_node = jax.jit(imu_truth.node, static_argnums=(3,))
    ref_node = jax.jit(_ref_node, static_argnums=(3,))
    new_wd = jax.jit(imu_truth.master_rates_with_derivative)
    ref_wd = jax.jit(_ref_master_rates_with_derivative)
    worst = {}
    for t in TIMES:
        t = jnp.asarray(t)
        for flex in (True, False):
            a = new_node(p, mount, r0, flex, t, llh, llh_dot, theta, theta_dot)
            b = ref_node(p, mount, r0, flex, t, llh, llh_dot, theta, theta_dot)
            for name in ("c_m_n", "v_m", "w_m", "f_m", "w_s", "f_s", "c_s_m"):
                worst[name] = max(worst.get(name, 0.0), _rel(getattr(a, name),
                                                             getattr(b, name)))
        wd_a = new_wd(p, t, llh, llh_dot)[1]
        wd_b = ref_wd(p, t, llh, llh_dot)[1]
        worst["w_dot"] = max(worst.get("w_dot", 0.0), _rel(wd_a, wd_b))
    print(f"seed {seed}: worst relative differences " +
          ", ".join(f"{k} {v:.1e}" for k, v in worst.items()))
    for name, v in worst.items():
        assert v < 1e-12, (name, v)


def test_motion_state_matches_derivatives_of_euler_and_velocity():
    p = _random_case(11, k=4)[0]
    for t in TIMES:
        t = jnp.asarray(t)
        ms = motion.state(p, t)
        e, e_d = jax.jvp(lambda s: motion.euler(p, s), (t,), (1.0,))
        e_dd = jax.jvp(lambda s: jax.jvp(lambda r: motion.euler(p, r), (s,), (1.0,))[1],
                       (t,), (1.0,))[1]
        v, v_d = jax.jvp(lambda s: motion.velocity(p, s), (t,), (1.0,))
        for a, b in ((ms.euler, e), (ms.euler_dot, e_d), (ms.euler_ddot, e_dd), (ms.v, v),
                     (ms.v_dot, v_d)):
            assert _rel(a, b) < 1e-13, (float(t), a, b)
    # the turn really is exercised: yaw acceleration from the turn inside (20, 80) s
    assert abs(float(motion.state(p, jnp.asarray(35.0)).v_dot[0])) > 1e-2


def test_earth_local_terms_and_their_derivatives_against_ad():
    for lat, h in ((0.3, 10.0), (-1.2, 800.0), (1.45, -30.0)):
        llh = jnp.array([lat, 2.0, h])
        v = jnp.array([7.0, -4.0, 0.6])
        v_dot = jnp.array([0.3, 0.2, -0.5])
        llh_dot = jnp.array([1e-6, 2e-6, 0.6])
        loc = earth.local(llh)
        assert _rel(earth.llh_rate_local(loc, v), earth.llh_rate(llh, v)) < 1e-15
        g, dg_lat, dg_h = earth.gravity_local(loc)
        g_ref, dg_lat_ref = jax.jvp(earth.gravity, (llh,), (jnp.array([1.0, 0.0, 0.0]),))
        dg_h_ref = jax.jvp(earth.gravity, (llh,), (jnp.array([0.0, 0.0, 1.0]),))[1]
        assert _rel(g, g_ref) < 1e-15
        assert _rel(dg_lat, dg_lat_ref) < 1e-12 and _rel(dg_h, dg_h_ref) < 1e-12
        assert _rel(lever_arm.gravitation_gradient_n(llh),
                    _ref_gravitation_gradient_n(llh)) < 1e-12

        def rates(tau, llh=llh, v=v, v_dot=v_dot, llh_dot=llh_dot):
            pos, vel = llh + llh_dot * tau, v + v_dot * tau
            return earth.omega_ie_n(pos), earth.omega_en_n(pos, vel)

        # a nearby latitude by angle addition, as the interval's nodes use it
        for d_lat in (1.7e-8, -3e-6, 9e-4):
            near = earth.local_near(loc, lat, llh + jnp.array([d_lat, 0.0, 1.5]))
            direct = earth.local(llh + jnp.array([d_lat, 0.0, 1.5]))
            for a, b in zip(near, direct, strict=True):
                assert abs(float(a - b)) <= 4e-16 * max(abs(float(b)), 1.0), (d_lat, a, b)
        (w_ie, w_en), (d_ie, d_en) = jax.jvp(rates, (0.0,), (1.0,))
        out = earth.frame_rates_and_derivatives_local(loc, v, v_dot, llh_dot)
        for a, b in zip(out, (w_ie, w_en, d_ie, d_en), strict=True):
            assert _rel(a, b) < 1e-12
        for a, b in zip(earth.frame_rates_local(loc, v), (w_ie, w_en), strict=True):
            assert _rel(a, b) < 1e-15


def _ulps(a, ref):
    ref = np.asarray(ref)
    return np.max(np.abs(np.asarray(a) - ref) / np.spacing(np.maximum(np.abs(ref), 1e-300)))


def test_sincos_is_sin_and_cos_and_differentiable():
    from tacmc.frames.sincos import sincos

    x = jnp.linspace(-40.0, 40.0, 37)
    s, c = jax.jit(sincos)(x)
    # against NumPy's (the C library's) sin and cos: within 2 units in the last place
    assert _ulps(s, np.sin(np.asarray(x))) <= 2 and _ulps(c, np.cos(np.asarray(x))) <= 2
    (s, c), (ds, dc) = jax.jvp(sincos, (x,), (jnp.ones_like(x),))
    np.testing.assert_allclose(ds, np.cos(np.asarray(x)), rtol=0, atol=1e-15)
    np.testing.assert_allclose(dc, -np.sin(np.asarray(x)), rtol=0, atol=1e-15)
    s2, _ = jax.vmap(sincos)(x.reshape(37, 1))
    np.testing.assert_array_equal(s2[:, 0], s)  # batching does not change a value


@pytest.mark.parametrize("scale", [1e-6, 0.7, 5.0, 1e3, 1.5e6])
def test_polynomial_sincos_is_within_two_ulp_of_the_c_library(scale):
    """The vectorisable sin/cos of the truth generator against NumPy's over |x| ≤ scale
    (rad; the sway phases of a day-long run reach ~1e5), multiples of π/2 (where the
    reduction decides the quadrant) and signed zero included."""
    from tacmc.frames.sincos import polynomial_sincos

    rng = np.random.default_rng(int(scale * 10) % 2**32)
    x = np.concatenate([rng.uniform(-scale, scale, 50000),
                        np.arange(-8, 9) * (np.pi / 2), [0.0, -0.0]])
    s, c = jax.jit(polynomial_sincos)(jnp.asarray(x))
    assert _ulps(s, np.sin(x)) <= 2 and _ulps(c, np.cos(x)) <= 2
    assert np.all(np.abs(np.asarray(s)) <= 1.0) and np.all(np.abs(np.asarray(c)) <= 1.0)
    np.testing.assert_allclose(np.asarray(s) ** 2 + np.asarray(c) ** 2, 1.0, rtol=0, atol=5e-16)


def _sailing_cfg():
    cfg = config.ChainConfig(duration_s=600.0)
    cfg.motion.kind = "sailing"
    cfg.motion.speed_mps = 10.0
    cfg.motion.course_deg = 30.0
    cfg.motion.turn_angle_deg = 90.0
    cfg.motion.turn_start_s = 100.0
    cfg.motion.turn_duration_s = 60.0
    cfg.motion.sway = "spectrum"
    cfg.motion.heave_amp_m = 1.0
    return cfg


def _increments(ch, interval_fn, first_fn, keys, n_steps):
    """Per-step increments (n_steps, lanes, 12) and the last node, with the chain's flexure
    (random, C¹) and the flexure-induced lever arm."""
    ec = ch.cfg.errors
    fp = flexure.FlexureParams(jnp.asarray(ec.flexure_sigma_arcmin) * ARCMIN,
                               jnp.asarray(ec.flexure_tau_s, dtype=jnp.float64))
    disc = flexure.discretise(fp, ch.h)

    def one(key):
        real = ch.draw(key)
        node0 = first_fn(real.motion, real.mount, real.lever_arm, True, real.flex0.theta,
                         real.flex0.theta_dot)
        z = jax.random.normal(jax.random.fold_in(key, 99), (n_steps, 3, 2))

        def step(c, zz):
            k, nd, fl = c
            fl1 = flexure.step(disc, fl, zz)
            inc = interval_fn(real.motion, real.mount, real.lever_arm, True, nd, k * ch.h,
                              ch.h, fl.theta, fl.theta_dot, fl1.theta, fl1.theta_dot)
            out = jnp.concatenate([inc.dtheta_m, inc.dv_m, inc.dtheta_s, inc.dv_s])
            return (k + 1, inc.end, fl1), out

        (_, last, _), outs = jax.lax.scan(step, (jnp.zeros((), jnp.int64), node0,
                                                 real.flex0), z)
        return outs, last

    return jax.jit(jax.vmap(one))(keys)


@pytest.mark.parametrize("sailing", [False, True])
def test_increments_600s_match_the_reference(sailing):
    """Four realisations × 600 s at 100 Hz: every increment and the final node against the
    AD generator. Measured (jax 0.10.2, this CPU): every increment within 1.0e-13 of its
    quantity's largest magnitude over the run (Δθ_m 1.0e-13, Δv_m 1.2e-14, Δθ_s 8.4e-14,
    Δv_s 9.6e-15 moored; ≤ 3.5e-15 sailing), the final node within 1.8e-14 relative, the
    final position identical in lat/lon and within 2.5e-14 m in height: last bits only.
    Asserted with margin: 1e-12, 1e-12, 1e-15 rad, 1e-10 m."""
    cfg = _sailing_cfg() if sailing else config.ChainConfig(duration_s=600.0)
    ch = chain.build(cfg)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(3), i))(jnp.arange(4))
    n = int(round(600.0 / ch.h))
    new, new_last = _increments(ch, imu_truth.interval, imu_truth.first_node, keys, n)
    ref, ref_last = _increments(ch, _ref_interval, _ref_first_node, keys, n)
    new, ref = np.asarray(new), np.asarray(ref)
    scale = np.abs(ref).reshape(-1, 4, 3).max(axis=(0, 2))  # per quantity
    err = np.abs(new - ref).reshape(-1, 4, 3).max(axis=(0, 2)) / scale
    print(f"600 s {'sailing' if sailing else 'moored'}: max |Δ| / max |ref| per "
          f"(dθ_m, dv_m, dθ_s, dv_s): " + ", ".join(f"{e:.1e}" for e in err))
    node_err = {k: _rel(getattr(new_last, k), getattr(ref_last, k))
                for k in ("c_m_n", "v_m", "w_m", "f_m", "w_s", "f_s")}
    llh_err = np.abs(np.asarray(new_last.llh_m - ref_last.llh_m)).max(axis=0)
    print(f"  final node: {node_err}; |Δllh| {llh_err}")
    assert np.all(err < 1e-12)
    assert all(v < 1e-12 for v in node_err.values())
    assert llh_err[0] < 1e-15 and llh_err[1] < 1e-15 and llh_err[2] < 1e-10
