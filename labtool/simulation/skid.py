"""Sessions of a robot whose wheels slip in its turns, seen by motion capture: the screen's hard case.

A skid-steer robot (four wheels, averaged per side) turns by sliding: its
body turns by some percent less than its wheels say, that percentage varies
within a turn (the wheels grip and let go), the body skids sideways about a
point ahead of or behind its axle, and the forward travel slips too. Seen by
motion capture (0.1-0.5 mm, 100-200 Hz) the difference between the poses and
slip-free odometry is then almost all slip, and it drifts fast. The world of
`drivers.sim` slips as a white random walk in wheel travel; this one slips the
way such a robot does, and writes the session by hand through
`labtool.session.writer`, so the same reader and checks see it.

The truth is in the manifest (`simulation`), as in the other simulated sessions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from scipy.signal import lfilter

from labtool.kinematics.params import Params
from labtool.session.writer import Writer

STEP = 0.001  # s: the integration step of the true motion


@dataclass
class SkidConfig:
    """The robot, its slip and the sampling (SI units)."""

    duration: float = 40.0  # s of identification
    validation: float = 0.0  # s of validation after it, on the same kind of manoeuvres
    seed: int = 0
    true: Params = field(default_factory=lambda: Params(0.0503, 0.0498, 0.305))
    nominal: Params = field(default_factory=lambda: Params(0.05, 0.05, 0.30))
    ticks_per_rev: int = 4096
    speed: float = 0.4  # m/s on straights and arcs
    turn_rate: float = 1.2  # rad/s on spins (arcs: half of it)
    turn_slip: tuple[float, float] = (0.01, 0.08)  # fraction of the wheels' turning the body loses, per turn
    chatter: tuple[float, float] = (2.0, 6.0)  # Hz: how fast the slip varies within a turn
    stick: float = 0.0  # s: 0, the slip varies as a sine; > 0, the wheels grip and let go (stick-slip),
    # a square wave smoothed over this time
    forward_slip: float = 0.3  # forward slip in a turn, as a fraction of the turning slip
    skid_point: float = 0.03  # m: how far ahead of the axle the body turns about (it skids sideways)
    camera_rate: float = 120.0
    camera_jitter: float = 0.001  # s
    sigma_xy: float = 0.0002  # m
    sigma_theta: float = math.radians(0.05)
    encoder_rate: float = 50.0
    encoder_jitter: float = 0.002  # s: of the sampling instants
    stamp_error: float = 0.0  # s: recorded encoder stamps off the sampling instants (uniform, +-)


def _manoeuvres(rng: np.random.Generator, duration: float, cfg: SkidConfig) -> tuple[np.ndarray, ...]:
    """Commanded body speed and turn rate at every STEP: straights, arcs and spins both ways, ramped."""
    n = round(duration / STEP)
    v = np.zeros(n)
    w = np.zeros(n)
    slip = np.zeros(n)  # the slip level of the current turn
    freq = np.ones(n)
    i = 0
    kinds = ("straight", "arc", "spin")
    k = 0
    while i < n:
        kind = kinds[k % 3] if k < 3 else str(rng.choice(kinds))
        k += 1
        m = int(rng.uniform(1.0, 2.5) / STEP)
        sign = 1.0 if rng.random() < 0.5 else -1.0
        if kind == "straight":
            v[i : i + m] = cfg.speed * rng.uniform(0.6, 1.0)
        elif kind == "arc":
            v[i : i + m] = cfg.speed * rng.uniform(0.5, 0.9)
            w[i : i + m] = sign * 0.5 * cfg.turn_rate * rng.uniform(0.6, 1.0)
        else:
            w[i : i + m] = sign * cfg.turn_rate * rng.uniform(0.6, 1.0)
        slip[i : i + m] = rng.uniform(*cfg.turn_slip)
        freq[i : i + m] = rng.uniform(*cfg.chatter)
        i += m
    # A speed loop: first-order lag of 0.15 s (the robot cannot jump to a new speed).
    a = STEP / 0.15
    v = lfilter([a], [1.0, a - 1.0], v)
    w = lfilter([a], [1.0, a - 1.0], w)
    return v, w, slip, freq


def simulate_skid_session(out: Path | str, cfg: SkidConfig | None = None) -> Path:
    """Write a session of a skid-steer robot under motion capture to the new folder `out`."""
    cfg = cfg or SkidConfig()
    rng = np.random.default_rng(cfg.seed)
    total = cfg.duration + cfg.validation
    v, w, level, freq = _manoeuvres(rng, total, cfg)
    n = v.size
    t = (np.arange(n) + 1) * STEP
    true = cfg.true
    # The wheels turn as the commands ask of wheels of the true radii on the true wheelbase.
    dphi_r = (v + 0.5 * true.wheelbase * w) / true.r_right * STEP
    dphi_l = (v - 0.5 * true.wheelbase * w) / true.r_left * STEP
    phi_r = np.concatenate(([0.0], np.cumsum(dphi_r)))
    phi_l = np.concatenate(([0.0], np.cumsum(dphi_l)))
    # The slip: a level per manoeuvre, varying within it (grip and release) and a little at random.
    phase = np.cumsum(2.0 * math.pi * freq * STEP) + rng.uniform(0, 2 * math.pi)
    wander = np.cumsum(rng.standard_normal(n)) * math.sqrt(STEP) * 0.05
    wander -= np.convolve(wander, np.ones(2001) / 2001, mode="same")  # no lasting drift of the level
    wave = np.sin(phase)
    if cfg.stick > 0:  # grip and release: the slip switches between about none and twice its level
        m = max(round(cfg.stick / STEP), 1)
        wave = np.convolve(np.sign(wave), np.ones(m) / m, mode="same")
    s = np.clip(level * (1.0 + 0.8 * wave) + wander * level, 0.0, 0.5)
    turning = np.abs(w) / max(cfg.turn_rate, 1e-9)
    wheel_ds = 0.5 * (true.r_right * dphi_r + true.r_left * dphi_l)
    wheel_dth = (true.r_right * dphi_r - true.r_left * dphi_l) / true.wheelbase
    dth = (1.0 - s) * wheel_dth
    ds = (1.0 - cfg.forward_slip * s * np.minimum(turning * 2.0, 1.0)) * wheel_ds
    lateral = cfg.skid_point * (1.0 + 0.5 * np.sin(phase + 1.0)) * dth  # sideways skid about a point ahead
    theta0 = 0.3
    theta = theta0 + np.concatenate(([0.0], np.cumsum(dth)))
    mid = theta[:-1] + 0.5 * dth
    x = np.concatenate(([0.0], np.cumsum(ds * np.cos(mid) - lateral * np.sin(mid))))
    y = np.concatenate(([0.0], np.cumsum(ds * np.sin(mid) + lateral * np.cos(mid))))
    tt = np.concatenate(([0.0], t))

    def sample(rate: float, jitter: float) -> np.ndarray:
        k = math.floor(total * rate)
        times = (np.arange(k) + 0.5) / rate + rng.uniform(-jitter, jitter, size=k)
        return times[(times > 0) & (times < total)]

    enc_t = sample(cfg.encoder_rate, cfg.encoder_jitter)
    per_rad = cfg.ticks_per_rev / (2.0 * math.pi)
    left = np.round(np.interp(enc_t, tt, phi_l) * per_rad).astype(int)
    right = np.round(np.interp(enc_t, tt, phi_r) * per_rad).astype(int)
    stamps = enc_t + rng.uniform(-cfg.stamp_error, cfg.stamp_error, size=enc_t.size)
    order = np.argsort(stamps, kind="stable")
    stamps, left, right = stamps[order], left[order], right[order]
    cam_t = sample(cfg.camera_rate, cfg.camera_jitter)
    px = np.interp(cam_t, tt, x) + cfg.sigma_xy * rng.standard_normal(cam_t.size)
    py = np.interp(cam_t, tt, y) + cfg.sigma_xy * rng.standard_normal(cam_t.size)
    pth = np.interp(cam_t, tt, theta) + cfg.sigma_theta * rng.standard_normal(cam_t.size)
    pth = np.mod(pth + math.pi, 2.0 * math.pi) - math.pi
    out = Path(out)
    manifest = {
        "software": {"name": "labtool", "component": "simulation.skid"},
        "simulation": {
            "true": true.as_dict(),
            "seed": cfg.seed,
            "skid": {
                "turn_slip": list(cfg.turn_slip),
                "chatter_hz": list(cfg.chatter),
                "forward_slip": cfg.forward_slip,
                "skid_point": cfg.skid_point,
                "stamp_error": cfg.stamp_error,
            },
            "noise": {"sigma_xy": cfg.sigma_xy, "sigma_theta": cfg.sigma_theta},
        },
        "camera": {"source": "motion capture (simulated)"},
    }
    robot = {"model": "skid4", "ticks_per_rev": cfg.ticks_per_rev, "nominal": cfg.nominal.as_dict()}
    with Writer(out, robot=robot, created=datetime.now(UTC), manifest=manifest, encoder_rtt=False) as writer:
        writer.encoders(stamps.tolist(), left.tolist(), right.tolist())
        writer.poses(cam_t.tolist(), px.tolist(), py.tolist(), pth.tolist(), ["ok"] * cam_t.size)
        writer.begin_phase("identification", 0.0, {"kind": "generic"})
        writer.end_phase(cfg.duration)
        if cfg.validation > 0:
            writer.begin_phase("validation", cfg.duration, {"kind": "generic"})
            writer.end_phase(total)
        writer.finish("complete", t=total)
    return out
