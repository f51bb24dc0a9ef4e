"""The policy's side of closed-loop control: the controller that observes and infers, and the executors that
turn its chunks into actions (the loop that runs them on a rig is ``control.py``; the limits ``rig/limits.py``).

Every control step t (10 Hz, as the dataset):
    microscope frame ──► the recorders' JPEG + the loader's resize (preprocess.py: the training pixels)
      + arm states ──► 4-frame history (frame-feature cache: one new frame encoded per step)
      ──► PolicyController.infer ──► chunk (5, 4) ticks ──► ChunkExecutor.add(t, chunk) ──► a_t = action(t)

Temporal ensembling follows the paper's equation exactly: a chunk predicted at step t_r covers t_r .. t_r+K-1;
at step t every active chunk r contributes its action i = t - t_r with weight w_i = exp(-lambda i), lambda 0.01,
normalised over the active chunks; chunks that no longer cover t leave the buffer. The newest chunk (i = 0) weighs
most. (LeRobot's ACT ensembler weights the OLDEST prediction most, exp(-m i) with i = 0 the oldest: the opposite.)
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from magvla_data.errors import BadInput
from magvla_data.jpeg import RECORD_QUALITY
from magvla_model.cache import FrameFeatureCache
from magvla_model.policy import MagVLAPolicy
from magvla_model.preprocess import ObservationConfig
from magvla_model.rollout_config import Execution


class TemporalEnsembler:
    """The paper's receding-horizon ensemble of overlapping chunks.

    Args:
        decay: lambda of w_i = exp(-lambda i) (0.01 in the paper).
    """

    def __init__(self, decay: float = 0.01) -> None:
        if decay < 0:
            raise BadInput("TemporalEnsembler decay must be >= 0")
        self.decay = decay
        self._chunks: deque[tuple[int, np.ndarray]] = deque()

    def reset(self) -> None:
        self._chunks.clear()

    def add(self, t_r: int, chunk: np.ndarray) -> None:
        """A chunk (K, D) predicted at global step t_r."""
        if self._chunks and t_r <= self._chunks[-1][0]:
            raise ValueError(f"chunks must arrive in step order (got t_r={t_r} after {self._chunks[-1][0]})")
        self._chunks.append((t_r, np.asarray(chunk, dtype=np.float64)))

    def action(self, t: int) -> np.ndarray:
        """The executed action at step t: the weighted mean over the chunks that cover t."""
        while self._chunks and t - self._chunks[0][0] >= len(self._chunks[0][1]):  # outdated: leaves the buffer
            self._chunks.popleft()
        active = [(t - t_r, c) for t_r, c in self._chunks if 0 <= t - t_r < len(c)]
        if not active:
            raise ValueError(f"no active chunk covers step {t}")
        w = np.array([math.exp(-self.decay * i) for i, _ in active])
        a = np.stack([c[i] for i, c in active])
        return (w[:, None] * a).sum(0) / w.sum()

    @property
    def active(self) -> int:
        return len(self._chunks)


def state_envelope(stats: Any, margin_ticks: float, source: str = "the policy") -> tuple[np.ndarray, np.ndarray]:
    """The demonstrations' state range widened by ``margin_ticks``: (low (4,), high (4,)) for
    ``SafetyLimits.within``. Commands stay where the policy was trained (``magvla rollout --state-envelope``)."""
    if not margin_ticks >= 0:
        raise BadInput(f"--state-envelope must be >= 0 ticks, got {margin_ticks:g}")
    if getattr(stats, "state_min", None) is None or getattr(stats, "state_max", None) is None:
        raise BadInput(f"{source} has no state range in its stats.json (trained before it was kept): train it again")
    low, high = np.asarray(stats.state_min, dtype=float), np.asarray(stats.state_max, dtype=float)
    return low - margin_ticks, high + margin_ticks


def ensemble_mismatch(policies: Sequence[MagVLAPolicy]) -> str | None:
    """Why these policies cannot share one controller (a seed ensemble), or None: they must see the same inputs
    (frame size, frame history, state window) and predict chunks of the same length."""
    first = policies[0].config
    for k, p in enumerate(policies[1:], start=2):
        c = p.config
        for name, a, b in (
            ("frame size (image_size)", first.backbone.image_size, c.backbone.image_size),
            ("frame history", first.backbone.history, c.backbone.history),
            ("state window (motion_window)", first.phase.motion_window, c.phase.motion_window),
            ("chunk length", first.head.chunk, c.head.chunk),
        ):
            if a != b:
                return f"policy {k} of the ensemble differs from policy 1 in its {name}: {b} against {a}"
    return None


class PolicyController:
    """The 10 Hz loop's policy side: the frames' preprocessing, histories and frame-feature cache; it observes and
    infers, and knows nothing of the rig, the clock or how its chunks are executed (``ControlLoop``).

    With several policies (a seed ensemble: ``magvla rollout RUN1 RUN2 ...``) each one sees the same observation
    through its own frame-feature cache, and their chunks are averaged (ticks) before the executor, as are their
    phase probabilities; they must agree on what they see (``ensemble_mismatch``).

    Args:
        policy: A trained policy, or several (eval mode is set).
        prompt: The instruction.
        seed: Seed of generative heads' sampling.
        jpeg_quality: The training sessions' JPEG quality: each frame goes through that JPEG, then the loader's
            resize, before the policy sees it (``magvla_model/preprocess.py``); None: uncompressed frames.
    """

    def __init__(
        self,
        policy: MagVLAPolicy | Sequence[MagVLAPolicy],
        prompt: str,
        seed: int = 0,
        jpeg_quality: int | None = RECORD_QUALITY,
    ) -> None:
        self.policies = [policy] if isinstance(policy, MagVLAPolicy) else list(policy)
        if not self.policies:
            raise ValueError("PolicyController needs at least one policy")
        if (mismatch := ensemble_mismatch(self.policies)) is not None:
            raise BadInput(mismatch)
        for p in self.policies:
            p.eval()
        self.policy = self.policies[0]
        self.prompt = prompt
        self.preprocess = ObservationConfig(self.policy.config.backbone.image_size, jpeg_quality)
        self.history = self.policy.config.backbone.history
        self.window = self.policy.config.phase.motion_window
        self.caches = [FrameFeatureCache(p.backbone, capacity=self.history + 4) for p in self.policies]
        self.generators = [
            torch.Generator(device=p.state_mean.device).manual_seed(seed + k) for k, p in enumerate(self.policies)
        ]
        self.frames: deque[tuple[int, np.ndarray]] = deque(maxlen=self.history)
        self.states: deque[np.ndarray] = deque(maxlen=self.window)
        self.t = 0
        self.last_phase_prob = np.array([1.0, 0.0])
        self.last_chunk = np.zeros((self.policy.config.head.chunk, 4))

    @property
    def cache(self) -> FrameFeatureCache:
        """The first policy's frame-feature cache (the only one without an ensemble)."""
        return self.caches[0]

    def observe(self, frame_rgb: np.ndarray, state_ticks: np.ndarray) -> None:
        """Add this control step's camera frame (H, W, 3) RGB and state (4,) to the histories (every step, whether
        or not an inference starts at it: the history stays at the dataset's 10 Hz), then count the step."""
        frame = self.preprocess(frame_rgb)  # (S, S, 3): the pixels training frames have
        state = np.asarray(state_ticks, np.float32)
        if not self.frames:  # the first step: repeat, as training samples repeat at an episode's start
            self.frames.extend([(self.t, frame)] * self.history)
            self.states.extend([state] * self.window)
        else:
            self.frames.append((self.t, frame))
            self.states.append(state)
        self.t += 1

    def infer(self) -> np.ndarray:
        """The chunk (K, 4) ticks predicted from the latest observation (its step is ``self.t - 1``); with
        several policies, the mean of their chunks."""
        if not self.frames:
            raise ValueError("observe a frame before inferring")
        ids = [fid for fid, _ in self.frames]
        frames = [f for _, f in self.frames]
        state, states = self.states[-1][None], np.stack(self.states)[None]
        chunks, probs = [], []
        for policy, cache, generator in zip(self.policies, self.caches, self.generators, strict=True):
            dev = policy.state_mean.device
            chunk, prob = policy.predict(
                None,
                [self.prompt],
                torch.as_tensor(state, device=dev),
                torch.as_tensor(states, device=dev),
                frame_features=[cache.window(ids, frames)],
                generator=generator,
            )
            chunks.append(chunk[0].float().cpu().numpy())
            probs.append(prob[0].float().cpu().numpy())
        self.last_chunk = np.mean(chunks, axis=0)
        self.last_phase_prob = np.mean(probs, axis=0)
        return self.last_chunk


