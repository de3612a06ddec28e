"""A parametric synthetic walker: plausible 16-joint walks for demo stimuli and tests.

The walker is kinematic, not dynamic: the feet follow a stance/swing cycle (planted still on the
ground during stance, a smooth arc during swing), the pelvis moves at constant speed with the
vertical bob of an inverted pendulum, the knees come from two-link inverse kinematics, the trunk
leans about the hips, the head pitches about the neck and the arms swing against the legs.
The body's proportions (shoulder width and drop, hip width, leg and arm lengths, height) are
parameters too, so a population of walkers differs in build and shoulder posture, not only in
motion: without that, the neck-shoulder angles (features 2-4) would be the same for every walker
and a classifier trained on such walkers could not scale them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Final

import numpy as np
from numpy.typing import NDArray

from service.core.gait.gait import JOINT_INDEX, N_JOINTS, Gait

__all__ = ["WalkerParams", "random_walker_params", "synthesize_walk"]

# Segment lengths and heights as fractions of body height (D. A. Winter, "Biomechanics and Motor
# Control of Human Movement", anthropometric segment lengths).
_HIP_HEIGHT: Final = 0.530
_ROOT_ABOVE_HIP: Final = 0.030
_ANKLE_HEIGHT: Final = 0.039
_THIGH: Final = 0.245
_SHANK: Final = 0.246
_TRUNK: Final = 0.260  # root to the base of the neck (shoulder level)
_HEAD: Final = 0.110  # base of the neck to the head joint
_UPPER_ARM: Final = 0.186
_FOREARM: Final = 0.146
_FOOT_CLEARANCE: Final = 0.055  # ankle rise during swing


@dataclass(frozen=True)
class WalkerParams:
    """Parameters of a synthetic walk. Lengths in metres, angles in degrees.

    Attributes
    ----------
    speed : float
        Walking speed, m/s (0.1-3).
    stride_length : float
        Distance between consecutive strikes of one foot, m (0.2-2.5). The gait cycle time is
        ``stride_length / speed``.
    arm_swing_deg : float
        Amplitude of the shoulder's forward-backward swing (0-60).
    trunk_lean_deg : float
        Forward lean of the trunk about the hips (-20 = leaning back, 0 erect, up to 60 slouched).
    head_pitch_deg : float
        Head flexion about the neck relative to the trunk, positive = chin down (-45-75).
    arm_abduction_deg : float
        Openness: the arms held out sideways from the body (0-60).
    stance_width : float
        Lateral distance between the feet's lines of travel, m (0-0.5).
    duty_factor : float
        Share of the cycle a foot is on the ground (0.5-0.8; 0.5 = no double support).
    elbow_flexion_deg : float
        Constant elbow bend (0-120).
    noise_sd : float
        Standard deviation of independent Gaussian noise added to every coordinate, m (0-0.05).
    heading_deg : float
        Direction of travel, about the vertical: 0 walks along +z, 90 along +x.
    body_height : float
        Standing height with standard legs, m (1.0-2.2); all segment lengths scale with it.
    shoulder_width : float
        Distance between the shoulder joints as a share of ``body_height`` (0.15-0.35; Winter's
        0.258 by default).
    shoulder_drop : float
        How far the shoulder joints sit below the base of the neck, along the trunk, as a share
        of ``body_height`` (-0.03-0.12): small or negative = raised (shrugged, squared)
        shoulders, large = dropped (slumped) ones. With half width w and drop d the angle at the
        neck between the shoulders (feature 2) is ``180 - 2 atan(d / w)`` degrees and each
        shoulder's angle (features 3, 4) is ``atan(d / w)``.
    hip_width : float
        Distance between the hip joints as a share of ``body_height`` (0.06-0.18).
    leg_length_scale : float
        Factor on the thigh and shank lengths (0.8-1.2); the hips rise or sink with it.
    arm_length_scale : float
        Factor on the upper-arm and forearm lengths (0.8-1.2).
    """

    speed: float = 1.3
    stride_length: float = 1.4
    arm_swing_deg: float = 20.0
    trunk_lean_deg: float = 4.0
    head_pitch_deg: float = 5.0
    arm_abduction_deg: float = 8.0
    stance_width: float = 0.18
    duty_factor: float = 0.6
    elbow_flexion_deg: float = 15.0
    noise_sd: float = 0.0
    heading_deg: float = 0.0
    body_height: float = 1.75
    shoulder_width: float = 0.258
    shoulder_drop: float = 0.020
    hip_width: float = 0.104
    leg_length_scale: float = 1.0
    arm_length_scale: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{f.name} is {value!r}; expected a number")
            if not math.isfinite(value):
                raise ValueError(f"{f.name} is {value!r}; expected a finite number")
            low, high = _RANGES.get(f.name, (-math.inf, math.inf))
            if not low <= value <= high:
                raise ValueError(f"{f.name} is {value!r}; expected a value in [{low}, {high}]")

    @property
    def cycle_time(self) -> float:
        """Gait-cycle time in seconds: stride_length / speed."""
        return self.stride_length / self.speed


_RANGES: Final[dict[str, tuple[float, float]]] = {
    "speed": (0.1, 3.0),
    "stride_length": (0.2, 2.5),
    "arm_swing_deg": (0.0, 60.0),
    "trunk_lean_deg": (-20.0, 60.0),
    "head_pitch_deg": (-45.0, 75.0),
    "arm_abduction_deg": (0.0, 60.0),
    "stance_width": (0.0, 0.5),
    "duty_factor": (0.5, 0.8),
    "elbow_flexion_deg": (0.0, 120.0),
    "noise_sd": (0.0, 0.05),
    "heading_deg": (-360.0, 360.0),
    "body_height": (1.0, 2.2),
    "shoulder_width": (0.15, 0.35),
    "shoulder_drop": (-0.03, 0.12),
    "hip_width": (0.06, 0.18),
    "leg_length_scale": (0.8, 1.2),
    "arm_length_scale": (0.8, 1.2),
}


def _foot_track(
    t: NDArray[np.float64], params: WalkerParams, offset: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Forward position and height above the ankle's rest height of one foot.

    The foot strikes at times offset + k * cycle, lands beta * stride / 2 ahead of the pelvis,
    stays still for beta * cycle (stance), then swings one stride forward along a cycloid (zero
    velocity at lift-off and landing) while rising by the clearance.
    """
    cycle = params.cycle_time
    beta = params.duty_factor
    stride = params.stride_length
    k = np.floor((t - offset) / cycle)
    phase = (t - offset) / cycle - k
    plant = params.speed * (offset + k * cycle) + beta * stride / 2.0
    sigma = np.clip((phase - beta) / (1.0 - beta), 0.0, 1.0)
    forward = plant + stride * (sigma - np.sin(2.0 * np.pi * sigma) / (2.0 * np.pi))
    lift = _FOOT_CLEARANCE * params.body_height * 0.5 * (1.0 - np.cos(2.0 * np.pi * sigma))
    return forward, lift


