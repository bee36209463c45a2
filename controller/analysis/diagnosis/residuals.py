"""What a residual looks like: size against the sensor noise, spectrum, phase, correlations."""

from __future__ import annotations

import math

import numpy as np

from controller.model.dynamics import LegDynamics
from controller.model.facts import HANGING_POSTURE_RAD, JOINT_NAMES


def noise_rad(y: np.ndarray) -> float:
    """White sensor noise (1 sigma) of a measured angle, from its third differences (robust MAD):
    a smooth motion contributes almost nothing to them at control rates, noise 20 sigma^2."""
    d3 = np.diff(np.asarray(y, dtype=float), n=3)
    if len(d3) < 8:
        return 0.0
    mad = float(np.median(np.abs(d3 - np.median(d3))))
    return 1.4826 * mad / math.sqrt(20.0)


def systematic_rad(rmse: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """The part of an RMSE the sensor noise does not account for: sqrt(max(rmse^2 - sigma^2, 0))."""
    return np.sqrt(np.maximum(np.asarray(rmse) ** 2 - np.asarray(sigma) ** 2, 0.0))


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    den = math.sqrt(float(a @ a) * float(b @ b))
    return float(a @ b) / den if den > 0 else 0.0


def _dominant(x: np.ndarray, rate_hz: float) -> tuple[float, float]:
    """(frequency [Hz] of the largest spectral peak, share of the power within +-10 % of it)."""
    x = x - x.mean()
    if len(x) < 16 or not np.any(x):
        return 0.0, 0.0
    spec = np.abs(np.fft.rfft(x * np.hanning(len(x)))) ** 2
    freq = np.fft.rfftfreq(len(x), 1.0 / rate_hz)
    spec[0] = 0.0
    k = int(np.argmax(spec))
    band = (freq >= 0.9 * freq[k]) & (freq <= 1.1 * freq[k])
    return float(freq[k]), float(spec[band].sum() / spec.sum())


def characterize(err: np.ndarray, y: np.ndarray, ref: np.ndarray, motion, sigma: np.ndarray, rows: np.ndarray,
                 rate_hz: float, dynamics: LegDynamics) -> dict:
    """Per joint: RMSE, noise, systematic part, mean, spectrum, phase against the reference,
    correlation with velocity sign, velocity, posture, gravity load and acceleration; and a
    sentence saying what dominates."""
    q, qd, qdd = motion.q[rows], motion.qd[rows], motion.qdd[rows]
    g1, g2 = dynamics.gravity(q[:, 0], q[:, 1])
    gravity = np.stack([g1, g2], 1)
    out: dict = {}
    words = []
    for j, joint in enumerate(JOINT_NAMES):
        e = err[rows, j]
        r = ref[rows, j]
        rmse = float(np.sqrt(np.mean(e ** 2)))
        sysm = float(systematic_rad(rmse, sigma[j]))
        f_res, share = _dominant(e, rate_hz)
        f_ref, _ = _dominant(r, rate_hz)
        phase = None
        if f_ref > 0:
            tt = np.arange(len(e)) / rate_hz
            z = np.exp(-2j * np.pi * f_ref * tt)
            ze, zr = np.sum((e - e.mean()) * z), np.sum((r - r.mean()) * z)
            if abs(zr) > 0:
                phase = float(np.degrees(np.angle(ze / zr)))
        corr = {
            "velocity_sign": _corr(e, np.sign(qd[:, j])),
            "velocity": _corr(e, qd[:, j]),
            "posture": _corr(e, q[:, j] - HANGING_POSTURE_RAD[j]),
            "gravity_load": _corr(e, gravity[:, j]),
            "acceleration": _corr(e, qdd[:, j]),
        }
        info = {
            "rmse_rad": rmse,
            "noise_rad": float(sigma[j]),
            "systematic_rad": sysm,
            "times_noise": sysm / sigma[j] if sigma[j] > 0 else math.inf,
            "mean_rad": float(e.mean()),
            "dominant_frequency_hz": f_res,
            "dominant_share": share,
            "reference_frequency_hz": f_ref,
            "phase_vs_reference_deg": phase,
            "correlation": corr,
        }
        out[joint] = info
        if sysm <= sigma[j]:
            words.append(f"{joint}: within the noise ({1e3 * rmse:.1f} mrad RMSE)")
            continue
        best = max(corr, key=lambda k: abs(corr[k]))
        bias = abs(info["mean_rad"]) > 0.5 * rmse
        text = f"{joint}: {1e3 * sysm:.1f} mrad systematic ({sysm / max(sigma[j], 1e-9):.0f}x the noise)"
        if bias:
            text += f", mostly a constant {1e3 * info['mean_rad']:+.1f} mrad"
        elif f_res > 0:
            text += f", at {f_res:.2f} Hz ({100 * share:.0f} % of its power"
            if f_ref > 0 and abs(f_res - f_ref) <= 0.1 * f_ref and phase is not None:
                text += f"; the reference's frequency, {phase:+.0f} deg from it"
            text += ")"
        text += f", most correlated with {best.replace('_', ' ')} ({corr[best]:+.2f})"
        if len(e) > 10:
            half = len(e) // 2
            a, b = np.sqrt(np.mean(e[:half] ** 2)), np.sqrt(np.mean(e[half:] ** 2))
            if b > 1.5 * a:
                text += f", growing over time ({1e3 * a:.1f} -> {1e3 * b:.1f} mrad)"
            info["first_half_rmse_rad"], info["second_half_rmse_rad"] = float(a), float(b)
        words.append(text)
    out["description"] = "; ".join(words)
    return out
