"""The x loop of the servo, linearised: when does the paper's constant-state filter lower the MAE?

One pose parameter, no geometry: the sensor's offset from the edge x_k, an estimate
z_k = s·x_k + n_k (s: the estimator's local gain, 1 = unbiased; n_k: Gaussian errors, AR(1)
with correlation rho from step to step, sd sigma, optionally with a fraction of outlier frames
at scale× the sd), the paper's filter (constant state, Q = 0.1 mm², R_k = the frame's variance,
which for an outlier frame is its own when the outliers are flagged), and the bench's PI law
(u = Kp·ẑ + Ki·clip(Σẑ, ±5), Kp 0.5, Ki 0.3; x_{k+1} = x_k − u_k). Printed: mean |x| with no
filter and with the filter, over 4 seeds of 4000 steps each.

It is the oracle sweep `configs/filter-study.toml` without the robot, the contour or the yaw
loop, so it can sweep the estimator's gain and the error's correlation freely. Needs numpy:

    python3 -m venv VENV && VENV/bin/pip install numpy
    VENV/bin/python docs/filter-study/linear_loop.py
"""

import numpy as np

KP, KI, CLIP, Q = 0.5, 0.3, 5.0, 0.1
STEPS, BURN_IN, SEEDS = 4000, 100, 4


def lap(s, rho, sigma, filtered, seed, outlier_rate=0.0, scale=8.0, flagged=True):
    """Mean |x| of one run."""
    rng = np.random.default_rng(seed)
    x, integral, n, est, p = 0.0, 0.0, 0.0, None, None
    out = []
    for _ in range(STEPS):
        n = rho * n + np.sqrt(1.0 - rho * rho) * sigma * rng.standard_normal()
        r = sigma * sigma
        z = s * x + n
        if rng.random() < outlier_rate:
            z = s * x + scale * sigma * rng.standard_normal()
            if flagged:
                r = (scale * sigma) ** 2
        if filtered:
            if est is None:
                est, p = z, r
            else:
                prior = p + Q
                gain = prior / (prior + r)
                est, p = est + gain * (z - est), (1.0 - gain) * prior
            z = est
        integral = float(np.clip(integral + z, -CLIP, CLIP))
        x -= KP * z + KI * integral
        out.append(abs(x))
    return float(np.mean(out[BURN_IN:]))


def mae(filtered, **kw):
    return np.mean([lap(filtered=filtered, seed=k, **kw) for k in range(SEEDS)])


def main():
    print("| estimator gain s | AR(1) ρ | σ (mm) | outliers | MAE no filter | MAE paper's filter |")
    print("|---|---|---|---|---|---|")
    for s in (0.5, 1.0, 2.0):
        for rho in (0.0, 0.5, 0.8):
            for sigma in (0.15, 0.3):
                a = mae(False, s=s, rho=rho, sigma=sigma)
                b = mae(True, s=s, rho=rho, sigma=sigma)
                print(f"| {s} | {rho} | {sigma} | — | {a:.3f} | {b:.3f} |")
    for flagged in (True, False):
        kw = dict(s=1.0, rho=0.5, sigma=0.15, outlier_rate=0.1, flagged=flagged)
        a, b = mae(False, **kw), mae(True, **kw)
        label = "10 % at 8σ, flagged by σ" if flagged else "10 % at 8σ, σ constant"
        print(f"| 1.0 | 0.5 | 0.15 | {label} | {a:.3f} | {b:.3f} |")


if __name__ == "__main__":
    main()
