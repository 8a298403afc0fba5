"""An independent reference for binary collisions: the paper's force law,
written again from eqs. (1)-(3) without granjax code, integrated by scipy's
DOP853 at tight tolerance.

Two free disks in the plane; relative coordinates r = r1 - r2, g = dr/dt;
spins w1, w2. Force on disk 1: F = F_N n + F_S s with n = r/|r| and the
friction F_S opposing the contact-point slip.
"""
import math

import numpy as np
from scipy.integrate import solve_ivp

YOUNGS, GAMMA_N, GAMMA_S, MU, DENSITY = 7.5e7, 7.0e2, 30.0, 0.5, 2.0


def collision(r1, r2, speed, angle_deg=0.0, *, modulus=YOUNGS, gamma_n=GAMMA_N, gamma_s=GAMMA_S,
              mu=MU, density=DENSITY, attractive=False, friction=True, rtol=1e-11):
    m1, m2 = density * math.pi * r1**2, density * math.pi * r2**2
    i1, i2 = 0.5 * m1 * r1**2, 0.5 * m2 * r2**2
    meff, reff = m1 * m2 / (m1 + m2), r1 * r2 / (r1 + r2)
    th = math.radians(angle_deg)
    # Disk 1 left of disk 2, approaching: r = r1 - r2 = (-(R1+R2), 0); g = v1 - v2.
    y0 = np.array([-(r1 + r2) * (1 + 1e-12), 0.0, speed * math.cos(th), speed * math.sin(th), 0.0, 0.0])

    def forces(y):
        rx, ry, gx, gy, w1, w2 = y
        d = math.hypot(rx, ry)
        xi = r1 + r2 - d
        if xi <= 0:
            return 0.0, 0.0, 0.0, 0.0, xi
        # unit vector from disk 2 to disk 1
        nx, ny = rx / d, ry / d
        xidot = -(gx * nx + gy * ny)
        fn = math.sqrt(reff) * (modulus * 2.0 / 3.0 * xi**1.5 + gamma_n * math.sqrt(xi) * xidot)
        if not attractive:
            fn = max(fn, 0.0)
        # tangent (n_y, -n_x); slip velocity of the contact point, eq. (3)
        tx, ty = ny, -nx
        vrel = gx * tx + gy * ty + r1 * w1 + r2 * w2
        fs = 0.0
        if friction:
            fs = math.copysign(min(gamma_s * meff * abs(vrel), mu * abs(fn)), vrel)
        fx, fy = fn * nx - fs * tx, fn * ny - fs * ty
        return fx, fy, fs, fn, xi

    def rhs(t, y):
        fx, fy, fs, fn, xi = forces(y)
        # relative acceleration = F/m1 + F/m2 = F/meff; torques -R_i F_S on both
        return [y[2], y[3], fx / meff, fy / meff, -r1 * fs / i1, -r2 * fs / i2]

    def separated(t, y):
        return (r1 + r2) - math.hypot(y[0], y[1])  # xi; the contact ends when it falls through 0

    separated.terminal = True
    separated.direction = -1

    k = (2 / 3) * modulus * math.sqrt(reff)
    tc = 3.218065 * (meff**2 / (k**2 * speed * math.cos(th))) ** 0.2
    sol = solve_ivp(rhs, (0, 5 * tc), y0, method="DOP853", rtol=rtol, atol=1e-14 * speed,
                    events=separated, dense_output=True, max_step=tc / 200)
    t_end = sol.t_events[0][0]
    y_end = sol.y_events[0][0]
    n0 = np.array([-1.0, 0.0])
    d = math.hypot(y_end[0], y_end[1])
    n1 = np.array([y_end[0], y_end[1]]) / d
    g0, g1 = y0[2:4], y_end[2:4]
    t0v, t1v = np.array([n0[1], -n0[0]]), np.array([n1[1], -n1[0]])
    vt0 = g0 @ t0v
    vt1 = g1 @ t1v + r1 * y_end[4] + r2 * y_end[5]
    # time with F_N > 0, on a fine grid of the dense output
    ts = np.linspace(0, t_end, 20001)
    fns = np.array([forces(sol.sol(t))[3] for t in ts])
    t_force = ts[fns > 0].max() - ts[fns > 0].min() if np.any(fns > 0) else 0.0
    xis = np.array([forces(sol.sol(t))[4] for t in ts])
    return {
        "restitution": -(g1 @ n1) / (g0 @ n0),
        "tangential_restitution": vt1 / vt0 if abs(vt0) > 0 else float("nan"),
        "contact_time": t_end,
        "force_time": t_force,
        "max_compression": xis.max(),
        "vt_before": vt0,
        "vt_after": vt1,
        "vn": speed * math.cos(th),
    }
