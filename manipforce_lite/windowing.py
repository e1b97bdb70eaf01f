"""Timestamp-based windows of asynchronous images and F/T, the batches FMT learns from.

For an anchor image frame t (the "now" of a policy step):

* **Images**: T_img frames t - ods (T_img - 1), ..., t - ods, t (ods: observation down-sampling).
  Before the episode's first frame, the first frame is repeated.
* **F/T**: T_ft = round(r W) + 1 samples at rate r over a window of W seconds. The paper's W is
  S = ods (T_img - 1) / image_rate, the nominal span of the observed frames: 30/60/120/200 Hz
  give 2/3/5/8 for S = 1/30 s (the paper states 8 at 200 Hz; its official code's rule,
  round(r / 30) + 1, gives the others). A longer ``ft_window_s`` (W > S) also shows
  the F/T before the first observed frame: a policy that replans every 8 frames (267 ms) sees a
  15 ms event in its 33 ms window about one time in eight, in a 267 ms window every time, and a
  demonstrator who answers an event 50-300 ms late answers it in a window that still holds it.
  Sample k stands for time tau_k = t_anchor - (T_ft - 1 - k) / r, so the window
  ends exactly at the anchor frame's timestamp. It is read *by time* from the native stream:
  plain decimation takes the latest native sample at or before tau_k; with anti-aliasing (the
  default below the native rate) it takes the mean of the native samples in (tau_k - 1/r, tau_k],
  a causal boxcar whose first null is at r. No sample stamped after the anchor is ever used.
  Before the stream's first sample, the first sample is repeated (counted as padding).
* **Actions**: the H (default 8) actions a_t, ..., a_t+H-1 after the anchor; past the episode's
  last action, "hold" actions (no motion, last gripper width) with ``action_is_pad`` set.

The official release quantized timestamps to 4 ms and read F/T from the future at episode
starts; here everything is exact float64 seconds.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .files import write_json_atomic
from .geometry import decode_pose_delta, encode_pose_delta, invert_transform, make_transform, pose9_from_transform, \
    transform_from_pose7
from .hardware import FT_NATIVE_RATE_HZ
from .recording import Episode, RecordingStore

__all__ = ["ACTION_FRAMES", "WindowSpec", "EpisodeArrays", "ft_sample_times", "select_ft", "image_indices",
           "action_chunk", "anchored_chunk", "window_actions",
           "Normalizer", "split_episodes", "window_index", "WindowDataset", "HOLD_ACTION", "event_observed", "event_answers",
           "event_spans", "OversampledWindows", "shift_frames"]

# How a chunk's actions are expressed (WindowSpec.action_frame, FMTConfig.action_frame).
ACTION_FRAMES = ("delta", "anchored")

# rotation_6d of the identity (first two columns), the "no rotation" of a hold action.
HOLD_ACTION = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, np.nan])


@dataclass(frozen=True)
class WindowSpec:
    """What one window holds.

    Attributes:
        n_obs_frames: T_img. obs_downsample: ods.
        image_rate_hz: nominal camera rate (sets the nominal span S).
        ft_rate_hz: r, the rate the model sees F/T at (30/60/120/200 in the paper's ablation).
        ft_native_rate_hz: the sensor's rate; below it, ``antialias`` decides the filter.
        antialias: boxcar low-pass before decimation (False: plain decimation, for the ablation).
        horizon: H, actions per chunk.
        ft_window_s: W, the F/T window's span (s); None: the observed frames' span S (the
            paper's). At least S: the window always covers the observed frames.
        action_frame: "delta", each action the step from one frame's target to the next's (the
            paper's; :func:`action_chunk`), or "anchored", each the target of its frame in the TCP
            frame tracked at the chunk's first frame (:func:`anchored_chunk`).
    """

    n_obs_frames: int = 2
    obs_downsample: int = 1
    image_rate_hz: float = 30.0
    ft_rate_hz: float = FT_NATIVE_RATE_HZ
    ft_native_rate_hz: float = FT_NATIVE_RATE_HZ
    antialias: bool = True
    horizon: int = 8
    ft_window_s: float | None = None
    action_frame: str = "delta"

    def __post_init__(self) -> None:
        if self.n_obs_frames < 1 or self.obs_downsample < 1 or self.horizon < 1:
            raise ValueError(f"n_obs_frames, obs_downsample and horizon must be >= 1: {self}")
        if self.action_frame not in ACTION_FRAMES:
            raise ValueError(f"action_frame must be one of {ACTION_FRAMES}, got {self.action_frame!r}")
        if not 0 < self.ft_rate_hz <= self.ft_native_rate_hz:
            raise ValueError(f"ft_rate_hz must be in (0, ft_native_rate_hz = {self.ft_native_rate_hz}], "
                             f"got {self.ft_rate_hz}")
        if self.ft_window_s is not None and not self.ft_window_s >= self.span_s - 1e-12:
            raise ValueError(f"ft_window_s ({self.ft_window_s} s) must be at least the observed frames' span "
                             f"({self.span_s:.4f} s)")

    @property
    def span_s(self) -> float:
        """S, the nominal span of the observed frames (s)."""
        return self.obs_downsample * (self.n_obs_frames - 1) / self.image_rate_hz

    @property
    def window_s(self) -> float:
        """W, the F/T window's span (s): ``ft_window_s``, or S."""
        return self.span_s if self.ft_window_s is None else float(self.ft_window_s)

    @property
    def n_ft(self) -> int:
        """T_ft = round(r W) + 1 (at least 1)."""
        return int(round(self.ft_rate_hz * self.window_s)) + 1

    @property
    def n_ft_frames(self) -> int:
        """The last round(r S) + 1 of the T_ft samples, the ones that span the observed frames."""
        return int(round(self.ft_rate_hz * self.span_s)) + 1


@dataclass
class EpisodeArrays:
    """The arrays of one training episode that windowing reads (all in memory).

    Attributes:
        image_time_s: (N,) the image clock. images: name -> (N, H, W, 3) uint8 (may be empty).
        ft_time_s: (M,); ft: (M, 6). action: (N - 1, 10), action k at image_time_s[k].
        pose: (N, 9) or None: the tracked TCP pose at the image times, tracker frame, as
            [x, y, z (m), rotation_6d] (``geometry.pose9_from_transform``), the input of the
            ``rgb_proprio`` baseline.
        target: (N, 9) or None: the demonstrator's commanded TCP at the image times, the same
            way (the anchored actions' targets: :func:`anchored_chunk`).
    """

    image_time_s: np.ndarray
    images: dict[str, np.ndarray]
    ft_time_s: np.ndarray
    ft: np.ndarray
    action: np.ndarray
    name: str = "episode"
    pose: np.ndarray | None = None
    target: np.ndarray | None = None

    def __post_init__(self) -> None:
        _check_clock(self.image_time_s, f"{self.name}: image_time_s")
        _check_clock(self.ft_time_s, f"{self.name}: ft_time_s")
        if len(self.ft) != len(self.ft_time_s):
            raise ValueError(f"{self.name}: {len(self.ft_time_s)} F/T timestamps for {len(self.ft)} samples")
        bad = ~np.isfinite(self.ft).all(axis=1)
        if bad.any():
            raise ValueError(f"{self.name}: F/T sample {int(np.argmax(bad))} is not finite")
        if len(self.action) != max(len(self.image_time_s) - 1, 0):
            raise ValueError(f"{self.name}: {len(self.action)} actions for {len(self.image_time_s)} frames "
                             f"(expected one per frame but the last)")
        bad = ~np.isfinite(self.action).all(axis=1)
        if bad.any():
            raise ValueError(f"{self.name}: action {int(np.argmax(bad))} is not finite")
        for key, images in self.images.items():
            if len(images) != len(self.image_time_s):
                raise ValueError(f"{self.name}: {len(images)} {key} frames for {len(self.image_time_s)} timestamps")
        for label, poses in (("pose", self.pose), ("target", self.target)):
            if poses is None:
                continue
            if poses.shape != (len(self.image_time_s), 9):
                raise ValueError(f"{self.name}: {label} has shape {poses.shape}, expected ({len(self.image_time_s)}, 9)")
            bad = ~np.isfinite(poses).all(axis=1)
            if bad.any():
                raise ValueError(f"{self.name}: {label} {int(np.argmax(bad))} is not finite")
        # Prefix sums for the boxcar filter: mean over any time interval in O(log M).
        self._cumsum = np.vstack([np.zeros((1, self.ft.shape[1])), np.cumsum(self.ft, axis=0)])

    @classmethod
    def from_episode(cls, episode: Episode, name: str = "episode", images: tuple[str, ...] = ("cam_wide", "cam_close"),
                     actions: str = "action", targets: bool = False):
        """From a training episode (processing.TRAINING_SCHEMA). ``actions``: "action" (from the
        tracked TCP, the paper's) or "target_action" (from the demonstrator's commanded target);
        ``targets``: read the commanded TCP (``target_tcp_pose``) too, for anchored actions."""
        if actions not in ("action", "target_action"):
            raise ValueError(f"actions must be 'action' or 'target_action', got {actions!r}")
        if targets and "target_tcp_pose" not in episode.streams:
            raise ValueError(f"{name}: no target_tcp_pose stream (processed before the kit recorded the commanded "
                             f"TCP): process its raw store again for anchored actions")
        tcp = episode["tcp_pose"]
        pose9 = lambda stream: pose9_from_transform(transform_from_pose7(episode[stream].data))  # noqa: E731
        return cls(tcp.time_s, {k: episode[k].data for k in images if k in episode.streams},
                   episode["ft"].time_s, episode["ft"].data, episode[actions].data, name, pose9("tcp_pose"),
                   pose9("target_tcp_pose") if targets else None)

    @classmethod
    def from_store(cls, store: RecordingStore, index: int, images: tuple[str, ...] = ("cam_wide", "cam_close"),
                   actions: str = "action", targets: bool = False):
        names = store.stream_names(index)
        streams = ["tcp_pose", "ft", actions, *[k for k in (*images, *(["target_tcp_pose"] if targets else []))
                                                 if k in names]]
        return cls.from_episode(store.episode(index, streams), f"{store.path} episode {index}", images, actions, targets)


def _check_clock(t: np.ndarray, what: str) -> None:
    t = np.asarray(t)
    if t.ndim != 1 or not np.isfinite(t).all():
        raise ValueError(f"{what} must be a 1-D array of finite seconds")
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0)) + 1
        raise ValueError(f"{what} not increasing at index {i} ({t[i]:.6f} s after {t[i - 1]:.6f} s)")


def ft_sample_times(anchor_time_s: np.ndarray, spec: WindowSpec) -> np.ndarray:
    """(A, T_ft) times tau_k = t_anchor - (T_ft - 1 - k) / r for (A,) anchor times."""
    offsets = (np.arange(spec.n_ft) - (spec.n_ft - 1)) / spec.ft_rate_hz
    return np.asarray(anchor_time_s, dtype=np.float64)[:, None] + offsets[None, :]


# A window slot whose latest F/T sample is older than this many native periods is padded: the
# sensor's clock jitters by a fraction of a period, a dropped sample or a gap shows as more.
MAX_FT_AGE_PERIODS = 2.5


def select_ft(arrays: EpisodeArrays, anchor_time_s: np.ndarray, spec: WindowSpec) -> tuple[np.ndarray, np.ndarray]:
    """F/T windows (A, T_ft, 6) for (A,) anchor times, and (A, T_ft) bool "padded" flags.

    A slot is padded (its value the first sample's, or the last one before it) where no sample
    is at or before it, or where the last one is older than ``MAX_FT_AGE_PERIODS`` native
    periods: across a gap in the stream, or past its end.

    Raises ValueError if an anchor is not finite or precedes the first F/T sample (an empty
    window).
    """
    t, x = arrays.ft_time_s, arrays.ft
    anchors = np.asarray(anchor_time_s, dtype=np.float64)
    bad = ~np.isfinite(anchors)
    if bad.any():
        raise ValueError(f"{arrays.name}: anchor time {int(np.argmax(bad))} is {anchors[bad][0]}")
    if len(t) == 0 or np.any(anchors < t[0]):
        first = t[0] if len(t) else float("nan")
        raise ValueError(f"{arrays.name}: empty F/T window: anchor at {anchors.min():.4f} s, first F/T sample "
                         f"at {first:.4f} s")
    tau = ft_sample_times(anchors, spec)
    latest = np.searchsorted(t, tau, side="right") - 1  # last sample at or before tau
    padded = latest < 0
    latest = np.maximum(latest, 0)
    padded |= tau - t[latest] > MAX_FT_AGE_PERIODS / spec.ft_native_rate_hz  # stale: a gap, or past the end
    if spec.antialias and spec.ft_rate_hz < spec.ft_native_rate_hz:
        earliest = np.searchsorted(t, tau - 1.0 / spec.ft_rate_hz, side="right")  # first sample after tau - 1/r
        earliest = np.minimum(earliest, latest)
        count = (latest - earliest + 1)[..., None]
        window = (arrays._cumsum[latest + 1] - arrays._cumsum[earliest]) / count
    else:
        window = x[latest]
    return window, padded


def image_indices(anchor: np.ndarray, spec: WindowSpec) -> tuple[np.ndarray, np.ndarray]:
    """(A, T_img) frame indices for (A,) anchor indices, and (A, T_img) "repeated first frame" flags."""
    steps = (np.arange(spec.n_obs_frames) - (spec.n_obs_frames - 1)) * spec.obs_downsample
    idx = np.asarray(anchor)[:, None] + steps[None, :]
    return np.maximum(idx, 0), idx < 0


def action_chunk(actions: np.ndarray, anchor: np.ndarray, spec: WindowSpec,
                 last_width: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, H, 10) actions a_t..a_t+H-1 and (A, H) pad flags; padding holds still at ``last_width``."""
    idx = np.asarray(anchor)[:, None] + np.arange(spec.horizon)[None, :]
    pad = idx >= len(actions)
    chunk = actions[np.minimum(idx, len(actions) - 1)].copy()
    hold = HOLD_ACTION.copy()
    hold[9] = last_width
    chunk[pad] = hold
    return chunk, pad


def anchored_chunk(arrays: EpisodeArrays, anchor: np.ndarray, spec: WindowSpec) -> tuple[np.ndarray, np.ndarray]:
    """(A, H, 10) anchored actions and (A, H) pad flags for (A,) anchor frames t: row k is the
    commanded TCP of frame t + k + 1 in the TCP frame tracked at t, [p (3) m, rotation_6d (6)],
    with the gripper width the delta actions command there (their column 9). In contact the
    target leads the tool by the press, so a row states the press itself, not a step of it that
    only adds up over the chunks to the press. Past the episode's end the last target holds."""
    if arrays.target is None or arrays.pose is None:
        raise ValueError(f"{arrays.name}: anchored actions need the tracked and the commanded TCP (pose, target)")
    anchor = np.asarray(anchor)
    n = len(arrays.action)
    step = np.minimum(anchor[:, None] + np.arange(spec.horizon)[None, :], n - 1)  # the action (and width) of each row
    pad = anchor[:, None] + np.arange(spec.horizon)[None, :] >= n
    p0, R0 = decode_pose_delta(arrays.pose[anchor])  # a pose9 is laid out as a delta's pose part
    p, R = decode_pose_delta(arrays.target[step + 1])
    relative = invert_transform(make_transform(R0, p0))[:, None] @ make_transform(R, p)
    rows = encode_pose_delta(relative[..., :3, 3], relative[..., :3, :3])
    return np.concatenate([rows, arrays.action[step, 9:]], axis=-1), pad


def window_actions(arrays: EpisodeArrays, anchor: np.ndarray, spec: WindowSpec) -> tuple[np.ndarray, np.ndarray]:
    """(A, H, 10) actions and (A, H) pad flags of the windows at ``anchor``, in ``spec.action_frame``."""
    if spec.action_frame == "anchored":
        return anchored_chunk(arrays, anchor, spec)
    return action_chunk(arrays.action, anchor, spec, arrays.action[-1, 9])


def _compand(a: np.ndarray, center: np.ndarray, half: np.ndarray, mu: float) -> np.ndarray:
    """Normalizer's compander: a component relative to its band, squeezed logarithmically past it."""
    u = np.divide(a - center, half, out=np.zeros(np.shape(a)), where=np.asarray(half) > 0)
    return np.sign(u) * np.log1p(mu * np.abs(u)) / np.log1p(mu)


def _expand(v: np.ndarray, center: np.ndarray, half: np.ndarray, mu: float) -> np.ndarray:
    """The inverse of :func:`_compand` (a component the band does not move stays at its centre)."""
    return center + half * np.sign(v) * np.expm1(np.abs(v) * np.log1p(mu)) / mu


@dataclass
class Normalizer:
    """Per-channel affine maps, fitted on the training split only, saved with a model.

    Actions: every component to [-1, 1] by its min and max (diffusion policies denoise in a
    bounded range), the rotation_6d components included. They are bounded already, but a
    per-frame rotation delta differs from the identity's (1, 0, 0, 0, 1, 0) by about 1e-3: left
    as they are, a sampling error of 1 % of the denoising range is a degree per frame, and the
    deltas, accumulated onto the robot's target, tilt the tool over within seconds. Scaled, the
    same error is 1 % of the demonstrated rotation rate. A component the demonstrations never
    vary (a gear turned only about the tool axis never tilts: two rotation_6d components are
    exactly 0) gets scale 0: it normalizes to 0 and unnormalizes to its constant, whatever the
    network outputs there. With any nonzero scale the network's error in a channel it was never
    shown moving becomes motion, and a tilt of a degree per frame jams the gear on the shaft.
    F/T: zero mean, unit variance per channel. The official code feeds F/T raw: forces of
    several newtons next to torques of a few hundredths of a newton-metre, so the torque channels,
    where alignment shows, are nearly invisible to the network's first layer.
    Tracked pose (when the episodes carry one): zero mean, unit variance per channel.

    ``action_quantile`` q > 0 maps the q and 1 - q quantiles of each action component to -1 and
    1 instead of its extremes, and clips what lies beyond (the diffusion sampler cannot produce
    it anyway): a few frames' steps, far larger than the rest, then no longer set the range the
    network's error is a fraction of. (A demonstrator that eases its press in one frame moves its
    commanded target by millimetres there, against the 0.05 mm a frame it presses with.)

    ``action_mu`` mu > 0 keeps both scales instead of clipping: each component is first taken
    relative to the band between its 1 % and 99 % quantiles (centre ``action_center``, half-width
    ``action_half``: u = (a - centre) / half) and companded, v = sign(u) log(1 + mu |u|) / log(1 + mu),
    which leaves the band in [-1, 1] and squeezes the rare large steps logarithmically; the min-max
    map (or the quantile one) then applies to v. Unnormalizing inverts both.
    """

    action_offset: np.ndarray
    action_scale: np.ndarray
    ft_mean: np.ndarray
    ft_std: np.ndarray
    pose_mean: np.ndarray = field(default_factory=lambda: np.zeros(9))
    pose_std: np.ndarray = field(default_factory=lambda: np.ones(9))
    action_quantile: float = 0.0
    action_center: np.ndarray = field(default_factory=lambda: np.zeros(10))
    action_half: np.ndarray = field(default_factory=lambda: np.ones(10))
    action_mu: float = 0.0

    @classmethod
    def fit(cls, episodes: list[EpisodeArrays], action_quantile: float = 0.0, action_mu: float = 0.0,
            spec: WindowSpec | None = None) -> "Normalizer":
        """Fitted on ``episodes`` (the training split); with an anchored ``spec``, the actions are
        those of every chunk its windows hold (:func:`anchored_chunk`), not the per-frame steps."""
        if not episodes:
            raise ValueError("Normalizer.fit needs at least one training episode")
        if not 0.0 <= action_quantile < 0.5:
            raise ValueError(f"action_quantile must lie in [0, 0.5), got {action_quantile}")
        if action_mu < 0:
            raise ValueError(f"action_mu must be at least 0, got {action_mu}")
        actions = np.concatenate([_fitted_actions(e, spec) for e in episodes])
        ft = np.concatenate([e.ft for e in episodes])
        extra = {}
        if action_mu > 0:
            band_lo, band_hi = np.quantile(actions, [0.01, 0.99], axis=0)
            # A component whose band is one value but that still moves (rare steps only) keeps its extremes' band.
            full = (actions.max(axis=0) - actions.min(axis=0)) / 2
            extra = {"action_center": (band_hi + band_lo) / 2, "action_mu": float(action_mu),
                     "action_half": np.where(band_hi - band_lo > 1e-12, (band_hi - band_lo) / 2, full)}
            actions = _compand(actions, extra["action_center"], extra["action_half"], action_mu)
        if action_quantile > 0:
            lo, hi = np.quantile(actions, [action_quantile, 1.0 - action_quantile], axis=0)
        else:
            lo, hi = actions.min(axis=0), actions.max(axis=0)
        scale = np.where(hi - lo > 1e-9, (hi - lo) / 2, 0.0)
        offset = (hi + lo) / 2
        pose = [e.pose for e in episodes if e.pose is not None]
        if pose:
            pose = np.concatenate(pose)
            extra.update(pose_mean=pose.mean(axis=0), pose_std=np.maximum(pose.std(axis=0), 1e-6))
        if action_quantile > 0:
            extra["action_quantile"] = float(action_quantile)
        return cls(offset, scale, ft.mean(axis=0), np.maximum(ft.std(axis=0), 1e-6), **extra)

    def normalize_action(self, a: np.ndarray) -> np.ndarray:
        if self.action_mu > 0:
            a = _compand(np.asarray(a, dtype=np.float64), self.action_center, self.action_half, float(self.action_mu))
        moving = self.action_scale > 0
        out = np.divide(a - self.action_offset, self.action_scale, out=np.zeros(np.shape(a)), where=moving)
        return np.clip(out, -1.0, 1.0) if self.action_quantile > 0 else out

    def unnormalize_action(self, a: np.ndarray) -> np.ndarray:
        v = a * self.action_scale + self.action_offset
        return _expand(v, self.action_center, self.action_half, float(self.action_mu)) if self.action_mu > 0 else v

    def normalize_ft(self, ft: np.ndarray) -> np.ndarray:
        return (ft - self.ft_mean) / self.ft_std

    def normalize_pose(self, pose: np.ndarray) -> np.ndarray:
        return (pose - self.pose_mean) / self.pose_std

    def to_dict(self) -> dict:
        return {k: np.asarray(v).tolist() for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: dict) -> "Normalizer":
        scalars = ("action_quantile", "action_mu")
        arrays = {k: np.asarray(v, dtype=np.float64) for k, v in values.items() if k not in scalars}
        return cls(**arrays, **{k: float(values.get(k, 0.0)) for k in scalars})

    def save(self, path: str | Path) -> None:
        write_json_atomic(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> "Normalizer":
        return cls.from_dict(json.loads(Path(path).read_text()))


def _fitted_actions(arrays: EpisodeArrays, spec: WindowSpec | None) -> np.ndarray:
    """The (M, 10) actions a normalizer spans: the steps, or every anchored chunk's rows but padding."""
    if spec is None or spec.action_frame == "delta" or not len(arrays.action):
        return arrays.action
    chunks, pad = anchored_chunk(arrays, np.arange(len(arrays.action)), spec)
    return chunks[~pad]


def split_episodes(n_episodes: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Episode indices for training and validation: whole episodes, never windows of one episode
    on both sides (neighbouring windows are near-duplicates, they would leak)."""
    if n_episodes < 1 or not 0 <= val_fraction < 1:
        raise ValueError(f"need n_episodes >= 1 and 0 <= val_fraction < 1, got {n_episodes}, {val_fraction}")
    order = np.random.default_rng(seed).permutation(n_episodes)
    n_val = int(round(val_fraction * n_episodes)) if n_episodes > 1 else 0
    n_val = min(max(n_val, 1 if val_fraction > 0 and n_episodes > 1 else 0), n_episodes - 1)
    return sorted(order[n_val:].tolist()), sorted(order[:n_val].tolist())


def window_index(episodes: list[EpisodeArrays], spec: WindowSpec) -> np.ndarray:
    """(W, 2) [episode, anchor frame] of every usable window: anchors with at least one action
    after them and at least one F/T sample at or before them. Episodes without any usable anchor
    are skipped with one warning saying how many."""
    rows, skipped = [], 0
    for e, arrays in enumerate(episodes):
        n_actions = len(arrays.action)
        if n_actions == 0 or len(arrays.ft_time_s) == 0:
            skipped += 1
            continue
        first = np.searchsorted(arrays.image_time_s, arrays.ft_time_s[0], side="left")
        anchors = np.arange(first, n_actions)
        if len(anchors) == 0:
            skipped += 1
            continue
        rows.append(np.stack([np.full(len(anchors), e), anchors], axis=1))
    if skipped:
        warnings.warn(f"skipped {skipped} of {len(episodes)} episodes without a usable window "
                      f"(no action after any frame, or no F/T before it)", stacklevel=2)
    return np.concatenate(rows) if rows else np.zeros((0, 2), np.int64)


def _square_resize(images: np.ndarray, size_px: int) -> np.ndarray:
    """Pad (N, H, W, 3) uint8 frames to square with black, then resize to size_px (the paper's
    preprocessing, at 256 px for DINOv2)."""
    import cv2

    n, h, w, _ = images.shape
    side = max(h, w)
    if h != w:
        padded = np.zeros((n, side, side, 3), np.uint8)
        padded[:, (side - h) // 2:(side - h) // 2 + h, (side - w) // 2:(side - w) // 2 + w] = images
        images = padded
    if side == size_px:
        return np.ascontiguousarray(images)
    interpolation = cv2.INTER_AREA if side > size_px else cv2.INTER_LINEAR
    return np.stack([cv2.resize(im, (size_px, size_px), interpolation=interpolation) for im in images])


def _frames_tensor(frames: np.ndarray):
    """(T, S, S, 3) uint8 frames -> (T, 3, S, S) float32 torch tensor in [0, 1]."""
    import torch

    return torch.from_numpy(np.ascontiguousarray(frames.transpose(0, 3, 1, 2))).float() / 255.0


class WindowDataset:
    """A torch-style Dataset of windows (``len``, ``__getitem__``; works with torch's DataLoader).

    Args:
        episodes: the episodes of one split.
        spec: window contents. normalizer: fitted on the training split.
        image_px: side of the square model input; images are padded and resized once, here.
        train: random shifts (pad 4 px, crop) as augmentation, training only (drawn from torch's
            generator: seed it with ``torch.manual_seed``).

    An item is a dict of torch tensors: ``cam_wide``/``cam_close`` (T_img, 3, S, S) float in [0, 1],
    ``ft`` (T_ft, 6) normalized, ``action`` (H, 10) normalized, ``action_is_pad`` (H,) bool,
    ``ft_is_pad`` (T_ft,) bool, ``image_is_pad`` (T_img,) bool, and ``pose`` (T_img, 9)
    normalized when the episodes carry a tracked pose.
    """

    def __init__(self, episodes: list[EpisodeArrays], spec: WindowSpec, normalizer: Normalizer, *,
                 image_px: int = 96, train: bool = True, shift_px: int = 4):
        self.episodes, self.spec, self.normalizer = episodes, spec, normalizer
        self.train, self.shift_px = train, shift_px
        self.index = window_index(episodes, spec)
        self.images = [{k: _square_resize(v, image_px) for k, v in e.images.items()} for e in episodes]

    def __len__(self) -> int:
        return len(self.index)

    def window(self, i: int) -> dict[str, np.ndarray]:
        """The window as numpy arrays (unnormalized F/T and actions), for inspection."""
        e, anchor = self.index[i]
        arrays = self.episodes[e]
        t_anchor = arrays.image_time_s[anchor]
        ft, ft_pad = select_ft(arrays, np.array([t_anchor]), self.spec)
        frames, image_pad = image_indices(np.array([anchor]), self.spec)
        action, action_pad = window_actions(arrays, np.array([anchor]), self.spec)
        out = {"ft": ft[0], "ft_is_pad": ft_pad[0], "action": action[0], "action_is_pad": action_pad[0],
               "image_is_pad": image_pad[0], "anchor_time_s": t_anchor, "frames": frames[0]}
        if arrays.pose is not None:
            out["pose"] = arrays.pose[frames[0]]
        for key, images in self.images[e].items():
            out[key] = images[frames[0]]
        return out

    def __getitem__(self, i: int) -> dict:
        return self.item(i)

    def batch(self, indices) -> dict:
        """The items ``indices`` collated into one batch (what ``train`` asks every dataset for)."""
        import torch

        return torch.utils.data.default_collate([self.item(int(i)) for i in indices])

    def item(self, i: int, images: bool = True) -> dict:
        """Item ``i`` (the class docstring); without ``images``, everything but the images (a
        dataset of cached image features adds its own)."""
        import torch

        w = self.window(i)
        item = {"ft": torch.from_numpy(self.normalizer.normalize_ft(w["ft"]).astype(np.float32)),
                "action": torch.from_numpy(self.normalizer.normalize_action(w["action"]).astype(np.float32)),
                "action_is_pad": torch.from_numpy(w["action_is_pad"]), "ft_is_pad": torch.from_numpy(w["ft_is_pad"]),
                "image_is_pad": torch.from_numpy(w["image_is_pad"])}
        if "pose" in w:
            item["pose"] = torch.from_numpy(self.normalizer.normalize_pose(w["pose"]).astype(np.float32))
        for key in self.images[self.index[i][0]] if images else ():
            frames = w[key]
            if self.train and self.shift_px:
                frames = self._shift(frames)
            item[key] = _frames_tensor(frames)
        return item

    def observation(self, i: int) -> dict:
        """Window ``i`` as a policy observes it, batched (leading dimension 1), for
        ``FMTPolicy.predict_action``: ``cam_wide``/``cam_close`` (1, T_img, 3, S, S) in [0, 1],
        never shifted; ``ft`` (1, T_ft, 6) in N and Nm and ``pose`` (1, T_img, 9) in m,
        unnormalized, since the policy normalizes them itself."""
        import torch

        w = self.window(i)  # unshifted frames, even in a training split
        obs = {key: _frames_tensor(w[key])[None] for key in self.images[self.index[i][0]]}
        obs["ft"] = torch.from_numpy(w["ft"].astype(np.float32))[None]
        if "pose" in w:
            obs["pose"] = torch.from_numpy(w["pose"].astype(np.float32))[None]
        return obs

    def _shift(self, frames: np.ndarray) -> np.ndarray:
        """Random translation by up to shift_px (edge-padded), the same for all frames of a window.
        Drawn from torch's generator, so a resumed training run replays the same shifts."""
        import torch

        dy, dx = (int(v) for v in torch.randint(0, 2 * self.shift_px + 1, (2,)))
        return shift_frames(frames, dy, dx, self.shift_px)


def shift_frames(frames: np.ndarray, dy: int, dx: int, shift_px: int) -> np.ndarray:
    """(N, H, W, 3) frames translated by (dy - shift_px, dx - shift_px) pixels, edge-padded: the
    augmentation of :class:`WindowDataset` for one draw of (dy, dx) in [0, 2 shift_px]."""
    s = shift_px
    padded = np.pad(frames, ((0, 0), (s, s), (s, s), (0, 0)), mode="edge")
    h, w = frames.shape[1:3]
    return padded[:, dy:dy + h, dx:dx + w]


def event_observed(event_s: float | None, window_ends_s, window_s: float) -> bool | None:
    """Whether an event at ``event_s`` lies in one of the F/T windows ``(p - window_s, p]`` ending
    at the times ``window_ends_s`` (s; e.g. a rollout's policy calls); None without an event. A
    policy that replans every n frames with a window shorter than n frames misses events between
    its windows."""
    if event_s is None:
        return None
    p = np.asarray(window_ends_s, dtype=np.float64)
    return bool(np.any((p - window_s < event_s) & (event_s <= p)))


def event_answers(metas, spec: WindowSpec = WindowSpec()) -> list[dict]:
    """How each demonstration answered its decisive event, against the F/T window a decision
    sees: from recorded episodes' metadata (``RecordingStore.meta``: ``events["event_s"]`` and
    ``phases``), one row per successful demonstration that has an event: its seed, the event's
    time, the start of the first phase after it (``answer_s``) and of the last (``done_s``, the
    answer's end: letting go), their delays after the event (``delay_s``, ``done_delay_s``; s),
    and whether the event lies inside the F/T window (the ``spec.window_s`` before a decision,
    and at least one frame at ``spec.image_rate_hz``) of every decision of the answer, its last
    one included (``in_window``). A policy without memory can take a step of the answer only
    from a window that still holds the event."""
    window_s = max(spec.window_s, 1.0 / spec.image_rate_hz)
    rows = []
    for meta in metas:
        event_s, after = _event_and_answer(meta)
        if meta.get("kind") != "demonstration" or not meta.get("success") or not after:
            continue
        rows.append({"seed": meta["seed"], "event_s": event_s, "answer_s": after[0], "done_s": after[-1],
                     "delay_s": after[0] - event_s, "done_delay_s": after[-1] - event_s,
                     "in_window": event_observed(event_s, [after[-1]], window_s)})
    return rows


def _event_and_answer(meta: dict) -> tuple[float | None, list[float]]:
    """An episode's decisive event time (s; None without one) and the start times of the phases
    after it (its answer; empty without an event)."""
    event_s = (meta.get("events") or {}).get("event_s")
    if event_s is None:
        return None, []
    return event_s, [start for _, start in meta.get("phases", ()) if start > event_s]


def event_spans(metas, lead_s: float) -> list[tuple[float, float] | None]:
    """Per episode (``RecordingStore.meta``), the span of its decisive event (s, episode clock):
    from ``lead_s`` before the event to the start of the last phase after it (the answer's end,
    letting go); None where the metadata has no event or no phase after it."""
    if lead_s < 0:
        raise ValueError(f"lead_s must be >= 0, got {lead_s}")
    spans = []
    for meta in metas:
        event_s, after = _event_and_answer(meta)
        spans.append((event_s - lead_s, after[-1]) if after else None)
    return spans


class OversampledWindows:
    """The windows of ``dataset`` (a WindowDataset or FeatureWindowDataset), those whose anchor
    frame lies in its episode's span drawn ``1 + repeats`` times an epoch.

    A demonstration spends a second or two of its ten answering the event that decides it (the
    click of a cell, a tray that gives); at a fixed number of training steps, drawing those
    windows more often weights the loss toward them without changing what any window holds.

    Args:
        spans: per episode of the dataset, ``(start_s, end_s)`` on its image clock, or None
            (:func:`event_spans`).
        repeats: extra draws of each window in a span (0: the dataset as it is).

    ``len`` counts every draw; :meth:`batch` takes indices into the draws. ValueError where no
    window lies in any span (nothing to weight: say so rather than train as if weighted).
    """

    def __init__(self, dataset, spans: list[tuple[float, float] | None], repeats: int):
        windows = getattr(dataset, "windows", dataset)  # a FeatureWindowDataset wraps its windows
        if len(spans) != len(windows.episodes):
            raise ValueError(f"{len(spans)} spans for {len(windows.episodes)} episodes")
        if repeats < 0:
            raise ValueError(f"repeats must be >= 0, got {repeats}")
        in_span = np.zeros(len(windows.index), bool)
        for w, (e, anchor) in enumerate(windows.index):
            span = spans[e]
            if span is not None:
                in_span[w] = span[0] <= windows.episodes[e].image_time_s[anchor] <= span[1]
        if repeats and not in_span.any():
            raise ValueError(f"no window of {len(windows.index)} lies in an event span "
                             f"({sum(s is not None for s in spans)} of {len(spans)} episodes have one)")
        self.dataset, self.in_span, self.repeats = dataset, in_span, repeats
        self.rows = np.concatenate([np.arange(len(in_span)), np.repeat(np.flatnonzero(in_span), repeats)])

    def __len__(self) -> int:
        return len(self.rows)

    def batch(self, indices) -> dict:
        return self.dataset.batch(self.rows[np.asarray(indices, dtype=np.int64).reshape(-1)])

    def __getitem__(self, i: int) -> dict:
        return self.dataset[int(self.rows[i])]