def _knee(
    hip: NDArray[np.float64], ankle: NDArray[np.float64], thigh: float, shank: float
) -> NDArray[np.float64]:
    """Two-link inverse kinematics in the local (forward, up, left) frame, knee bent forward."""
    leg = ankle - hip
    dist = np.sqrt(np.einsum("...i,...i->...", leg, leg))
    reach = np.minimum(dist, (thigh + shank) * (1.0 - 1e-9))
    unit = leg / dist[..., None]
    along = (thigh**2 - shank**2 + reach**2) / (2.0 * reach)
    perp = np.sqrt(np.maximum(thigh**2 - along**2, 0.0))
    # In-plane normal: the forward axis with its component along the leg removed.
    normal = np.zeros_like(unit)
    normal[..., 0] = 1.0
    normal -= unit * unit[..., :1]
    normal /= np.sqrt(np.einsum("...i,...i->...", normal, normal))[..., None]
    return np.asarray(hip + unit * along[..., None] + normal * perp[..., None])


def _arm_direction(
    flexion: NDArray[np.float64], abduction: float, side: float
) -> NDArray[np.float64]:
    """Unit vector of an arm segment hanging down, swung forward by ``flexion`` (radians) and
    held out sideways by ``abduction`` (radians); ``side`` is +1 for left, -1 for right."""
    out = np.empty((*flexion.shape, 3))
    out[..., 0] = np.sin(flexion) * np.cos(abduction)
    out[..., 1] = -np.cos(flexion) * np.cos(abduction)
    out[..., 2] = side * np.sin(abduction)
    return out