class ChunkExecutor:
    """The executed action of each control step from the chunks that have arrived (``Execution``).

    A chunk predicted from the observation at step t_r covers steps t_r .. t_r+K-1; its action for step t is
    index t - t_r, whenever it arrives (with latency it arrives after t_r, and its first actions are past).
    """

    def __init__(self, execution: Execution = Execution.ensemble, decay: float = 0.01) -> None:
        self.execution = Execution(execution)
        self.ensembler = TemporalEnsembler(decay)
        self._newest: tuple[int, np.ndarray] | None = None

    def add(self, t_r: int, chunk: np.ndarray) -> None:
        """A chunk (K, 4) predicted from the observation at step t_r has arrived."""
        self.ensembler.add(t_r, chunk)
        self._newest = (t_r, np.asarray(chunk, dtype=np.float64))

    def action(self, t: int) -> np.ndarray | None:
        """The action (4,) ticks for step t; None when no arrived chunk covers t (the arms hold)."""
        if self.execution is Execution.ensemble:
            try:
                return self.ensembler.action(t)
            except ValueError:
                return None
        if self._newest is None or not 0 <= t - self._newest[0] < len(self._newest[1]):
            return None
        return self._newest[1][t - self._newest[0]]

    def wants_inference(self, t: int, latency_steps: int) -> bool:
        """Whether an inference should start at step t, when ``latency_steps`` steps pass before its result.
        Chunk execution infers only when the current chunk would run out before the next one arrives."""
        if self.execution is not Execution.chunk or self._newest is None:
            return True
        t_r, chunk = self._newest
        return t_r + len(chunk) - t <= latency_steps