def synthesize_walk(
    params: WalkerParams | None = None,
    *,
    n_frames: int = 300,
    fps: float = 30.0,
    seed: int = 0,
) -> Gait:
    """A synthetic straight walk of ``n_frames`` frames at ``fps``.

    Parameters
    ----------
    params : WalkerParams, optional
        The walker; ``WalkerParams()`` when omitted.
    n_frames : int
        At least 2.
    fps : float
        Capture rate.
    seed : int
        Seed of the noise (only used when ``params.noise_sd > 0``).

    Returns
    -------
    Gait
        Metres, y up, canonical joint order; ``source`` is "synthetic" and ``metadata`` holds the
        parameters under "walker".

    Notes
    -----
    By construction (noise-free): each foot is still for ``duty_factor * cycle_time`` per cycle
    and lands exactly ``stride_length`` ahead of its previous landing, so the foot-strike stride
    length and cycle time of METHOD.md section 3 (features 28, 29) are ``stride_length`` and
    ``stride_length / speed``. The trunk makes an angle ``trunk_lean_deg`` with the vertical
    (feature 5, ``angle_neck_vertical_back``) and the head ``180 - |head_pitch_deg|`` with the
    back (feature 6, ``angle_neck_head_back``).
    """
    params = WalkerParams() if params is None else params
    if isinstance(n_frames, bool) or not isinstance(n_frames, int) or n_frames < 2:
        raise ValueError(f"n_frames is {n_frames!r}; expected an integer of at least 2")
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not 1.0 <= fps <= 1000.0:
        raise ValueError(f"fps is {fps!r}; expected a number between 1 and 1000")
    h = params.body_height
    t = np.arange(n_frames) / float(fps)
    cycle = params.cycle_time
    legs = params.leg_length_scale
    thigh, shank = _THIGH * h * legs, _SHANK * h * legs
    half_hips = params.hip_width * h / 2.0
    ankle_rest = _ANKLE_HEIGHT * h
    half_width = params.stance_width / 2.0

    # Pelvis: constant speed, and an inverted-pendulum bob (lowest in double support, highest at
    # mid-stance) on top of the highest base height at which the legs reach the feet at every
    # moment of the cycle (searched on a fine grid of one cycle, so the motion stays smooth).
    reach = 0.985 * (thigh + shank)
    lateral = max(half_width - half_hips, 0.0)
    bob = 0.025 * h
    double_support = (params.duty_factor - 0.5) / 2.0

    def bob_at(time: NDArray[np.float64]) -> NDArray[np.float64]:
        return bob * 0.5 * (1.0 - np.cos(4.0 * np.pi * (time / cycle - double_support)))

    def reachable(time: NDArray[np.float64]) -> NDArray[np.float64]:
        limit = np.full(time.shape, np.inf)
        for offset in (0.0, cycle / 2.0):
            fwd, lift = _foot_track(time, params, offset)
            room = reach**2 - (fwd - params.speed * time) ** 2 - lateral**2
            limit = np.minimum(limit, ankle_rest + lift + np.sqrt(np.maximum(room, 0.0)))
        return limit

    grid = np.linspace(0.0, cycle, 720, endpoint=False)
    # Standard legs stand at Winter's hip height; longer or shorter ones raise or lower it.
    hip_rest = (_HIP_HEIGHT + (_THIGH + _SHANK) * (legs - 1.0)) * h
    base = min(hip_rest - bob, float(np.min(reachable(grid) - bob_at(grid))))
    pelvis_fwd = params.speed * t
    # The minimum only binds between grid points, by far less than a millimetre.
    hip_height = np.minimum(base + bob_at(t), reachable(t))
    left_fwd, left_lift = _foot_track(t, params, 0.0)
    right_fwd, right_lift = _foot_track(t, params, cycle / 2.0)

    j = JOINT_INDEX
    local = np.zeros((n_frames, N_JOINTS, 3))  # (forward, up, left)
    local[:, j["root"], 0] = pelvis_fwd
    local[:, j["root"], 1] = hip_height + _ROOT_ABOVE_HIP * h
    for name, side in (("left", 1.0), ("right", -1.0)):
        local[:, j[f"{name}_hip"], 0] = pelvis_fwd
        local[:, j[f"{name}_hip"], 1] = hip_height
        local[:, j[f"{name}_hip"], 2] = side * half_hips
    local[:, j["left_foot"]] = np.stack(
        (left_fwd, ankle_rest + left_lift, np.full(n_frames, half_width)), axis=-1
    )
    local[:, j["right_foot"]] = np.stack(
        (right_fwd, ankle_rest + right_lift, np.full(n_frames, -half_width)), axis=-1
    )
    for name in ("left", "right"):
        local[:, j[f"{name}_knee"]] = _knee(
            local[:, j[f"{name}_hip"]], local[:, j[f"{name}_foot"]], thigh, shank
        )

    lean = math.radians(params.trunk_lean_deg)
    trunk = np.array([math.sin(lean), math.cos(lean), 0.0])
    root = local[:, j["root"]]
    local[:, j["spine"]] = root + trunk * (_TRUNK * h / 2.0)
    neck = root + trunk * (_TRUNK * h)
    local[:, j["neck"]] = neck
    head_angle = lean + math.radians(params.head_pitch_deg)
    local[:, j["head"]] = neck + np.array([math.sin(head_angle), math.cos(head_angle), 0.0]) * (
        _HEAD * h
    )

    # Arms swing against the same-side leg: the left arm is forward when the right foot is.
    swing = math.radians(params.arm_swing_deg)
    abduction = math.radians(params.arm_abduction_deg)
    elbow = math.radians(params.elbow_flexion_deg)
    arm_phase = 2.0 * np.pi * (t / cycle - params.duty_factor / 2.0)
    upper_arm = _UPPER_ARM * h * params.arm_length_scale
    forearm = _FOREARM * h * params.arm_length_scale
    half_shoulders = params.shoulder_width * h / 2.0
    for name, side, sign in (("left", 1.0, 1.0), ("right", -1.0, -1.0)):
        shoulder = (
            neck + np.array([0.0, 0.0, side * half_shoulders]) - trunk * (params.shoulder_drop * h)
        )
        flexion = sign * swing * np.sin(arm_phase)
        elbow_pos = shoulder + _arm_direction(flexion, abduction, side) * upper_arm
        hand = elbow_pos + _arm_direction(flexion + elbow, abduction, side) * forearm
        local[:, j[f"{name}_shoulder"]] = shoulder
        local[:, j[f"{name}_elbow"]] = elbow_pos
        local[:, j[f"{name}_hand"]] = hand

    heading = math.radians(params.heading_deg)
    forward = np.array([math.sin(heading), 0.0, math.cos(heading)])
    left = np.array([math.cos(heading), 0.0, -math.sin(heading)])  # up x forward
    world = (
        local[..., :1] * forward
        + local[..., 1:2] * np.array([0.0, 1.0, 0.0])
        + local[..., 2:] * left
    )
    if params.noise_sd > 0.0:
        world = world + np.random.default_rng(seed).normal(0.0, params.noise_sd, world.shape)
    return Gait(
        frames=world,
        fps=float(fps),
        source="synthetic",
        metadata={"walker": {f.name: getattr(params, f.name) for f in fields(params)}},
    )


def random_walker_params(rng: np.random.Generator) -> WalkerParams:
    """Sample a varied, plausible walker.

    A latent "dominance-like" value u ~ U(-1, 1) moves the posture together, as the perception
    literature describes dominant walks: erect trunk and head up, open arms, wide swing, fast and
    long strides, squared shoulders held up (``shoulder_drop`` small) for u near 1; slouched,
    head down, closed, slow and short, shoulders slumped for u near -1. Each parameter also gets
    independent jitter, so the walkers are not a one-parameter family. The build varies
    independently of u around Winter's proportions: shoulder width 0.258 h (sd 0.012 h), hip
    width 0.104 h (sd 0.008 h), leg and arm lengths (sd 4 %), height 1.72 m (sd 8 cm). Each
    walker also gets a little capture noise, ``noise_sd ~ U(0.2, 1.2)`` mm, as motion capture
    has; it is what makes the jerk features of different walkers comparable to recorded ones.

    The shoulder drop d ~ 0.042 h - 0.012 h u (+ jitter sd 0.01 h) spans neck-shoulder angles
    of about 130-170 degrees, the range measured on recorded walks (129-153 in the shared data).

    Parameters
    ----------
    rng : numpy.random.Generator

    Returns
    -------
    WalkerParams
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng is {type(rng).__name__}; expected a numpy.random.Generator")
    u = float(rng.uniform(-1.0, 1.0))
    jitter = rng.normal(0.0, 1.0, size=14)
    speed = float(np.clip(1.25 + 0.3 * u + 0.1 * jitter[0], 0.6, 2.0))
    cycle = float(np.clip(1.08 - 0.1 * u + 0.05 * jitter[1], 0.85, 1.5))
    return WalkerParams(
        speed=speed,
        stride_length=float(np.clip(speed * cycle, 0.5, 2.0)),
        arm_swing_deg=float(np.clip(20.0 + 10.0 * u + 4.0 * jitter[2], 3.0, 45.0)),
        trunk_lean_deg=float(np.clip(7.0 - 9.0 * u + 3.0 * jitter[3], -5.0, 35.0)),
        head_pitch_deg=float(np.clip(10.0 - 15.0 * u + 5.0 * jitter[4], -20.0, 50.0)),
        arm_abduction_deg=float(np.clip(9.0 + 7.0 * u + 3.0 * jitter[5], 0.0, 30.0)),
        stance_width=float(np.clip(0.17 + 0.04 * u + 0.02 * jitter[6], 0.05, 0.35)),
        elbow_flexion_deg=float(np.clip(18.0 + 6.0 * jitter[7], 0.0, 60.0)),
        noise_sd=float(rng.uniform(0.0002, 0.0012)),
        heading_deg=float(rng.uniform(-180.0, 180.0)),
        body_height=float(np.clip(1.72 + 0.08 * jitter[8], 1.5, 1.95)),
        shoulder_width=float(np.clip(0.258 + 0.012 * jitter[9], 0.21, 0.31)),
        shoulder_drop=float(np.clip(0.042 - 0.012 * u + 0.01 * jitter[10], 0.005, 0.09)),
        hip_width=float(np.clip(0.104 + 0.008 * jitter[11], 0.08, 0.13)),
        leg_length_scale=float(np.clip(1.0 + 0.04 * jitter[12], 0.9, 1.1)),
        arm_length_scale=float(np.clip(1.0 + 0.04 * jitter[13], 0.9, 1.1)),
    )
